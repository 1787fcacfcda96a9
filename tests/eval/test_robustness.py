"""Detection under contributor delay and pose error: the delay replaces only the CAVs'
messages, and the sweep's conditions are the two one-factor sweeps."""

import numpy as np
import pytest

from conductor.cli import main
from conductor.eval import detection_eval
from conductor.eval.detection_eval import EvalConfig, evaluate_detection
from conductor.eval.robustness import conditions


def test_delay_keeps_the_rsu_current_and_ages_the_cavs(scene, monkeypatch):
    frames, _, model, _ = scene
    assert len(frames) >= 3
    fused_poses = []
    real = detection_eval._fused_detect

    def spy(model, decoded, poses, idx, t_sense):
        if len(idx) == len(poses):  # the rsu+all setting
            fused_poses.append([p.copy() for p in poses])
        return real(model, decoded, poses, idx, t_sense)

    monkeypatch.setattr(detection_eval, "_fused_detect", spy)
    assert all(len(f.agents) >= 3 for f in frames)  # so random-1 is not rsu+all
    now = evaluate_detection(model, frames[1:], EvalConfig(random_k=1))
    late = evaluate_detection(model, frames, EvalConfig(random_k=1, delay_frames=1))
    assert late["frames"] == now["frames"] == len(frames) - 1
    assert _same(late["settings"]["rsu-only"], now["settings"]["rsu-only"])  # RSU current
    n = len(frames) - 1
    for k, poses in enumerate(fused_poses[n:]):  # the delayed run: CAVs of frame k
        np.testing.assert_array_equal(poses[0], frames[k + 1].agents[0].agent.pose)
        for p, scan in zip(poses[1:], frames[k].agents[1:], strict=True):
            np.testing.assert_array_equal(p, scan.agent.pose)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.isclose(a[k], b[k], equal_nan=True) for k in a)


def test_a_new_run_starts_its_own_history(scene):
    frames, _, model, _ = scene
    twice = list(frames[:2]) + list(frames[:2])  # time goes back: a second run
    out = evaluate_detection(model, twice, EvalConfig(delay_frames=1))
    assert out["frames"] == 2  # one per run, never mixing the runs


def test_conditions_are_a_sigma_sweep_then_a_delay_sweep():
    assert conditions([0, 0.2], [0, 100, 300]) == [(0, 0), (0.2, 0), (0.0, 100), (0.0, 300)]


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--delays", "150"], "multiple of 100"),
        (["--delays", "x"], "--delays"),
        (["--pose-sigmas", "-1"], "--pose-sigmas"),
        (["--pose-sigmas", "a,b"], "--pose-sigmas"),
        (["--plot", "out.txt"], "png"),
    ],
)
def test_bad_sweeps_are_one_line_errors(capsys, argv, fragment):
    try:
        code = main(["eval", "robustness", *argv])
    except SystemExit as exc:  # argparse's own check
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert fragment in err[-1]


@pytest.mark.parametrize("uplink", [True, False])
def test_the_refined_settings_use_the_boxes_the_messages_carry(scene, monkeypatch, uplink):
    import copy

    import torch

    frames, _, model, _ = scene
    model = copy.deepcopy(model).set_box_refine("on" if uplink else "off")
    torch.nn.init.constant_(model.heads.cls.bias, 0.0)  # untrained: boxes everywhere
    seen = []
    real = detection_eval.refine_boxes

    def spy(fused, per_agent, cfg, ages_s):
        seen.append(sum(len(d) for d in per_agent))
        return real(fused, per_agent, cfg, ages_s)

    monkeypatch.setattr(detection_eval, "refine_boxes", spy)
    out = evaluate_detection(model, frames[:1], EvalConfig(random_k=1))
    refined = {"rsu+all refined", "rsu+selected-1 refined"}
    assert refined | {f"{name} +added" for name in refined} <= out["settings"].keys()
    assert len(seen) == 4  # rsu+all and rsu+selected-1, each by both rules, one frame
    assert all(n > 0 for n in seen) if uplink else all(n == 0 for n in seen)


def test_only_detections_inside_the_scored_region_count(scene, monkeypatch):
    """An agent's box of something beyond the RSU's grid is neither a hit nor a false
    positive: the ground truth stops at the grid, so the detections are cut there too."""
    from conductor.core.contracts import Detections

    frames, _, model, _ = scene
    h = model.config.grid.half_extent
    far = np.array([[h + 5.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [40.0, 60.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    real = detection_eval.merge_boxes

    def beyond(per_agent, iou, t, mode, **kw):
        out = real(per_agent, iou, t, mode, **kw)
        boxes = np.concatenate([out.boxes, far.astype(np.float32)])
        scores = np.concatenate([out.scores, np.full(2, 0.99, np.float32)])
        labels = np.concatenate([out.labels, np.zeros(2, np.int8)])
        return Detections(boxes, scores, labels, out.t_sense)

    cut = evaluate_detection(model, frames[:2], EvalConfig(random_k=1))
    uncut = evaluate_detection(model, frames[:2], EvalConfig(random_k=1, crop_detections=False))
    monkeypatch.setattr(detection_eval, "merge_boxes", beyond)
    cropped = evaluate_detection(model, frames[:2], EvalConfig(random_k=1))
    every = evaluate_detection(model, frames[:2], EvalConfig(random_k=1, crop_detections=False))
    for setting in ("late", "late-wbf"):
        assert cropped["settings"][setting] == pytest.approx(cut["settings"][setting], nan_ok=True)
        # uncropped, both far boxes count, each frame, as top-ranked false positives
        n = every["settings"][setting]["detections"] - uncut["settings"][setting]["detections"]
        assert n == 2 * 2
    assert detection_eval.in_region(far, h, 70.0).tolist() == [False, False]
    assert detection_eval.in_region(far[:, [1, 0, 2, 3, 4, 5, 6]] * 0.5, h, 70.0).tolist() == [
        True,
        True,
    ]
