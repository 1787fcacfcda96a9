"""World-model wire: size and round-trip time of today's encoder against the one
before issue #18 and against raw numpy bytes, measured side by side in one run.

Two kinds of world model, 6 modes × 50 steps per moving object, stationary objects
without paths:

* ``smooth``: the recipe the issue measured the old encoder on (objects uniformly in
  ±60 m, 3–14 m/s, six modes turning at fixed rates: perfectly smooth paths);
* ``mtr``: real MTR-lite forecasts: objects placed on locale-a's lanes (heading along
  the lane, 3–14 m/s, a constant-speed 1.1 s history), forecast by the shipped
  predictor (its paths are not smooth at the centimetre scale, so they cost more).

Cases: 60 tracks half moving (the paper's scale), 120 tracks all moving. Encoders: v1
(before issue #18, kept in ``benchmarks/legacy``), v2 as the edge writes it (zstd 1,
1 cm), v2 with zlib (stdlib-only readers), and v2 with coarser path units.

Usage: python benchmarks/bench_wire.py [--repeat N] [--json FILE]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from collections.abc import Callable

import numpy as np

from conductor.core.contracts import Forecast, PredictionSource, Tracks, WorldModel
from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.edge import wire
from conductor.eval.edge_setup import shipped_models
from conductor.prediction import simple
from conductor.prediction.predictor import HISTORY
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator
from legacy import wire_v1  # type: ignore[import-not-found]

CASES = ((60, 0.5), (120, 1.0))


def smooth_world(m: int, moving_share: float, seed: int) -> WorldModel:
    rng = np.random.default_rng(seed)
    boxes = np.zeros((m, 7), np.float32)
    boxes[:, :2] = rng.uniform(-60, 60, (m, 2))
    boxes[:, 2:6] = (0.8, 4.5, 1.9, 1.6)
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, m)
    moving = np.arange(m) < int(round(m * moving_share))
    speed = np.where(moving, rng.uniform(3, 14, m), 0.0)
    vel = np.zeros((m, 3), np.float32)
    vel[:, 0], vel[:, 1] = speed * np.cos(boxes[:, 6]), speed * np.sin(boxes[:, 6])
    ids = np.arange(1, m + 1, dtype=np.int64)
    tracks = Tracks(
        ids, boxes, vel, np.full(m, 0.3, np.float32), np.full(m, 12, np.int32),
        np.full(m, 10, np.int32), np.full(m, 4.9), np.zeros(m, np.int8),
    )  # fmt: skip
    t = np.arange(1, 51) * 0.1
    traj = np.zeros((m, 6, 50, 2), np.float32)
    for j in range(6):
        heading = boxes[:, 6, None] + (j - 2.5) * 0.2 * t[None]
        traj[:, j, :, 0] = boxes[:, None, 0] + np.cumsum(speed[:, None] * np.cos(heading) * 0.1, 1)
        traj[:, j, :, 1] = boxes[:, None, 1] + np.cumsum(speed[:, None] * np.sin(heading) * 0.1, 1)
    source = np.where(moving, PredictionSource.FRESH, PredictionSource.STATIONARY).astype(np.int8)
    probs = np.full((m, 6), 1 / 6, np.float32)
    forecast = Forecast(ids.copy(), traj, probs, source, 5.0)
    return WorldModel(5.0, 5.12, tracks, forecast, 4, np.arange(5, dtype=np.int64))


def mtr_world(m: int, moving_share: float, seed: int) -> WorldModel:
    rng = np.random.default_rng(seed)
    _, predictor = shipped_models(LOCALE_A, 100)
    lanes = LocaleSimulator(LOCALE_A, 100, lidar="rsu").locale.lanes
    n_moving = int(round(m * moving_share))
    boxes = np.zeros((m, 7), np.float32)
    speed = np.zeros(m)
    for i in range(m):
        pts = lanes[rng.integers(len(lanes))].polyline
        k = rng.integers(1, len(pts))
        a, b = pts[k - 1], pts[k]
        p = a + rng.uniform() * (b - a)
        boxes[i] = (p[0], p[1], 0.8, 4.5, 1.9, 1.6, np.arctan2(*(b - a)[::-1]))
        speed[i] = rng.uniform(3, 14) if i < n_moving else 0.0
    yaw = boxes[:, 6].astype(np.float64)
    vel = np.zeros((m, 3), np.float32)
    vel[:, 0], vel[:, 1] = speed * np.cos(yaw), speed * np.sin(yaw)
    ids = np.arange(1, m + 1, dtype=np.int64)
    tracks = Tracks(
        ids, boxes, vel, np.full(m, 0.3, np.float32), np.full(m, 30, np.int32),
        np.full(m, 28, np.int32), np.full(m, 9.9), np.zeros(m, np.int8),
    )  # fmt: skip
    back = (np.arange(HISTORY) - (HISTORY - 1)) * 0.1  # seconds before now, oldest first
    states = np.zeros((m, HISTORY, 6))
    states[..., 0] = boxes[:, None, 0] + vel[:, None, 0] * back
    states[..., 1] = boxes[:, None, 1] + vel[:, None, 1] * back
    states[..., 2], states[..., 3] = yaw[:, None], speed[:, None]
    states[..., 4], states[..., 5] = 4.5, 1.9
    valid = np.ones((m, HISTORY), bool)
    out = predictor.predict(tracks, states, valid, np.arange(n_moving), 10.0)
    still = simple.stationary(tracks, 10.0)
    traj = still.trajectories[:, [0] * 6].copy()
    probs = np.zeros((m, 6), np.float32)
    probs[:, 0] = 1.0
    traj[:n_moving], probs[:n_moving] = out.trajectories, out.probabilities
    source = np.full(m, PredictionSource.STATIONARY, np.int8)
    source[:n_moving] = PredictionSource.FRESH
    forecast = Forecast(ids.copy(), traj, probs, source, 10.0)
    return WorldModel(10.0, 10.12, tracks, forecast, 4, np.arange(5, dtype=np.int64))


def raw_round_trip(w: WorldModel) -> int:
    """The floor: every array's bytes, back into arrays (no validation, no schema)."""
    arrays = [w.tracks.ids, w.tracks.boxes, w.tracks.velocities, w.forecast.trajectories]
    arrays += [w.forecast.probabilities, w.forecast.source]
    blob = b"".join(a.tobytes() for a in arrays)
    off = 0
    for a in arrays:
        np.frombuffer(blob, a.dtype, a.size, off).reshape(a.shape)
        off += a.nbytes
    return len(blob)


