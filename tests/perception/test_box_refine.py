import numpy as np
import pytest

from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError
from conductor.perception.box_refine import RefineConfig, refine_boxes


def _dets(rows, scores, labels=None) -> Detections:
    boxes = np.array(rows, np.float32).reshape(-1, 7)
    n = len(boxes)
    lab = np.zeros(n, np.int8) if labels is None else np.array(labels, np.int8)
    return Detections(boxes, np.array(scores, np.float32), lab, 1.0)


MATCH_ONLY = RefineConfig()  # the default: moves, adds none
ADD = RefineConfig(add_unmatched=0.49)


def car(x, y, yaw=0.0, length=4.5):
    return [x, y, 0.8, length, 1.9, 1.6, yaw]


def test_a_fused_box_moves_to_the_score_weighted_mean_of_itself_and_the_agents_boxes():
    fused = _dets([car(10.0, 0.0)], [0.8], [2])
    a = _dets([car(11.0, 0.0, length=5.0)], [0.8])
    b = _dets([car(10.6, 0.4)], [0.4])
    out = refine_boxes(fused, [a, b], RefineConfig(score="fused"))
    # weights 0.8 (fused), 0.8, 0.4: x = (8 + 8.8 + 4.24) / 2
    assert out.boxes[0, 0] == pytest.approx((0.8 * 10 + 0.8 * 11 + 0.4 * 10.6) / 2.0, abs=1e-5)
    assert out.boxes[0, 1] == pytest.approx(0.4 * 0.4 / 2.0, abs=1e-5)
    assert out.boxes[0, 3] == pytest.approx((0.8 * 4.5 + 0.8 * 5.0 + 0.4 * 4.5) / 2.0, abs=1e-5)
    # the decision stays the fused map's: class, time, and (asked to) the score
    np.testing.assert_array_equal(out.scores, fused.scores)
    np.testing.assert_array_equal(out.labels, fused.labels)
    assert out.t_sense == fused.t_sense
    # the fused box's weight scales its pull; 0 leaves the agents' mean
    alone = refine_boxes(fused, [a, b], RefineConfig(fused_weight=0.0))
    assert alone.boxes[0, 0] == pytest.approx((0.8 * 11 + 0.4 * 10.6) / 1.2, abs=1e-5)


def test_boxes_no_agent_reports_are_kept_and_far_boxes_never_pull():
    fused = _dets([car(10.0, 0.0), car(-20.0, 5.0)], [0.9, 0.5])
    far = _dets([car(10.0, 6.0), car(40.0, 0.0)], [0.85, 0.85])  # the next lane over; elsewhere
    out = refine_boxes(fused, [far], MATCH_ONLY)
    np.testing.assert_array_equal(out.boxes, fused.boxes)
    # asked to add, the far boxes are new objects, published beside the fused ones unmoved
    added = refine_boxes(fused, [far], ADD)
    assert len(added) == 4
    np.testing.assert_array_equal(added.boxes[np.isin(added.scores, fused.scores)], fused.boxes)
    assert len(refine_boxes(fused, [])) == 2
    empty = _dets(np.zeros((0, 7)), [])
    assert len(refine_boxes(empty, [far], MATCH_ONLY)) == 0


def test_each_agent_box_refines_one_fused_box_the_higher_scoring_first():
    # two fused boxes of one object 1 m apart (a duplicate); one agent box between them
    fused = _dets([car(10.0, 0.0), car(11.0, 0.0)], [0.4, 0.9])
    agent = _dets([car(10.6, 0.0)], [0.9])
    out = refine_boxes(fused, [agent])
    assert out.boxes[1, 0] == pytest.approx((0.9 * 11.0 + 0.9 * 10.6) / 1.8, abs=1e-5)
    assert out.boxes[0, 0] == pytest.approx(10.0)  # nothing left for the weaker one
    # an agent contributes at most one box to a fused box: its best match
    two = _dets([car(10.9, 0.0), car(12.2, 0.0)], [0.5, 0.9])
    one = refine_boxes(_dets([car(11.0, 0.0)], [0.9]), [two])
    assert one.boxes[0, 0] == pytest.approx((0.9 * 11.0 + 0.5 * 10.9) / 1.4, abs=1e-5)


