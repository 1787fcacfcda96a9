import pytest

from conductor.perception.calibration import calibrate_confidence_weight


def test_calibration_keeps_the_best_candidate_and_reports_each(scene):
    frames, _, model, _ = scene
    learned = float(model.confidence_weight.detach())
    try:
        cal = calibrate_confidence_weight(model, frames[:2], candidates=(0.0, 3.0))
        assert set(cal.ap50) == {0.0, 3.0, round(learned, 4)}
        assert cal.learned == pytest.approx(learned)
        assert cal.frames == 2
        best = max(cal.ap50.values())
        assert cal.ap50[cal.chosen] == best
        assert all(b >= cal.chosen for b, ap in cal.ap50.items() if ap == best)  # ties: smaller
        assert float(model.confidence_weight.detach()) == pytest.approx(cal.chosen)
    finally:
        model.confidence_weight.data.fill_(learned)


def test_calibration_without_frames_is_an_error_and_changes_nothing(scene):
    _, _, model, _ = scene
    before = float(model.confidence_weight.detach())
    with pytest.raises(ValueError, match="at least one frame"):
        calibrate_confidence_weight(model, [])
    assert float(model.confidence_weight.detach()) == before
