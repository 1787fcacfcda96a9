import numpy as np
import pytest

from conductor.control.selectors import BlindCellSelector
from conductor.eval.detection import DetectionAccumulator


def _boxes(xy):
    b = np.zeros((len(xy), 7), np.float32)
    b[:, :2] = xy
    b[:, 3:6] = (4.5, 1.9, 1.6)
    return b


GT = _boxes([(0.0, 0.0), (10.0, 0.0), (20.0, 0.0), (30.0, 0.0)])
OCCLUDED = np.array([False, False, True, True])
HIDDEN = np.array([False, False, False, True])


def test_perfect_detections_score_one_everywhere():
    acc = DetectionAccumulator()
    acc.add(GT.copy(), np.array([0.9, 0.8, 0.7, 0.6]), GT, OCCLUDED, HIDDEN)
    s = acc.summary()
    for key in ("ap@0.3", "ap@0.5", "ap@0.7", "recall", "precision", "rsu_occluded_recall"):
        assert s[key] == pytest.approx(1.0)
    assert s["rsu_hidden_recall"] == pytest.approx(1.0)


def test_ap_ranks_detections_across_frames():
    acc = DetectionAccumulator()
    acc.add(_boxes([(50.0, 50.0)]), np.array([0.9]), GT[:1], OCCLUDED[:1])
    acc.add(GT[:1].copy(), np.array([0.5]), GT[:1], OCCLUDED[:1])  # another frame
    s = acc.summary()
    # ranked globally the FP of frame 1 comes first: recall 1/2 reached at precision 1/2
    assert s["ap@0.5"] == pytest.approx(0.25)
    assert s["recall"] == pytest.approx(0.5)  # one of two ground-truth objects
    assert s["precision"] == pytest.approx(0.5)


def test_recall_at_matched_precision_cuts_the_ranked_list():
    acc = DetectionAccumulator(matched_precision=0.75)
    det = _boxes([(0.3, 0), (10.2, 0), (60, 0), (20.5, 0), (70, 0), (30.4, 0)])
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    acc.add(det, scores, GT, OCCLUDED, HIDDEN)
    # cumulative precision: 1, 1, 2/3, 3/4, 3/5, 2/3 -> the cut keeps the first four
    at = acc.at_precision(0.75)
    assert at["recall"] == pytest.approx(0.75)
    assert at["rsu_occluded_recall"] == pytest.approx(0.5)
    assert at["rsu_hidden_recall"] == pytest.approx(0.0)
    assert at["score"] == pytest.approx(0.6)
    low = acc.at_precision(0.5)
    assert low["recall"] == pytest.approx(1.0) and low["rsu_hidden_recall"] == pytest.approx(1.0)
    assert acc.summary()["rsu_occluded_recall_at_precision"] == pytest.approx(0.5)
    assert np.isnan(acc.at_precision(1.01)["recall"])


def test_centre_matching_is_one_to_one_within_the_gate():
    acc = DetectionAccumulator()
    # two detections on one object, one 1.6 m off another: one match only
    acc.add(
        _boxes([(0.1, 0), (0.2, 0), (11.6, 0)]), np.array([0.9, 0.8, 0.7]), GT[:2], OCCLUDED[:2]
    )
    s = acc.summary()
    assert s["recall"] == pytest.approx(0.5)
    assert s["precision"] == pytest.approx(1 / 3)
    assert acc.at_precision(0.0)["recall"] == pytest.approx(0.5)


def test_occlusion_gain_sets_fusion_against_rsu_only_with_its_ceiling():
    from conductor.eval.detection_eval import occlusion_gain

    def summary(occ, hid):
        return {
            "rsu_occluded_recall": occ,
            "rsu_occluded_recall_at_precision": occ,
            "rsu_hidden_recall": hid,
            "rsu_hidden_recall_at_precision": hid,
        }

    rows = occlusion_gain({"rsu-only": summary(0.8, 0.0), "rsu+all": summary(0.9, 0.6)})
    assert [(r["flag"], r["operating_point"]) for r in rows] == [
        ("line of sight", "own threshold"),
        ("line of sight", "matched precision"),
        ("point count", "own threshold"),
        ("point count", "matched precision"),
    ]
    assert rows[0]["ratio"] == pytest.approx(0.9 / 0.8)
    # recall cannot pass 1, so no fusion reaches more than 1 / 0.8 on this flag
    assert rows[0]["ceiling"] == pytest.approx(1.25)
    assert rows[2]["ratio"] is None and rows[2]["ceiling"] is None
    assert rows[2]["rsu+all"] == pytest.approx(0.6)


def test_precision_recall_curves_follow_every_score_cut():
    acc = DetectionAccumulator()
    # frame 1: a hit on gt 0 (0.9), a false box far away (0.8), a hit on occluded gt 2 (0.7)
    acc.add(_boxes([(0.0, 0.0), (80.0, 80.0), (20.0, 0.3)]), np.array([0.9, 0.8, 0.7]),
            GT, OCCLUDED, HIDDEN)  # fmt: skip
    # frame 2: the hidden gt 3 found last, shifted 1 m (a centre hit, IoU < 0.7)
    acc.add(_boxes([(31.0, 0.0)]), np.array([0.6]), GT[3:], OCCLUDED[3:], HIDDEN[3:])
    c = acc.pr_curve("centre")
    assert c["score"] == [0.9, 0.8, 0.7, 0.6]
    np.testing.assert_allclose(c["precision"], [1, 0.5, 2 / 3, 0.75])
    np.testing.assert_allclose(c["recall"], [0.2, 0.2, 0.4, 0.6])  # 5 ground-truth objects
    np.testing.assert_allclose(c["rsu_occluded_recall"], [0, 0, 1 / 3, 2 / 3])
    np.testing.assert_allclose(c["rsu_hidden_recall"], [0, 0, 0, 0.5])
    strict = acc.pr_curve("iou@0.7")
    assert strict["recall"][-1] < c["recall"][-1]  # the shifted box fails IoU 0.7
    assert "rsu_occluded_recall" not in strict
    long = DetectionAccumulator()
    for k in range(500):
        long.add(_boxes([(0.0, 0.0)]), np.array([1.0 - k / 1000]), GT[:1], OCCLUDED[:1])
    assert len(long.pr_curve("centre", points=101)["recall"]) == 101
    with pytest.raises(ValueError):
        acc.pr_curve("iou@0.9")


def test_the_selected_setting_picks_the_cav_that_sees_into_the_rsus_blind_cells():
    from conductor.core.geometry import pose_matrix
    from conductor.eval.detection_eval import _selected
    from conductor.perception import codec
    from conductor.perception.grid import BevGrid

    grid = BevGrid(half_extent=16.0, voxel=0.5)  # 32 x 32 output cells
    side = grid.out_size
    blank = np.zeros((8, side, side), np.float32)

    def message(conf: np.ndarray) -> codec.Decoded:
        return codec.Decoded.from_dense(blank, conf > 0.05, np.stack([conf, conf]))

    rsu_conf = np.zeros((side, side), np.float32)
    seeing = np.zeros((side, side), np.float32)
    seeing[10:14, 20:24] = 0.9  # an object in a cell the RSU is blind to
    poses = [pose_matrix(0.0, 0.0, 5.0, 0.0)] + [pose_matrix(0.0, 0.0, 1.8, 0.0)] * 3
    decoded = [message(rsu_conf), message(rsu_conf), message(seeing), message(rsu_conf)]
    chosen = _selected(BlindCellSelector(), decoded, poses, grid, 1)
    assert list(chosen) == [1]  # the second CAV (index 1 in the CAV list)