def test_a_box_read_backwards_does_not_turn_the_fused_heading():
    fused = _dets([car(0.0, 0.0, yaw=0.1)], [0.6])
    flipped = _dets([car(0.2, 0.0, yaw=0.1 + np.pi)], [0.6])
    out = refine_boxes(fused, [flipped])
    assert out.boxes[0, 6] == pytest.approx(0.1, abs=1e-5)


def test_members_below_the_score_floor_are_ignored():
    fused = _dets([car(10.0, 0.0)], [0.8])
    weak = _dets([car(11.0, 0.0)], [0.25])
    assert refine_boxes(fused, [weak]).boxes[0, 0] > 10.0
    out = refine_boxes(fused, [weak], RefineConfig(min_member_score=0.3))
    assert out.boxes[0, 0] == pytest.approx(10.0)


def test_supported_boxes_can_rank_by_the_evidence_of_every_view():
    fused = _dets([car(10.0, 0.0), car(-20.0, 5.0)], [0.5, 0.6])
    agents = [_dets([car(10.2, 0.0)], [0.5]), _dets([car(10.1, 0.1)], [0.6])]
    kept = refine_boxes(fused, agents, RefineConfig(score="fused"))
    np.testing.assert_array_equal(kept.scores, fused.scores)
    evidence = refine_boxes(fused, agents)  # the default
    assert evidence.scores[0] == pytest.approx(1 - 0.5 * 0.5 * 0.4)
    assert evidence.scores[1] == pytest.approx(0.6)  # no agent reports it


def test_confident_objects_only_the_agents_hold_are_added_when_asked():
    fused = _dets([car(10.0, 0.0)], [0.8], [0])
    # the fused map lost a cyclist at (0, 20) that two agents see; a third agent's lone
    # weak box elsewhere is a false positive of its own; a second box of the fused car
    cyclist = [0.0, 20.0, 0.8, 1.8, 0.6, 1.7, 0.0]
    agents = [
        _dets([cyclist, car(10.3, 0.0)], [0.47, 0.7], [4, 0]),
        _dets([cyclist], [0.36], [4]),
        _dets([car(-30.0, 0.0), car(10.9, 0.0)], [0.25, 0.3]),
    ]
    assert len(refine_boxes(fused, agents)) == 1  # by default nothing is added
    out = refine_boxes(fused, agents, RefineConfig(add_unmatched=0.49))
    assert len(out) == 2
    added = int(np.flatnonzero(out.labels == 4)[0])
    assert out.scores[added] == pytest.approx(1 - 0.53 * 0.64, abs=1e-5)
    np.testing.assert_allclose(out.boxes[added, :2], [0.0, 20.0], atol=1e-5)
    assert np.all(np.diff(out.scores) <= 0)  # highest score first
    # nothing near the fused car is added twice, and a cut above the evidence adds nothing
    assert len(refine_boxes(fused, agents, RefineConfig(add_unmatched=0.7))) == 1
    # with no fused box at all, the agents' confident objects alone: the car (0.7 and
    # 0.3 from two agents) and the cyclist, not the lone 0.25
    empty = _dets(np.zeros((0, 7)), [])
    alone = refine_boxes(empty, agents, RefineConfig(add_unmatched=0.49))
    assert sorted(alone.labels.tolist()) == [0, 4]
    assert alone.scores[0] == pytest.approx(1 - 0.3 * 0.7, abs=1e-5)


