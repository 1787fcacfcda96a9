"""An animated bird's-eye view of one closed-loop run (GIF).

Per frame (every ``stride`` ticks): buildings, the ego's route, every vehicle (the
ego blue, the threat red, others grey), the world model's tracks the planner held
(crosses, at their represent time), the forecast modes it checked (lines), and a
title with the time, the ego's speed, the AoI of the world model in use and the
brake state (orange: braking, red: the RSS latch).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from conductor.closedloop.runner import RunResult  # noqa: E402
from conductor.core.errors import ConfigError  # noqa: E402
from conductor.core.geometry import bev_corners  # noqa: E402


def animate(result: RunResult, out: Path, stride: int = 2, extent: float = 45.0) -> Path:
    """Write the run's animation to ``out`` (needs ``run(..., record=True)``)."""
    if not result.snapshots:
        raise ConfigError("the run kept no snapshots: run it with record=True")
    if stride < 1:
        raise ConfigError("stride must be >= 1")
    centre = result.route[len(result.route) // 2] if len(result.route) else (0.0, 0.0)
    fig, ax = plt.subplots(figsize=(6, 6), dpi=80)
    picks = list(range(0, len(result.snapshots), stride))

    def draw(k: int) -> None:
        ax.clear()
        ax.set_xlim(centre[0] - extent, centre[0] + extent)
        ax.set_ylim(centre[1] - extent, centre[1] + extent)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        for box in bev_corners(result.structures):
            ax.add_patch(Polygon(box, closed=True, fc="#c9c9c3", ec="none"))
        if len(result.route):
            ax.plot(result.route[:, 0], result.route[:, 1], color="#8fb3d9", lw=1.0, ls="--")
        snap, tick = result.snapshots[picks[k]], result.ticks[picks[k]]
        for oid, corners in zip(snap.ids, bev_corners(snap.boxes), strict=True):
            colour = (
                "#1f5fbf" if oid == result.ego_id
                else "#d62828" if oid == result.threat_id
                else "#7d7d7d"
            )  # fmt: skip
            ax.add_patch(Polygon(corners, closed=True, fc=colour, ec="black", lw=0.4))
        for modes in snap.forecasts:
            for mode in modes:
                ax.plot(mode[:, 0], mode[:, 1], color="#2a9d8f", lw=0.8, alpha=0.8)
        if len(snap.tracks):
            ax.scatter(snap.tracks[:, 0], snap.tracks[:, 1], marker="x", s=14, c="#264653")
        state = "RSS LATCH" if tick.emergency else "braking" if tick.brake else "go"
        aoi = "none" if tick.aoi_ms != tick.aoi_ms else f"{tick.aoi_ms:.0f} ms"
        ax.set_title(
            f"{result.scenario.name} {result.scenario.visibility} · {result.method} · "
            f"t {tick.t:.2f} s · {tick.ego_speed:.1f} m/s · AoI {aoi} · {state}",
            fontsize=8,
            color="#d62828" if tick.emergency else "#e76f51" if tick.brake else "black",
        )

    anim = FuncAnimation(fig, draw, frames=len(picks))
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(out), writer=PillowWriter(fps=max(1, round(20 / stride))))
    plt.close(fig)
    return out
