import numpy as np

from conductor.eval.tracking_eval import (
    DetectionNoise,
    detector_source,
    evaluate_sequence,
    noisy_source,
)
from conductor.perception.grid import BevGrid
from conductor.perception.model import PerceptionConfig, WorldFusion
from conductor.sim.simulator import LocaleSimulator


def test_noiseless_ground_truth_tracks_perfectly(tiny_config):
    frames = list(LocaleSimulator(tiny_config, 0, lidar="rsu").frames(4.0))
    exact = DetectionNoise(pos_sd=0.0, yaw_sd=0.0, size_sd=0.0, miss_rate=0.0,
                           false_positives_per_frame=0.0)  # fmt: skip
    out = evaluate_sequence(frames, noisy_source(exact, 0))
    assert out["mota"] > 0.9 and out["id_switches"] == 0  # only the tracks' birth frames miss
    noisy = evaluate_sequence(frames, noisy_source(DetectionNoise(miss_rate=0.4), 0))
    assert noisy["mota"] < out["mota"]


def test_the_detector_source_fuses_what_its_setting_names(tiny_config, monkeypatch):
    frame = next(LocaleSimulator(tiny_config, 0).frames(0.1))
    assert len(frame.agents) >= 2
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8))).eval()
    fused_counts = []
    real = model.perceive

    def counted(msgs, t):
        fused_counts.append(len(msgs))
        return real(msgs, t)

    monkeypatch.setattr(model, "perceive", counted)
    for setting in ("rsu-only", "rsu+all"):
        det, scored = detector_source(model, setting)(frame)
        assert det.t_sense == frame.t
        # scored: seen by the agents and inside the fusion canvas, never beyond the locale
        assert not np.any(scored & ~frame.gt.in_locale)
        assert np.all(np.abs(frame.gt.boxes[scored, :2]) < 25.6)
    assert fused_counts == [1, len(frame.agents)]
