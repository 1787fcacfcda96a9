"""Prototype probe: does gating weak contributors out of a cell's attention stop
"more contributors" from costing recall? (issue #19 / #20). Dev seeds only.

Encodes each frame once, then fuses the RSU with the occlusion-aware top-K CAVs
(K = 4, 8, 12, all) under several attention variants; prints AP@0.5 and the
RSU-occluded recall of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from conductor.control.selection import DISTANCE_GATE_M, eligible
from conductor.control.selectors import BlindCellSelector
from conductor.core.threads import set_compute_threads
from conductor.eval.detection import DetectionAccumulator
from conductor.eval.detection_eval import _selected, ground_truth
from conductor.perception.dataset import simulated_frames, validation_runs
from conductor.perception.fusion import pairwise_theta
from conductor.perception.model import WorldFusion, weights_for
from conductor.perception.sparse_fusion import _linear_layers, warped_rows


def agent_rows(layers, decoded, theta):
    at, sampled, psm = warped_rows(layers, decoded, theta)
    _, h, w = decoded.shape
    return at, sampled, np.log(psm / (1.0 - psm)).astype(np.float32), (h, w)


def fuse(rows, beta, margin=None, topm=None):
    (h, w) = rows[0][3]
    c = rows[0][1].shape[1]
    query = np.zeros((h * w, c), np.float32)
    query[rows[0][0]] = rows[0][1]
    at = np.concatenate([r[0] for r in rows])
    sampled = np.concatenate([r[1] for r in rows])
    logit = np.concatenate([r[2] for r in rows])
    if at.size == 0:
        return torch.from_numpy(query).t().contiguous().reshape(c, h, w)
    score = np.einsum("nc,nc->n", sampled, query[at]) / np.float32(np.sqrt(c)) + beta * logit
    keep = np.ones(at.size, bool)
    if margin is not None:
        best = np.full(h * w, -np.inf, np.float32)
        np.maximum.at(best, at, logit)
        keep &= logit >= best[at] - margin
    if topm is not None:
        order = np.lexsort((-logit, at))
        sorted_at = at[order]
        start = np.r_[0, np.flatnonzero(np.diff(sorted_at)) + 1]
        rank = np.arange(at.size) - np.repeat(start, np.diff(np.r_[start, at.size]))
        r = np.empty(at.size, np.int64)
        r[order] = rank
        keep &= r < topm
    at, sampled, score = at[keep], sampled[keep], score[keep]
    mx = np.full(h * w, -np.inf, np.float32)
    np.maximum.at(mx, at, score)
    e = np.exp(score - mx[at])
    den = np.zeros(h * w, np.float32)
    np.add.at(den, at, e)
    acc = np.zeros((h * w, c), np.float32)
    np.add.at(acc, at, e[:, None] * sampled)
    out = query.copy()
    seen = den > 0
    out[seen] = acc[seen] / den[seen, None]
    return torch.from_numpy(out).t().contiguous().reshape(c, h, w)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="locale-a")
    p.add_argument("--seeds", default="50,51")
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--world", default="ideal")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    set_compute_threads(a.threads)
    model = WorldFusion.load(weights_for(a.world))
    model.eval()
    beta0 = float(model.confidence_weight)
    layers = _linear_layers(model.decompressor)
    variants = {"base": dict(beta=beta0)}
    for b in (2.0,):
        variants[f"beta{b:g}"] = dict(beta=b)
    for m in (2.0,):
        variants[f"margin{m:g}"] = dict(beta=beta0, margin=m)
    for t in (3,):
        variants[f"top{t}"] = dict(beta=beta0, topm=t)
    ks = ["4", "8", "12", "gate", "all"]
    acc = {(v, k): DetectionAccumulator() for v in variants for k in ks}
    seeds = tuple(int(s) for s in a.seeds.split(","))
    _, frames = simulated_frames(validation_runs(a.preset, seeds, a.seconds, a.world))
    selector = BlindCellSelector()
    grid = model.config.grid
    t0 = time.time()
    n = 0
    with torch.inference_mode():
        for frame in frames:
            messages = [model.message_of(s)[0] for s in frame.agents]
            decoded = [model.decode(m.payload) for m in messages]
            poses = [m.pose for m in messages]
            rows = [
                agent_rows(layers, d, pairwise_theta(pp, poses[0], grid))
                for d, pp in zip(decoded, poses, strict=True)
            ]
            n_cav = len(messages) - 1
            subsets = {}
            xy = np.array([pp[:2, 3] - poses[0][:2, 3] for pp in poses[1:]]).reshape(-1, 2)
            gated = [0, *(1 + np.flatnonzero(eligible(xy, DISTANCE_GATE_M))).tolist()]
            for k in ks:
                kk = n_cav if k in ("all", "gate") else min(int(k), n_cav)
                if k == "all" or n_cav == 0:
                    subsets[k] = list(range(n_cav + 1))
                elif k == "gate":
                    subsets[k] = gated
                else:
                    sel = _selected(selector, decoded, poses, grid, kk)
                    subsets[k] = [0, *sorted(1 + int(c) for c in sel)]
            gt = ground_truth(frame, model, 3)
            for v, kw in variants.items():
                for k, idx in subsets.items():
                    feats = fuse([rows[i] for i in idx], **kw)
                    det = model.detect(feats, poses[0], frame.t)
                    acc[(v, k)].add(det.boxes, det.scores, *gt)
            n += 1
            print(f"frame {n} agents {len(messages)} {time.time() - t0:.0f}s", flush=True)
    print(f"{a.preset} seeds {a.seeds} {n} frames, beta0 {beta0:g}")
    print("variant   " + "".join(f"| K={k} AP50 occR occR@P " for k in ks))
    for v in variants:
        cells = []
        for k in ks:
            s = acc[(v, k)].summary()
            cells.append(
                f"| {s['ap@0.5']:.3f} {s['rsu_occluded_recall']:.3f} "
                f"{s['rsu_occluded_recall_at_precision']:.3f} "
            )
        print(f"{v:9s} " + "".join(cells))


if __name__ == "__main__":
    main()