def test_an_added_object_can_be_required_to_have_several_views():
    fused = _dets([car(10.0, 0.0)], [0.8], [0])
    cyclist = [0.0, 20.0, 0.8, 1.8, 0.6, 1.7, 0.0]
    # one agent alone is sure of a phantom far away; two agents see the cyclist
    agents = [
        _dets([cyclist, car(40.0, -6.0)], [0.5, 0.95], [4, 0]),
        _dets([cyclist], [0.4], [4]),
    ]
    one_view = refine_boxes(fused, agents, RefineConfig(add_unmatched=0.49))
    assert len(one_view) == 3  # the phantom too
    two_views = refine_boxes(fused, agents, RefineConfig(add_unmatched=0.49, add_min_views=2))
    assert sorted(two_views.labels.tolist()) == [0, 4]
    np.testing.assert_allclose(two_views.boxes[two_views.labels == 4, :2], [[0.0, 20.0]])
    # three views asked, two seen: nothing added
    assert len(refine_boxes(fused, agents, RefineConfig(add_unmatched=0.49, add_min_views=3))) == 1


def test_the_config_is_checked():
    bad_configs = (
        dict(fused_weight=-1.0), dict(iou=float("nan")), dict(gate_m=-0.5),
        dict(score="max"), dict(add_unmatched=1.5), dict(add_min_views=0),
        dict(add_min_views=1.5), dict(add_min_views=True), dict(add_gate_m=-1.0),
        dict(add_speed_mps=float("inf")),
    )  # fmt: skip
    for bad in bad_configs:
        with pytest.raises(ConfigError):
            RefineConfig(**bad)


