"""``conductor eval robustness``: detection under pose error and contributor delay.

The protocol of the field's robustness benchmarks (V2X-ViT, CoAlign): one sweep over
the CAVs' localization error σ (metres, with σ degrees of yaw error: 0.2 m ↔ 0.2°),
delay 0; one over the CAVs' message age (the RSU's current, the CAVs' from that many
milliseconds earlier), σ 0. Per condition, AP@0.3/0.5/0.7 of RSU-only, late fusion
(the NMS and the WBF merge) and intermediate fusion of every CAV, its boxes as the
fused map gives them and refined by the contributors' own (``eval detection``'s
settings), on the same held-out runs. The RSU is surveyed in every condition.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from conductor.eval.detection_eval import EvalConfig, evaluate_detection
from conductor.perception.dataset import RunSpec, simulated_frames
from conductor.perception.model import WorldFusion
from conductor.sim.config import LocalizationConfig

SETTINGS = (
    "rsu-only", "late", "late-wbf", "rsu+all", "rsu+all refined", "rsu+all refined +added",
)  # fmt: skip
METRICS = ("ap@0.3", "ap@0.5", "ap@0.7")


def conditions(sigmas: Sequence[float], delays_ms: Sequence[int]) -> list[tuple[float, int]]:
    """(σ, delay ms) pairs: the σ sweep at delay 0, then the delay sweep at σ 0."""
    out = [(s, 0) for s in sigmas]
    out += [(0.0, d) for d in delays_ms if (0.0, d) not in out]
    return out


def robustness_sweep(
    model: WorldFusion,
    runs: list[RunSpec],
    sigmas: Sequence[float],
    delays_ms: Sequence[int],
    cfg: EvalConfig | None = None,
    on_frame: Callable[[], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per condition: σ, delay, frames, and each setting's AP."""
    cfg = cfg or EvalConfig()
    periods = {round(1000.0 / r.config.frame_rate) for r in runs}
    if len(periods) != 1:
        raise ValueError(f"the runs disagree on the frame period: {sorted(periods)} ms")
    frame_ms = periods.pop()
    rows = []
    for sigma, delay in conditions(sigmas, delays_ms):
        if delay % frame_ms:
            raise ValueError(f"delay {delay} ms is not a whole number of {frame_ms} ms frames")
        noise = LocalizationConfig(sigma_xy=sigma, sigma_yaw_deg=sigma)
        noisy = [replace(r, config=replace(r.config, localization=noise)) for r in runs]
        _, frames = simulated_frames(noisy)
        delay_frames = delay // frame_ms
        result = evaluate_detection(
            model, frames, replace(cfg, delay_frames=delay_frames), on_frame
        )
        rows.append(
            {
                "sigma": sigma,
                "delay_ms": delay,
                "frames": result["frames"],
                **{s: {m: result["settings"][s][m] for m in METRICS} for s in SETTINGS},
            }
        )
    return rows


def plot(rows: list[dict[str, Any]], path) -> None:
    """AP@0.5 and AP@0.7 against σ and against delay, one line per setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5), sharey="row")
    sweeps = (
        ("pose error σ (m, and °)", "sigma", [r for r in rows if r["delay_ms"] == 0]),
        ("CAV message delay (ms)", "delay_ms", [r for r in rows if r["sigma"] == 0]),
    )
    for col, (label, key, subset) in enumerate(sweeps):
        for row, metric in enumerate(("ap@0.5", "ap@0.7")):
            ax = axes[row, col]
            for setting in SETTINGS:
                ax.plot([r[key] for r in subset], [r[setting][metric] for r in subset],
                        marker="o", label=setting)  # fmt: skip
            ax.set_xlabel(label)
            ax.set_ylabel(metric.upper())
            ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