def median_ms(fn: Callable[[], object], repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    set_compute_threads(1)
    rows = []
    for (m, share), (kind, make) in itertools.product(
        CASES, (("smooth", smooth_world), ("mtr", mtr_world))
    ):
        w = make(m, share, seed=m)
        scores = np.full(m, 0.9, np.float32)
        formats = {
            "now (v2, zstd 1)": wire.WireFormat(),
            "now (v2, zlib 1)": wire.WireFormat("zlib"),
            "v2 zstd, 2 cm": wire.WireFormat(resolution_cm=2),
            "v2 zstd, 5 cm": wire.WireFormat(resolution_cm=5),
        }
        encoders = {
            "before #18 (v1)": (
                lambda w=w, scores=scores: wire_v1.serialize(w, 1, scores),
                wire_v1.deserialize,
            ),
        }
        for label, fmt in formats.items():
            encoders[label] = (
                lambda w=w, scores=scores, fmt=fmt: wire.serialize(w, 1, scores, fmt),
                wire.deserialize,
            )
        for name, (ser, de) in encoders.items():
            data = ser()
            back = de(data).world
            err = float(np.abs(back.forecast.trajectories - w.forecast.trajectories).max())
            s_ms = median_ms(ser, args.repeat)
            d_ms = median_ms(lambda de=de, data=data: de(data), args.repeat)
            rows.append(
                {
                    "world": kind,
                    "tracks": m,
                    "moving": int(round(m * share)),
                    "encoder": name,
                    "bytes": len(data),
                    "serialize_ms": s_ms,
                    "deserialize_ms": d_ms,
                    "round_trip_ms": s_ms + d_ms,
                    "max_error_m": err,
                }
            )
        raw_bytes = raw_round_trip(w)
        rows.append(
            {
                "world": kind,
                "tracks": m,
                "moving": int(round(m * share)),
                "encoder": "raw numpy bytes",
                "bytes": raw_bytes,
                "serialize_ms": float("nan"),
                "deserialize_ms": float("nan"),
                "round_trip_ms": median_ms(lambda w=w: raw_round_trip(w), args.repeat),
                "max_error_m": 0.0,
            }
        )
    print(f"{'world':>6} {'tracks':>6} {'moving':>6}  {'encoder':<18} {'bytes':>7} {'ser ms':>7} "
          f"{'deser ms':>8} {'round ms':>8} {'max err m':>9}")  # fmt: skip
    for r in rows:
        print(
            f"{r['world']:>6} {r['tracks']:6d} {r['moving']:6d}  {r['encoder']:<18} "
            f"{r['bytes']:7d} "
            f"{r['serialize_ms']:7.3f} {r['deserialize_ms']:8.3f} {r['round_trip_ms']:8.3f} "
            f"{r['max_error_m']:9.4f}"
        )
    for (m, _), kind in itertools.product(CASES, ("smooth", "mtr")):
        mine = [r for r in rows if r["tracks"] == m and r["world"] == kind]
        old = next(r for r in mine if r["encoder"].startswith("before"))
        new = next(r for r in mine if r["encoder"] == "now (v2, zstd 1)")
        print(
            f"{kind} {m} tracks: v2 is {old['bytes'] / new['bytes']:.2f}x smaller and "
            f"{old['round_trip_ms'] / new['round_trip_ms']:.1f}x faster round trip than v1"
        )
    write_figures(args.json, {"torch_threads": 1, "rows": rows})


if __name__ == "__main__":
    main()
