"""Per-run statistics of simulated frames: connectivity, occlusion, points, speed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conductor.core.contracts import Frame


@dataclass
class RunStats:
    """Accumulates frames; ``summary()`` gives the figures ``simulate --stats`` prints."""

    n_cooperating: list[int] = field(default_factory=list)
    objects_in_locale: list[int] = field(default_factory=list)
    occluded_los: list[int] = field(default_factory=list)
    occluded_points: list[int] = field(default_factory=list)
    occluded_los_seen: list[int] = field(default_factory=list)
    points_per_agent: list[float] = field(default_factory=list)
    seconds_per_frame: list[float] = field(default_factory=list)

    def add(self, frame: Frame, seconds: float) -> None:
        gt = frame.gt
        m = gt.in_locale
        self.n_cooperating.append(frame.n_cooperating)
        self.objects_in_locale.append(int(m.sum()))
        self.occluded_los.append(int((gt.rsu_occluded & m).sum()))
        self.occluded_points.append(int((gt.rsu_occluded_points & m).sum()))
        self.occluded_los_seen.append(int((gt.rsu_occluded & m & (gt.rsu_points > 0)).sum()))
        counts = [len(s.cloud) for s in frame.agents if len(s.cloud) > 0]
        self.points_per_agent.append(float(np.mean(counts)) if counts else 0.0)
        self.seconds_per_frame.append(float(seconds))

    def extend(self, other: RunStats) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))

    @property
    def frames(self) -> int:
        return len(self.n_cooperating)

    def summary(self) -> dict[str, float]:
        """Figures pooled over all frames (occlusion = occluded / in-locale objects).

        ``rsu_occluded_seen_pct`` is the share of line-of-sight-occluded objects that
        still give the RSU at least one return: how far "mostly hidden" is from
        "hidden" for this RSU (an elevated sensor sees roofs over parked rows).
        """
        if not self.frames:
            raise ValueError("no frames were simulated")
        n = np.asarray(self.n_cooperating, dtype=float)
        objects = max(int(np.sum(self.objects_in_locale)), 1)
        return {
            "frames": float(self.frames),
            "n_mean": float(n.mean()),
            "n_median": float(np.median(n)),
            "n_p95": float(np.percentile(n, 95)),
            "n_min": float(n.min()),
            "n_max": float(n.max()),
            "objects_in_locale_mean": float(np.mean(self.objects_in_locale)),
            "rsu_occlusion_pct": 100.0 * float(np.sum(self.occluded_los)) / objects,
            "rsu_occlusion_points_pct": 100.0 * float(np.sum(self.occluded_points)) / objects,
            "rsu_occluded_seen_pct": 100.0
            * float(np.sum(self.occluded_los_seen))
            / max(int(np.sum(self.occluded_los)), 1),
            "points_per_agent_mean": float(np.mean(self.points_per_agent)),
            "seconds_per_frame_mean": float(np.mean(self.seconds_per_frame)),
            "seconds_per_frame_max": float(np.max(self.seconds_per_frame)),
        }
