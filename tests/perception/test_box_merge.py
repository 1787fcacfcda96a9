import numpy as np
import pytest

from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou
from conductor.perception.box_merge import merge_boxes

CAR = (4.5, 1.8, 1.5)


def boxes(rows, scores, labels=None) -> Detections:
    b = np.array([[x, y, 0.0, *CAR, yaw] for x, y, yaw in rows], np.float32).reshape(-1, 7)
    lab = np.zeros(len(b), np.int8) if labels is None else np.array(labels, np.int8)
    return Detections(b, np.array(scores, np.float32), lab, 0.0)


def test_two_agents_views_of_one_car_that_overlap_little_are_one_box_only_under_wbf():
    a = boxes([(0.0, 0.0, 0.0)], [0.75])
    b = boxes([(0.0, 1.4, 0.0)], [0.25])  # 1.4 m aside: IoU 0.125, below NMS's 0.15
    assert bev_iou(a.boxes, b.boxes)[0, 0] < 0.15
    assert len(merge_boxes([a, b], 0.15, 0.0, "nms")) == 2  # the duplicate survives
    wbf = merge_boxes([a, b], 0.15, 0.0, "wbf")
    assert len(wbf) == 1
    np.testing.assert_allclose(wbf.boxes[0, :2], [0.0, 0.35], atol=1e-6)  # score-weighted
    assert wbf.scores[0] == pytest.approx(1 - 0.25 * 0.75)  # both agents' evidence


def test_two_boxes_of_one_agent_stay_two_objects_even_within_the_gate():
    a = boxes([(0.0, 0.0, 0.0), (0.0, 1.4, 0.0)], [0.9, 0.8])
    b = boxes([(0.0, 0.1, 0.0)], [0.7])
    wbf = merge_boxes([a, b], 0.15, 0.0, "wbf")
    assert len(wbf) == 2
    # agent b's box joined the first car (nearer), so the second is agent a's alone
    np.testing.assert_allclose(wbf.boxes[1, :2], [0.0, 1.4], atol=1e-6)
    assert wbf.boxes[0, 1] == pytest.approx(0.7 * 0.1 / 1.6, abs=1e-6)


def test_a_box_joins_the_cluster_it_overlaps_most():
    a = boxes([(0.0, 0.0, 0.0), (0.0, 2.6, 0.0)], [0.9, 0.8])  # two cars, adjacent lanes
    b = boxes([(0.0, 1.8, 0.0)], [0.4])  # overlaps the second more (IoU) than the first
    wbf = merge_boxes([a, b], 0.15, 0.0, "wbf")
    assert len(wbf) == 2
    assert wbf.boxes[0, 1] == pytest.approx(0.0)
    assert wbf.boxes[1, 1] == pytest.approx((0.8 * 2.6 + 0.4 * 1.8) / 1.2, abs=1e-5)


def test_a_member_pointing_the_other_way_is_turned_before_the_headings_are_averaged():
    a = boxes([(0.0, 0.0, 0.1)], [0.5])
    b = boxes([(0.2, 0.0, np.pi - 0.1)], [0.5])  # the same axis, read backwards
    wbf = merge_boxes([a, b], 0.15, 0.0, "wbf")
    assert len(wbf) == 1
    assert wbf.boxes[0, 6] == pytest.approx(0.0, abs=1e-6)  # not ≈ π/2


def test_evidence_from_several_agents_passes_a_threshold_one_agents_weak_box_does_not():
    weak = [boxes([(0.0, 0.0, 0.0)], [0.3]), boxes([(0.2, 0.0, 0.0)], [0.3])]
    ghost = boxes([(30.0, 0.0, 0.0)], [0.35])
    merged = merge_boxes([*weak, ghost], 0.15, 0.0, "wbf", min_score=0.45)
    assert len(merged) == 1 and merged.boxes[0, 0] == pytest.approx(0.1)
    assert merged.scores[0] == pytest.approx(0.51)
    everything = merge_boxes([*weak, ghost], 0.15, 0.0, "wbf", min_score=0.0)
    assert everything.scores.tolist() == pytest.approx([0.51, 0.35])  # best first
    assert len(merge_boxes([*weak, ghost], 0.15, 0.0, "nms")) == 2  # NMS: no threshold


def test_far_apart_boxes_are_kept_apart_with_their_own_scores_and_classes_best_first():
    a = boxes([(0.0, 0.0, 0.0)], [0.4], labels=[1])
    b = boxes([(20.0, 0.0, 0.0)], [0.8], labels=[2])
    wbf = merge_boxes([a, b], 0.15, 3.0, "wbf", min_score=0.0)
    assert wbf.scores.tolist() == pytest.approx([0.8, 0.4])
    assert wbf.labels.tolist() == [2, 1]
    assert wbf.t_sense == 3.0


def test_many_agents_noisy_views_give_a_steadier_box_than_the_nms_merge():
    """The late-fusion jitter the closed loop met: ten agents see one car each with
    0.3 m of error; NMS keeps whichever scored best, WBF their weighted mean."""
    rng = np.random.default_rng(7)
    kept = {"nms": [], "wbf": []}
    for _ in range(40):
        per_agent = [
            boxes([(*rng.normal(0.0, 0.3, 2), 0.0)], [rng.uniform(0.3, 0.9)]) for _ in range(10)
        ]
        for m in kept:
            merged = merge_boxes(per_agent, 0.15, 0.0, m)
            best = int(np.argmin(np.hypot(*merged.boxes[:, :2].T)))
            kept[m].append(merged.boxes[best, :2])
    spread = {m: float(np.linalg.norm(np.std(v, axis=0))) for m, v in kept.items()}
    assert spread["wbf"] < 0.5 * spread["nms"]


def test_the_merges_are_named_and_an_empty_merge_is_empty():
    with pytest.raises(ConfigError, match="wbf"):
        merge_boxes([], 0.15, 0.0, "mean")  # type: ignore[arg-type]
    for m in ("nms", "wbf"):
        assert len(merge_boxes([], 0.15, 0.0, m)) == 0
        assert len(merge_boxes([boxes([], [])], 0.15, 0.0, m)) == 0
