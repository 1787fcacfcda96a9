"""One PNG per experiment result (matplotlib, headless). Plotting only: no numbers made here."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from conductor.eval.experiments.closed_loop import ORACLE_LOAD  # noqa: E402
from conductor.eval.experiments.result import ExperimentResult  # noqa: E402
from conductor.network.aoi import AOI_BOUND_MS  # noqa: E402


def _by(rows, key, value):
    return [r for r in rows if r.get(key) == value]


def _cliff(res: ExperimentResult, ax) -> None:
    rows = res.rows
    k = np.array([r["k_cav"] for r in rows])
    bottom = np.zeros(len(rows))
    for stage in ("filter", "fuse", "detect", "track", "predict", "serialize"):
        v = np.array(
            [r[f"{stage}_ms"] + (r["decode_ms"] if stage == "filter" else 0.0) for r in rows]
        )
        ax.bar(k, v, bottom=bottom, width=0.8, label=stage)
        bottom += v
    ax.plot(k, [r["aoi_p95_ms"] for r in rows], "k-o", label="AoI p95")
    ax.axhline(AOI_BOUND_MS, color="r", ls="--", lw=1, label="300 ms bound")
    ax.set_xlabel("K_cav")
    ax.set_ylabel("ms")
    ax.legend(fontsize=7)


def _lines(ax, rows, group, x, y, xlabel, ylabel) -> None:
    for g in dict.fromkeys(r[group] for r in rows):
        sel = _by(rows, group, g)
        ax.plot([r[x] for r in sel], [r[y] for r in sel], "-o", label=g)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)


def _hindsight(res: ExperimentResult, ax) -> None:
    """Per scenario: the best compliant fixed K_cav, Joint and Algorithm 1."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in res.rows))
    x = np.arange(len(scenarios))
    for i, (label, pick) in enumerate(
        (
            ("best fixed (hindsight)", lambda r: r["best_fixed"]),
            ("joint", lambda r: r["cell"] == "joint"),
            ("joint-paper", lambda r: r["cell"] == "joint-paper"),
        )
    ):
        ys = [next((r["rsu_occluded_recall"] for r in res.rows
                    if r["scenario"] == sc and pick(r)), np.nan) for sc in scenarios]  # fmt: skip
        ax.bar(x + (i - 1) * 0.27, ys, 0.27, label=label)
    ax.set_xticks(x, scenarios, fontsize=7)
    ax.set_ylabel("RSU-occluded recall")
    ax.legend(fontsize=7)


def closed_loop_geometries(res: ExperimentResult) -> list[str]:
    """The geometries of the closed-loop method matrix, in run order."""
    return list(dict.fromkeys(r["geometry"] for r in _by(res.rows, "kind", "matrix")))


def _fig7(res: ExperimentResult, ax, geometry: str) -> None:
    """Fig. 7 for one geometry: success per (visibility, load) cell, a bar per method,
    its median min-TTC (s) over the bar, the paper's success as a black bar where it
    states one."""
    matrix = [r for r in _by(res.rows, "kind", "matrix") if r["geometry"] == geometry]
    cells = list(dict.fromkeys((r["visibility"], r["load"]) for r in matrix))
    methods = list(dict.fromkeys(r["method"] for r in matrix))
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(cells))
    for i, method in enumerate(methods):
        at = x + (i - (len(methods) - 1) / 2) * width
        got = {(r["visibility"], r["load"]): r for r in _by(matrix, "method", method)}
        ys = [got[c]["success"] if c in got else np.nan for c in cells]
        ax.bar(at, ys, width, label=method)
        for xi, c, y in zip(at, cells, ys, strict=True):
            ttc = got[c]["min_ttc_median_s"] if c in got else np.nan
            if np.isfinite(y):
                text = "–" if not np.isfinite(ttc) else f"{ttc:.1f}"
                ax.text(xi, y + 0.02, text, ha="center", va="bottom", fontsize=5, rotation=90)
            paper = res.paper.get(f"{geometry}_{c[0]}_{c[1]}_{method}_success")
            if paper is not None:
                ax.hlines(paper, xi - width / 2, xi + width / 2, color="k", lw=2)
    ax.set_xticks(x, [f"{v} {n}" for v, n in cells], fontsize=7)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel("success (min-TTC s over the bar; black: paper)")
    ax.set_title(f"{geometry}: success per cell (Fig. 7)", fontsize=8)
    ax.legend(fontsize=6, ncol=2)


