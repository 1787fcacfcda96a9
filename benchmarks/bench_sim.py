"""Simulator speed: one full locale-a frame, and footprint-culled vs dense ray casting.

Prints, side by side in one run:
* seconds per locale-a frame (every cooperating agent's sweep + ground truth);
* one agent's sweep with the project's footprint-culled caster against a dense
  reference that slab-tests every ray against every box (the usual numpy
  approach), checked to return the same hits; the ratio is the speed-up.

Usage: python benchmarks/bench_sim.py [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.sim.ids import GROUND_ID
from conductor.sim.lidar import LidarSensor
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator


def dense_cast(sensor: LidarSensor, origin, yaw, boxes, ids, chunk=16384):
    """Reference: every ray against every box (float64), plus the ground plane."""
    d = sensor.directions.reshape(-1, 3).astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    t_best = np.full(len(d), np.inf)
    id_best = np.zeros(len(d), np.int32)
    down = d[:, 2] < -1e-9
    t_best[down] = origin[2] / -d[down, 2]
    id_best[down] = GROUND_ID
    b = boxes.astype(np.float64)
    cb, sb = np.cos(b[:, 6]), np.sin(b[:, 6])
    o = origin[None, :] - b[:, :3]
    ox, oy, oz = cb * o[:, 0] + sb * o[:, 1], -sb * o[:, 0] + cb * o[:, 1], o[:, 2]
    half = b[:, 3:6] / 2
    for start in range(0, len(d), chunk):
        dd = d[start : start + chunk]
        dx = dd[:, None, 0] * cb + dd[:, None, 1] * sb
        dy = -dd[:, None, 0] * sb + dd[:, None, 1] * cb
        dz = np.broadcast_to(dd[:, None, 2], dx.shape)
        t_near = np.full(dx.shape, -np.inf)
        t_far = np.full(dx.shape, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for dirs, org, h in ((dx, ox, half[:, 0]), (dy, oy, half[:, 1]), (dz, oz, half[:, 2])):
                t1, t2 = (-h - org) / dirs, (h - org) / dirs
                t_near = np.maximum(t_near, np.minimum(t1, t2))
                t_far = np.minimum(t_far, np.maximum(t1, t2))
        t_hit = np.where(t_near > 0, t_near, t_far)
        t_hit = np.where((t_far >= t_near) & (t_hit > 0), t_hit, np.inf)
        k = np.argmin(t_hit, axis=1)
        tk = t_hit[np.arange(len(dd)), k]
        better = tk < t_best[start : start + chunk]
        t_best[start : start + chunk][better] = tk[better]
        id_best[start : start + chunk][better] = ids[k[better]]
    ok = (t_best <= sensor.config.max_range) & (t_best >= sensor.config.min_range)
    return np.where(ok, id_best, 0).reshape(sensor.directions.shape[:2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    set_compute_threads(2)

    sim = LocaleSimulator(LOCALE_A, seed=0)
    frame_s, n_agents = [], []
    for _ in range(args.frames):
        t0 = time.perf_counter()
        frame = sim.step()
        frame_s.append(time.perf_counter() - t0)
        n_agents.append(frame.n_cooperating)

    objects = sim.objects()
    boxes = np.concatenate([objects.boxes, sim.locale.structures])
    ids = np.concatenate([objects.ids, 2 + np.arange(len(sim.locale.structures))]).astype(np.int32)
    origin = sim.rsu_origin
    rng = np.random.default_rng(0)
    culled_s, dense_s = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        hits = sim.rsu_sensor.cast(origin, 0.0, boxes, ids, rng)
        culled_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ref = dense_cast(sim.rsu_sensor, origin, 0.0, boxes, ids)
        dense_s.append(time.perf_counter() - t0)
    agree = float(np.mean(hits.hit_id == ref))
    culled, dense = statistics.median(culled_s), statistics.median(dense_s)
    figures = {
        "frame_s_mean": statistics.mean(frame_s),
        "frame_s_max": max(frame_s),
        "n_cooperating_mean": statistics.mean(n_agents),
        "rays_per_sweep": int(hits.range.size),
        "boxes": int(len(boxes)),
        "rsu_sweep_culled_s": culled,
        "rsu_sweep_dense_s": dense,
        "speedup": dense / culled,
        "hit_id_agreement": agree,
    }
    print(
        f"locale-a frame: {figures['frame_s_mean']:.3f} s mean, {figures['frame_s_max']:.3f} s max "
        f"over {args.frames} frames (mean N = {figures['n_cooperating_mean']:.1f} sweeps/frame)"
    )
    print(
        f"RSU sweep, {figures['rays_per_sweep']} rays x {figures['boxes']} boxes: "
        f"culled {culled * 1e3:.1f} ms, dense {dense * 1e3:.1f} ms, "
        f"speed-up {figures['speedup']:.1f}x, hit ids agree on {100 * agree:.3f}% of rays"
    )
    write_figures(args.json, figures)


if __name__ == "__main__":
    main()
