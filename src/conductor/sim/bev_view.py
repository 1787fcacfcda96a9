"""Bird's-eye-view pictures of a frame: points by agent, boxes, occlusion, agents."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from conductor.core.contracts import AgentKind, Forecast, Frame, Tracks  # noqa: E402
from conductor.core.geometry import bev_corners, transform_points  # noqa: E402
from conductor.sim.ids import GROUND_ID  # noqa: E402
from conductor.sim.locale_map import LocaleMap  # noqa: E402


def render_bev(
    frame: Frame,
    locale: LocaleMap,
    out: str | Path,
    extent: float = 80.0,
    max_points_per_agent: int = 6000,
    show_ground: bool = True,
    seed: int = 0,
    tracks: Tracks | None = None,
    forecast: Forecast | None = None,
    title: str | None = None,
) -> Path:
    """Draw ``frame`` over ``locale`` and write a PNG to ``out``; returns the path."""
    out = Path(out)
    rng = np.random.default_rng(seed)
    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    ax.set_facecolor("#f7f7f4")
    for lane in locale.lanes:
        style = ":" if lane.kind == "connector" else "-"
        ax.plot(lane.polyline[:, 0], lane.polyline[:, 1], style, color="#c9c9c0", lw=0.8, zorder=1)
    for box in bev_corners(locale.structures):
        ax.add_patch(Polygon(box, closed=True, fc="#9a9a94", ec="#5f5f5a", lw=0.8, zorder=2))
    cmap = plt.get_cmap("tab20")
    for k, scan in enumerate(frame.agents):
        cloud = scan.cloud
        if len(cloud) == 0:
            continue
        colour = "#1f4e9e" if scan.agent.kind == AgentKind.RSU else cmap(k % 20)
        ground = cloud.hit_id == GROUND_ID
        for mask, size, alpha, z in ((~ground, 1.5, 0.8, 5), (ground, 0.4, 0.15, 1.5)):
            if mask is ground and not show_ground:
                continue
            idx = np.nonzero(mask)[0]
            if idx.size > max_points_per_agent:
                idx = rng.choice(idx, max_points_per_agent, replace=False)
            pts = transform_points(scan.agent.pose, cloud.xyz[idx].astype(np.float64))
            ax.scatter(pts[:, 0], pts[:, 1], s=size, color=colour, alpha=alpha, zorder=z, lw=0)
    gt = frame.gt
    cavs = {s.agent.agent_id for s in frame.agents if s.agent.kind == AgentKind.CAV}
    for corners, oid, occluded, parked in zip(
        bev_corners(gt.boxes), gt.ids, gt.rsu_occluded, gt.parked, strict=True
    ):
        if occluded:
            fc, ec = "#f4a3a3", "#c0392b"
        elif int(oid) in cavs:
            fc, ec = "#b8e0b8", "#1e7b1e"
        else:
            fc, ec = ("#e6e6e6" if parked else "#ffffff"), "#333333"
        ax.add_patch(Polygon(corners, closed=True, fc=fc, ec=ec, lw=0.9, alpha=0.55, zorder=4))
    if tracks is not None:
        for corners in bev_corners(tracks.boxes):
            ax.add_patch(Polygon(corners, closed=True, fill=False, ec="#7b2cbf", lw=1.4, zorder=7))
        ax.plot([], [], "s", mfc="none", mec="#7b2cbf", label="track (world model)", ls="none")
    if forecast is not None:
        for k in range(len(forecast.track_ids)):
            for j in np.argsort(-forecast.probabilities[k])[:3]:
                p = float(forecast.probabilities[k, j])
                if p <= 0.01:
                    continue
                xy = forecast.trajectories[k, j]
                ax.plot(
                    xy[:, 0],
                    xy[:, 1],
                    "-",
                    color="#e85d04",
                    lw=0.6 + 2.0 * p,
                    alpha=0.35 + 0.6 * p,
                    zorder=8,
                )
        ax.plot([], [], "-", color="#e85d04", label="predicted paths (top 3 modes)")
    ax.plot([0], [0], marker="*", ms=16, color="#1f4e9e", mec="k", zorder=6, label="RSU")
    cav_xy = np.array([s.agent.pose[:2, 3] for s in frame.agents if s.agent.kind == AgentKind.CAV])
    if len(cav_xy):
        ax.plot(
            cav_xy[:, 0],
            cav_xy[:, 1],
            "^",
            ms=6,
            color="#1e7b1e",
            mec="k",
            zorder=6,
            label="cooperating CAV",
            ls="none",
        )
    ax.add_patch(
        plt.Circle((0, 0), locale.locale_radius, fill=False, ls="--", color="#888888", zorder=1)
    )
    ax.plot([], [], "s", color="#f4a3a3", mec="#c0392b", label="RSU-occluded object", ls="none")
    ax.plot([], [], "s", color="#9a9a94", label="building", ls="none")
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    n_occ = int(np.sum(gt.rsu_occluded & gt.in_locale))
    ax.set_title(
        title
        or f"frame {frame.index}  t={frame.t:.1f}s  N={frame.n_cooperating}  "
        f"objects in locale={int(gt.in_locale.sum())}  RSU-occluded={n_occ}"
    )
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
