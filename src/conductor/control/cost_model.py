"""The controller's cost model (paper eq. 1), one small linear model per stage.

``C = c_filter(N, M_prev) + c_fuse(K_cav) + c_det + c_track(M) + c_pred(n_fresh) + c_oh``

plus the project's ``c_plan(orders, picks)``: the controller's own K search, which
reads the occlusion-aware order of the CAVs once per age limit it compares (up to 16,
``control.message_age``), each order as many greedy picks long as the deadline could
afford (``picks``: their sum over the orders). It is charged inside the filter stage
and only to the updates that plan (the adaptive policies); the paper's eq. 1 has no
such term, so the shipped ``paper-a10`` profiles keep it at 0 (their filter constant
is the authors' whole selection stage).

Each term is an intercept plus slopes over its drivers, fitted by least squares on
profiled runs of the hardware at hand (``conductor profile``) with its R², or taken
from the paper (``paper-a10``: the authors' planning model on an NVIDIA A10). Profiles
are JSON files.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from conductor.core.contracts import StageTimings
from conductor.core.errors import ConfigError


@dataclass(frozen=True)
class LinearCost:
    """ms = intercept + Σ slope_i · x_i (never negative)."""

    intercept: float
    slopes: tuple[float, ...] = ()
    r2: float = float("nan")
    samples: int = 0

    def __call__(self, *drivers: float) -> float:
        if len(drivers) != len(self.slopes):
            raise ValueError(f"expected {len(self.slopes)} drivers, got {len(drivers)}")
        return max(0.0, self.intercept + float(np.dot(self.slopes, drivers)))


def fit_linear(x: np.ndarray, y: np.ndarray) -> LinearCost:
    """Least squares of y (n,) on the columns of x (n, k) plus an intercept."""
    x = np.asarray(x, float).reshape(len(y), -1)
    y = np.asarray(y, float)
    a = np.column_stack([np.ones(len(y)), x])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    pred = a @ coef
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum((y - pred) ** 2)) / ss_tot if ss_tot > 0 else 1.0
    return LinearCost(float(coef[0]), tuple(float(c) for c in coef[1:]), r2, len(y))


NO_PLAN_COST = LinearCost(0.0, (0.0, 0.0))


@dataclass(frozen=True)
class CostProfile:
    name: str
    hardware: str
    filter: LinearCost  # drivers: N cooperating agents, M_prev tracks
    fuse: LinearCost  # K_cav fused CAVs
    detect: LinearCost
    track: LinearCost  # M tracks
    predict: LinearCost  # n fresh predictions
    overhead: LinearCost
    prediction_reserve_ms: float = 0.0
    notes: str = ""
    extra: dict = field(default_factory=dict)
    plan: LinearCost = NO_PLAN_COST  # drivers: orders compared, greedy picks made in all

    def plan_ms(self, orders: int, picks: int = 0) -> float:
        """c_plan: the K search over ``orders`` candidate orders of ``picks`` greedy
        picks in all (0 without a search)."""
        return self.plan(orders, picks) if orders > 0 else 0.0

    def pre_prediction(
        self, n: int, m_prev: float, k_cav: int, m_hat: float, fuse_ms: float | None = None
    ) -> float:
        """Ĉ of Algorithm 1: filter + fuse + detect + track, for a candidate K_cav.

        ``fuse_ms`` replaces this profile's c_fuse(K_cav) (the controller's online refit).
        """
        fuse = self.fuse(k_cav) if fuse_ms is None else fuse_ms
        return self.filter(n, m_prev) + fuse + self.detect() + self.track(m_hat)

    def stage_timings(
        self,
        n: int,
        m_prev: float,
        k_cav: int,
        m: int,
        n_fresh: int,
        orders: int = 0,
        picks: int = 0,
    ) -> StageTimings:
        """Modelled per-stage edge compute of one update (the offline-profiler replay).

        The filter term covers decoding and scoring (``conductor profile`` times them
        together; the K search over ``orders`` of ``picks`` is part of it); prediction
        costs nothing when no track gets a fresh forecast.
        """
        return StageTimings(
            filter=self.filter(n, m_prev) + self.plan_ms(orders, picks),
            fuse=self.fuse(k_cav),
            detect=self.detect(),
            track=self.track(m),
            predict=self.predict(n_fresh) if n_fresh > 0 else 0.0,
            overhead=self.overhead(),
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CostProfile:
        try:
            data = json.loads(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f"cannot read cost profile {path}: {exc.strerror}") from exc
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not JSON ({exc})") from exc
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: dict, where: str = "profile") -> CostProfile:
        try:
            terms = {
                k: _term(data[k])
                for k in ("filter", "fuse", "detect", "track", "predict", "overhead")
            }
            expected = {
                "filter": 2,
                "fuse": 1,
                "detect": 0,
                "track": 1,
                "predict": 1,
                "overhead": 0,
                "plan": 2,
            }
            # profiles written before the plan term (2026-12-21) have none: 0
            terms["plan"] = _term(data["plan"]) if "plan" in data else NO_PLAN_COST
            for k, n in expected.items():
                if len(terms[k].slopes) != n:
                    raise ConfigError(f"{where}: {k} needs {n} slopes")
            return cls(
                name=str(data["name"]),
                hardware=str(data.get("hardware", "")),
                prediction_reserve_ms=float(data.get("prediction_reserve_ms", 0.0)),
                notes=str(data.get("notes", "")),
                extra=dict(data.get("extra", {})),
                **terms,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: malformed cost profile ({exc})") from exc


def _term(d: dict) -> LinearCost:
    return LinearCost(
        float(d["intercept"]),
        tuple(float(s) for s in d.get("slopes", ())),
        float(d.get("r2", float("nan"))),
        int(d.get("samples", 0)),
    )


PAPER_A10 = CostProfile(
    name="paper-a10",
    hardware="NVIDIA A10 (paper / authors' planning model)",
    filter=LinearCost(13.0, (0.0, 0.0)),
    fuse=LinearCost(11.0, (8.0,)),
    detect=LinearCost(20.0),
    track=LinearCost(0.0, (0.7,)),
    predict=LinearCost(25.0, (1.5,)),
    overhead=LinearCost(0.0),
    prediction_reserve_ms=30.0,
    notes=(
        "Authors' controller constants (filter 13 ms, fusion 11 + 8 K_cav, detection 20, "
        "tracking 0.7 per track, MTR 25 + 1.5 per fresh track, 30 ms reserve); the paper's "
        "measured Fig. 1 fusion endpoints are 10 ms at K_cav = 0 and 114 ms at K_cav = 22."
    ),
    extra={"fig1_fusion_ms": {"0": 10.0, "22": 114.0}},
)

# The authors' 0.7 ms per track is their stock, per-track tracker; the paper (§4)
# replaces it with a batched Kalman update "4-5x" faster. This profile is paper-a10
# with tracking at 0.7 / 4.5 ms per track, the paper's claim taken at its middle.
PAPER_A10_BATCHED = replace(
    PAPER_A10,
    name="paper-a10-batched",
    track=LinearCost(0.0, (0.7 / 4.5,)),
    notes=PAPER_A10.notes + " Tracking at 0.7 / 4.5 ms per track: the paper's batched "
    "tracker (4-5x faster than the stock one the 0.7 ms was measured on).",
)

PROFILES = {"paper-a10": PAPER_A10, "paper-a10-batched": PAPER_A10_BATCHED}


def profile(name_or_path: str) -> CostProfile:
    """A shipped profile by name, or a profile file."""
    if name_or_path in PROFILES:
        return PROFILES[name_or_path]
    path = Path(name_or_path)
    if not path.exists():
        raise ConfigError(
            f"unknown cost profile {name_or_path!r}: not one of {list(PROFILES)} nor a file"
        )
    return CostProfile.load(path)