def _closed_loop(res: ExperimentResult, axes) -> None:
    """Fig. 7 per geometry (see ``_fig7``), then Fig. 8: success against the AoI the
    planner saw, per cell and method (marker size: load; the shaded side is past the
    bound); the Oracle sweep last."""
    geometries = closed_loop_geometries(res)
    for ax, geometry in zip(axes, geometries, strict=False):
        _fig7(res, ax, geometry)
    axes = axes[len(geometries) :]
    matrix = _by(res.rows, "kind", "matrix")
    markers = "os^Dv<>"
    methods = list(dict.fromkeys(r["method"] for r in matrix))
    loads = sorted({r["load"] for r in matrix}) or [0]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]  # Fig. 7's, by method
    for i, method in enumerate(methods):  # colour: method; marker: geometry; size: load
        for j, geometry in enumerate(geometries):
            sel = [r for r in _by(matrix, "method", method) if r["geometry"] == geometry]
            axes[0].scatter(
                [r["aoi_p95_median_ms"] for r in sel],
                [r["success"] for r in sel],
                s=[30 + 60 * loads.index(r["load"]) for r in sel],
                marker=markers[j % len(markers)],
                color=colours[i % len(colours)],
                label=f"{method}, {geometry}" if len(geometries) > 1 else method,
                alpha=0.7,
            )
    axes[0].axvspan(AOI_BOUND_MS, max(AOI_BOUND_MS * 1.5, axes[0].get_xlim()[1]), color="r",
                    alpha=0.08)  # fmt: skip
    axes[0].set_title("success vs the AoI the planner saw (shaded: past 300 ms)", fontsize=8)
    axes[0].set_xlabel("AoI p95 the planner saw, median over seeds (ms)")
    axes[0].set_ylabel("success")
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=5 if len(geometries) > 1 else 7, ncol=len(geometries))
    sweep = [
        {**r, "curve": f"{r['geometry']} ({r.get('planner', 'default')})"}
        for r in _by(res.rows, "kind", "oracle-sweep")
    ]
    _lines(axes[1], sweep, "curve", "delay_ms", "success", "Oracle delay Δ (ms)", "success")
    axes[1].axhline(0.5, color="gray", ls=":", lw=1)
    axes[1].set_title(f"Oracle delay sweep (clear, load {ORACLE_LOAD})", fontsize=8)
    axes[1].set_ylim(-0.05, 1.05)


