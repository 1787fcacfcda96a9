import numpy as np
import pytest

from conductor.eval.mot_metrics import MotAccumulator

mm = pytest.importorskip("motmetrics")


def _scenario(seed):
    """Objects moving with noise, hypotheses with misses, false positives and id swaps."""
    rng = np.random.default_rng(seed)
    n = 8
    start = rng.uniform(-20, 20, (n, 2))
    vel = rng.uniform(-1, 1, (n, 2))
    frames = []
    hyp_id = {g: 100 + g for g in range(n)}
    for k in range(40):
        gt_ids = np.array([g for g in range(n) if not (g == 3 and 10 <= k < 15)])
        gt_xy = start[gt_ids] + vel[gt_ids] * k
        keep = rng.uniform(size=len(gt_ids)) > 0.15
        if k == 20:
            hyp_id[1], hyp_id[2] = hyp_id[2], hyp_id[1]  # identity swap
        if k == 30:
            hyp_id[5] = 200  # re-identification with a new id
        h_ids = np.array([hyp_id[g] for g in gt_ids[keep]], dtype=np.int64)
        h_xy = gt_xy[keep] + rng.normal(0, 0.4, (keep.sum(), 2))
        n_fp = int(rng.integers(0, 3))
        h_ids = np.concatenate([h_ids, 900 + 10 * k + np.arange(n_fp)])
        h_xy = np.concatenate([h_xy, rng.uniform(-20, 20, (n_fp, 2))])
        frames.append((gt_ids, gt_xy, h_ids, h_xy))
    return frames


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_motmetrics(seed):
    ours = MotAccumulator(gate=2.0)
    theirs = mm.MOTAccumulator(auto_id=True)
    for gt_ids, gt_xy, h_ids, h_xy in _scenario(seed):
        ours.update(gt_ids, gt_xy, h_ids, h_xy)
        d = np.hypot(gt_xy[:, None, 0] - h_xy[None, :, 0], gt_xy[:, None, 1] - h_xy[None, :, 1])
        d = np.where(d <= 2.0, d, np.nan)
        theirs.update(gt_ids.tolist(), h_ids.tolist(), d)
    ref = mm.metrics.create().compute(
        theirs,
        metrics=["mota", "motp", "num_switches", "idf1", "num_misses", "num_false_positives"],
    )
    got = ours.summary()
    assert got["mota"] == pytest.approx(float(ref["mota"].iloc[0]), abs=1e-9)
    assert got["motp"] == pytest.approx(float(ref["motp"].iloc[0]), abs=1e-9)
    assert got["id_switches"] == float(ref["num_switches"].iloc[0])
    assert got["misses"] == float(ref["num_misses"].iloc[0])
    assert got["false_positives"] == float(ref["num_false_positives"].iloc[0])
    assert got["idf1"] == pytest.approx(float(ref["idf1"].iloc[0]), abs=1e-9)
    assert got["id_switches"] >= 2


def test_perfect_tracking():
    acc = MotAccumulator()
    for k in range(5):
        xy = np.array([[k, 0.0], [0.0, k]], float)
        acc.update(np.array([1, 2]), xy, np.array([7, 8]), xy)
    s = acc.summary()
    assert s["mota"] == 1.0 and s["idf1"] == 1.0 and s["id_switches"] == 0 and s["motp"] == 0.0