def test_the_edge_refines_with_the_boxes_each_message_carries(tiny_config):
    from dataclasses import replace

    import torch

    from conductor.core.geometry import pose_matrix
    from conductor.perception import codec
    from conductor.perception.grid import BevGrid
    from conductor.perception.model import PerceptionConfig, WorldFusion
    from conductor.sim.simulator import LocaleSimulator

    grid = BevGrid(half_extent=25.6, voxel=0.8)
    model = WorldFusion(PerceptionConfig(grid=grid)).eval()
    torch.nn.init.constant_(model.heads.cls.bias, 0.0)  # untrained: objects everywhere
    # a contributor's message carries its own detections, in its grid's frame
    scan = next(LocaleSimulator(tiny_config, 0).frames(0.1)).agents[1]
    msg, out = model.message_of(scan)
    own = model.local_detections(out.heads)
    sent = model.decode(msg.payload).boxes
    assert len(own) > 0 and sent.shape == (len(own), 9)
    np.testing.assert_allclose(sent[:, :6], own.boxes[:, :6], atol=0.006)  # centimetres
    np.testing.assert_allclose(sent[:, 7], own.scores, atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(sent[:, 8], own.labels)
    # the contributor's own boxes in the locale frame reuse the ones decoded for the uplink
    assert out.local is not None
    mine = model.agent_detections(out, msg.pose, msg.t_sense)
    again = model.decode_heads(out.heads, msg.pose, msg.t_sense)
    for a, b in ((mine.boxes, again.boxes), (mine.scores, again.scores)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(mine.labels, again.labels)
    assert mine.t_sense == msg.t_sense and not np.array_equal(mine.boxes, own.boxes)
    quiet = WorldFusion(PerceptionConfig(grid=grid, uplink_boxes=False)).eval()
    quiet.load_state_dict(model.state_dict())
    quiet_msg, quiet_out = quiet.message_of(scan)
    assert quiet.decode(quiet_msg.payload).boxes.shape[0] == 0
    assert quiet_out.local is None  # nothing decoded: the boxes come from the heads
    np.testing.assert_array_equal(
        quiet.agent_detections(quiet_out, quiet_msg.pose, 0.0).boxes,
        quiet.decode_heads(quiet_out.heads, quiet_msg.pose, 0.0).boxes,
    )
    # the edge turns each message's boxes into the locale frame by the pose it came with
    side, c = grid.out_size, model.config.net.compressed_channels
    blank = (np.zeros((c, side, side), np.float32), np.zeros((2, side, side), np.float32))
    cav_box = np.array([[2.0, 0.0, -1.0, 4.5, 1.9, 1.6, 0.0, 0.9, 0.0]], np.float32)
    cav_pose = pose_matrix(8.0, 3.0, 1.8, np.pi / 2)  # facing north: its +x is the locale's +y
    seen = blank[1].copy()
    seen[0, 16, 17] = 0.9  # the CAV's PSM where its box is (x = 2 m, y = 0 in its grid)
    decoded = [
        model.decode(codec.encode(*blank)),
        model.decode(codec.encode(blank[0], seen, boxes=cav_box)),
    ]
    assert len(decoded[1].boxes) == 1
    poses = [pose_matrix(0.0, 0.0, 5.0, 0.0), cav_pose]
    fused = _dets([car(8.0, 5.6, yaw=np.pi / 2)], [0.9])
    moved = model.refined(fused, decoded, poses)
    assert moved.boxes[0, 1] == pytest.approx((5.6 + 5.0) / 2, abs=2e-3)  # CAV's box at y = 5
    assert moved.boxes[0, 0] == pytest.approx(8.0, abs=1e-4)
    off = replace(model.config, refine_boxes=False)
    model.config = off
    np.testing.assert_array_equal(model.refined(fused, decoded, poses).boxes, fused.boxes)


def test_the_named_rules_are_the_default_the_adding_one_and_none():
    from conductor.perception.box_refine import refine_mode

    fused = _dets([car(10.0, 0.0)], [0.8], [0])
    cyclist = [0.0, 20.0, 0.8, 1.8, 0.6, 1.7, 0.0]
    agents = [_dets([cyclist], [0.5], [4]), _dets([cyclist], [0.4], [4])]
    assert len(refine_boxes(fused, agents, refine_mode("add"))) == 2
    assert len(refine_boxes(fused, agents, refine_mode("on"))) == 1  # the default adds none
    assert refine_mode("off") is None
    with pytest.raises(ConfigError):
        refine_mode("yes")


def test_an_older_message_s_box_of_a_moving_object_is_not_a_second_object():
    # the fused map holds a car at x = 10; an agent's message 0.4 s older saw it 5.2 m
    # back (13 m/s): no overlap, beyond the 1.5 m gate, within the gate grown by its age
    # (1.5 + 15 m/s × 0.4 s)
    fused = _dets([car(10.0, 0.0)], [0.8], [0])
    stale = [_dets([car(4.8, 0.0)], [0.9], [0])]
    near = RefineConfig(add_unmatched=0.49, add_gate_m=None)  # the match gate, 1.5 m
    assert len(refine_boxes(fused, stale, near)) == 2  # ages unknown: a second car
    assert len(refine_boxes(fused, stale, near, ages_s=[0.4])) == 1
    assert len(refine_boxes(fused, stale, near, ages_s=[-0.4])) == 1  # newer: the same
    assert len(refine_boxes(fused, stale, near, ages_s=[0.2])) == 2  # 4.5 m reach: another
    # a car that far off in a message as new as the map is another car
    assert len(refine_boxes(fused, stale, near, ages_s=[0.0])) == 2
    with pytest.raises(ConfigError):
        refine_boxes(fused, stale, near, ages_s=[0.1, 0.2])


def test_an_agents_box_beside_a_fused_box_is_that_object_not_a_second_one():
    # the agents see a partly hidden car 2 m to the side of where the fused map has it:
    # beyond the 1.5 m match (so it does not move the fused box), no overlap
    fused = _dets([car(10.0, 0.0)], [0.3], [0])
    beside = [_dets([car(10.0, 2.0)], [0.6]), _dets([car(10.2, 2.1)], [0.5])]
    assert len(refine_boxes(fused, beside, ADD)) == 1  # the 3 m gate: the same car
    assert len(refine_boxes(fused, beside, RefineConfig(add_unmatched=0.49, add_gate_m=None))) == 2
    # a car in the next lane over (3.5 m) is another car
    lane = [_dets([car(10.0, 3.5)], [0.6]), _dets([car(10.2, 3.6)], [0.5])]
    assert len(refine_boxes(fused, lane, ADD)) == 2