def plot(res: ExperimentResult, path: Path) -> Path | None:
    """Draw ``res`` to ``path``; None when it has no rows to draw."""
    if not res.rows:
        return None
    panels = {"selector_quality": 3, "aoi": 2}.get(res.name, 1)
    if res.name == "closed_loop":  # Fig. 7 per geometry, Fig. 8, the Oracle sweep
        panels = len(closed_loop_geometries(res)) + 2
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels if panels > 1 else 6, 4))
    ax0 = axes[0] if panels > 1 else axes
    name = res.name
    if name == "deadline_cliff":
        _cliff(res, ax0)
    elif name == "cross_scale_compliance":
        _lines(ax0, res.rows, "policy", "n_mean", "compliance", "N (bin mean)", "compliance")
        ax0.set_ylim(-0.05, 1.05)
    elif name == "selector_quality":
        rows = [r for r in res.rows if r["selector"] != "static-all"]
        static = _by(res.rows, "selector", "static-all")
        keys = ("recall", "rsu_occluded_recall", "rsu_hidden_recall")
        for ax, key in zip(axes, keys, strict=True):
            _lines(ax, rows, "selector", "k_cav", key, "K_cav", key)
            if static:
                ax.axhline(static[0][key], color="gray", ls=":", label="static-all")
        lows = [k for k in res.summary if k.startswith("gap_closed_k") and k.endswith("_ci_lo")]
        if lows:  # the headline figure, with its seed-bootstrap interval, on the occluded panel
            key = lows[0].removesuffix("_ci_lo")
            axes[1].set_title(
                f"occlusion-aware closes {res.summary[key]:.2f} of the gap at "
                f"K_cav={key.removeprefix('gap_closed_k')} "
                f"[{res.summary[lows[0]]:.2f}, {res.summary[key + '_ci_hi']:.2f}]",
                fontsize=8,
            )
    elif name == "mechanism_ablation":
        x = np.arange(len(res.rows))
        ax0.bar(x - 0.2, [r["edge_mean_ms"] for r in res.rows], 0.4, label="edge mean")
        ax0.bar(x + 0.2, [r["edge_p95_ms"] for r in res.rows], 0.4, label="edge p95")
        ax0.set_xticks(x, [r["policy"] for r in res.rows], rotation=30, fontsize=7)
        ax0.set_ylabel("ms")
        ax0.legend(fontsize=7)
    elif name == "prediction_by_source":
        x = np.arange(3)
        for i, r in enumerate(res.rows):
            ax0.bar(
                x + 0.2 * (i - 1.5),
                [r["fde_1s"], r["fde_3s"], r["fde_5s"]],
                0.2,
                label=f"{r['source']} (n={r['n']})",
            )
        ax0.set_xticks(x, ["1 s", "3 s", "5 s"])
        ax0.set_ylabel("FDE (m)")
        ax0.legend(fontsize=7)
    elif name == "aoi":
        p95 = _by(res.rows, "part", "p95_vs_n")
        _lines(axes[0], p95, "policy", "n_mean", "aoi_p95_ms", "N (bin mean)", "AoI p95 (ms)")
        axes[0].axhline(AOI_BOUND_MS, color="r", ls="--", lw=1)
        dec = _by(res.rows, "part", "decomposition")
        bottom = np.zeros(len(dec))
        for t in ("backbone", "uplink", "edge", "serdes", "downlink", "consume", "drop"):
            v = np.array([r[f"{t}_ms"] for r in dec])
            axes[1].bar([r["policy"] for r in dec], v, bottom=bottom, label=t)
            bottom += v
        axes[1].axhline(AOI_BOUND_MS, color="r", ls="--", lw=1)
        axes[1].set_ylabel("mean AoI (ms)")
        axes[1].legend(fontsize=7)
    elif name == "network_sensitivity":
        policies = list(dict.fromkeys(r.get("policy", "joint") for r in res.rows))
        variants = list(dict.fromkeys(r["variant"] for r in res.rows))
        width = 0.8 / max(len(policies), 1)
        for i, pol in enumerate(policies):
            p95 = {
                r["variant"]: r["aoi_p95_ms"] for r in res.rows if r.get("policy", "joint") == pol
            }
            at = np.arange(len(variants)) + i * width
            ax0.bar(at, [p95.get(v, np.nan) for v in variants], width, label=pol)
        ax0.set_xticks(np.arange(len(variants)) + 0.4 - width / 2, variants)
        ax0.legend(fontsize=7)
        ax0.axhline(AOI_BOUND_MS, color="r", ls="--", lw=1)
        ax0.set_ylabel("AoI p95 (ms)")
        ax0.tick_params(axis="x", rotation=30, labelsize=7)
    elif name == "selection_beyond_one_locale":
        for k in sorted({r["k_cav"] for r in res.rows}):
            gaps = [r["gap_closed"] for r in res.rows if r["k_cav"] == k and r["stable"]]
            label = f"K_cav={k} (n={len(gaps)})"
            ax0.hist(np.clip(gaps, -1, 2), bins=12, alpha=0.5, label=label)
        ax0.set_xlabel("share of random→oracle gap closed")
        ax0.legend(fontsize=7)
    elif name == "controller_hindsight":
        _hindsight(res, ax0)
    elif name == "network_stress":
        nets = list(dict.fromkeys(r["network"] for r in res.rows))
        x = np.arange(len(nets))
        for i, mode in enumerate(("fixed", "network")):
            ys = [r["compliance"] for n in nets for r in res.rows
                  if r["network"] == n and r["deadline"] == mode]  # fmt: skip
            ax0.bar(x + (i - 0.5) * 0.4, ys, 0.4, label=f"D {mode}")
        ax0.set_xticks(x, nets)
        ax0.set_ylabel("AoI <= 300 ms")
        ax0.set_ylim(0, 1.05)
        ax0.legend(fontsize=7)
    elif name == "closed_loop":
        _closed_loop(res, axes)
    elif name == "co_tenant":
        for policy in dict.fromkeys(r["policy"] for r in res.rows):
            rows = [r for r in res.rows if r["policy"] == policy]
            ax0.plot([r["update"] for r in rows], [r["cost_error"] for r in rows], label=policy)
        ax0.axhline(0.1, color="r", ls="--", lw=1)
        ax0.set_xlabel("update")
        ax0.set_ylabel("stage model relative error")
        ax0.legend(fontsize=7)
    else:
        plt.close(fig)
        return None
    fig.suptitle(res.title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
