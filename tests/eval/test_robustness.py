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
    model = copy.deepcopy(model).set_box_refine(uplink)
    torch.nn.init.constant_(model.heads.cls.bias, 0.0)  # untrained: boxes everywhere
    seen = []
    real = detection_eval.refine_boxes

    def spy(fused, per_agent, cfg):
        seen.append(sum(len(d) for d in per_agent))
        return real(fused, per_agent, cfg)

    monkeypatch.setattr(detection_eval, "refine_boxes", spy)
    out = evaluate_detection(model, frames[:1], EvalConfig(random_k=1))
    assert {"rsu+all refined", "rsu+selected-1 refined"} <= out["settings"].keys()
    assert len(seen) == 2  # rsu+all and rsu+selected-1, one frame
    assert all(n > 0 for n in seen) if uplink else all(n == 0 for n in seen)
