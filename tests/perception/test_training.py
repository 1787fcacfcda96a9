import numpy as np
import pytest
import torch

from conductor.core.errors import ConfigError
from conductor.perception.canvas import turn_sensor
from conductor.perception.grid import BevGrid
from conductor.perception.model import PerceptionConfig, WorldFusion
from conductor.perception.training import TrainConfig, frame_targets, train
from conductor.sim.simulator import LocaleSimulator


def test_a_few_steps_reduce_the_loss_on_one_frame(tiny_config):
    torch.manual_seed(0)
    frame = next(LocaleSimulator(tiny_config, 0).frames(0.1))
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8)))
    targets = frame_targets(model, frame, [0], frame.agents[0].agent.pose, 1)
    assert (targets.labels == 1).any()
    losses = train(model, lambda _: frame, 1, TrainConfig(minutes=5, max_steps=12, lr=3e-3))
    assert len(losses) == 12 and np.all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < np.mean(losses[:3])


def test_weights_round_trip(tmp_path):
    model = WorldFusion()
    path = tmp_path / "w.pt"
    model.save(path, {"note": "test"})
    loaded = WorldFusion.load(path)
    assert loaded.meta == {"note": "test", "canvas": "sensor"}
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_turning_a_sensor_keeps_the_scene_in_the_locale_frame(tiny_config):
    frame = next(LocaleSimulator(tiny_config, 0).frames(0.1))
    scan = frame.agents[0]
    cloud, pose = turn_sensor(scan.cloud, scan.agent.pose, 0.7)
    before = scan.cloud.xyz @ scan.agent.pose[:3, :3].T + scan.agent.pose[:3, 3]
    after = cloud.xyz @ pose[:3, :3].T + pose[:3, 3]
    assert np.allclose(before, after, atol=1e-4)
    assert not np.allclose(cloud.xyz, scan.cloud.xyz)
    # the targets follow: the same objects, seen in the turned grid
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8)))
    plain = frame_targets(model, frame, [0], scan.agent.pose, 1)
    turned = frame_targets(model, frame, [0], pose, 1)
    assert (turned.labels == 1).any()
    assert not np.array_equal(plain.labels, turned.labels)


def test_augmentation_shares_are_checked():
    with pytest.raises(ConfigError, match="yaw_aug_share"):
        TrainConfig(yaw_aug_share=1.5)


def test_fusion_trains_on_the_reported_poses_and_labels_on_the_true_ones(tiny_config, monkeypatch):
    """With pose error, the fused map is warped with what the agents report (as at the
    edge), while every label stays in the RSU's true grid; a yaw augmentation turns
    the reported poses with the true ones."""
    from dataclasses import replace

    from conductor.perception import training
    from conductor.sim.config import LocalizationConfig

    noisy = replace(tiny_config, localization=LocalizationConfig(sigma_xy=0.5, sigma_yaw_deg=1.0))
    frame = next(LocaleSimulator(noisy, 0).frames(0.1))
    assert len(frame.agents) >= 2
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8)))
    seen = {}
    real_fuse = model.fuse_maps

    def spy(maps, mask, psm, poses, rsu_pose):
        seen["poses"], seen["rsu"] = poses, rsu_pose
        return real_fuse(maps, mask, psm, poses, rsu_pose)

    monkeypatch.setattr(model, "fuse_maps", spy)
    real_targets = training.frame_targets
    monkeypatch.setattr(
        training, "frame_targets",
        lambda m, f, cols, pose, mp: seen.setdefault("label_poses", []).append(pose)
        or real_targets(m, f, cols, pose, mp),
    )  # fmt: skip
    cfg = TrainConfig(max_cavs=8, yaw_aug_share=0.0)
    for seed in range(6):  # until a step fuses at least one CAV
        seen.clear()
        training.training_step(model, frame, np.random.default_rng(seed), cfg)
        if len(seen["poses"]) > 1:
            break
    by_id = {s.agent.agent_id: s for s in frame.agents}
    reported = {tuple(s.reported_pose.ravel()) for s in by_id.values()}
    assert all(tuple(p.ravel()) in reported for p in seen["poses"])
    truth = frame.agents[0].agent.pose
    np.testing.assert_array_equal(seen["label_poses"][-1], truth)  # fused labels: true RSU grid
    truths = [s.agent.pose for s in frame.agents]
    assert all(not any(np.allclose(p, t) for t in truths) for p in seen["poses"][1:])


def test_delay_augmentation_takes_the_cavs_from_an_earlier_frame(tiny_config):
    from conductor.perception.training import delayed_sources

    frames = list(LocaleSimulator(tiny_config, 0).frames(0.4))
    now = frames[3]
    cols = list(range(len(now.agents)))
    assert len(cols) >= 2
    cfg = TrainConfig(delay_aug_share=1.0, delay_aug_max_frames=2)
    asked = []

    def earlier(d):
        asked.append(d)
        return frames[3 - d]

    sources = delayed_sources(now, cols, earlier, np.random.default_rng(0), cfg)
    assert asked and 1 <= asked[0] <= 2
    old = frames[3 - asked[0]]
    assert sources[0] == (now, 0)  # the RSU stays current
    for (src, col), c in zip(sources[1:], cols[1:], strict=True):
        assert src is old
        assert src.agents[col].agent.agent_id == now.agents[c].agent.agent_id
        assert src.agents[col].cloud.t_sense < now.agents[c].cloud.t_sense
    # no earlier frame (start of a run), or the share off: every scan is current
    assert delayed_sources(now, cols, lambda d: None, np.random.default_rng(0), cfg) == [
        (now, c) for c in cols
    ]
    off = TrainConfig(delay_aug_share=0.0)
    assert delayed_sources(now, cols, earlier, np.random.default_rng(0), off) == [
        (now, c) for c in cols
    ]


def test_pose_perturbation_has_the_asked_spread():
    from conductor.perception.training import perturb_pose

    rng = np.random.default_rng(1)
    pose = np.eye(4)
    pose[:3, 3] = (10.0, -4.0, 2.0)
    out = np.stack([perturb_pose(pose, 0.4, rng) for _ in range(2000)])
    assert np.std(out[:, 0, 3]) == pytest.approx(0.4, rel=0.1)
    assert np.std(out[:, 1, 3]) == pytest.approx(0.4, rel=0.1)
    assert np.allclose(out[:, 2, 3], 2.0)  # height untouched
    yaw = np.degrees(np.arctan2(out[:, 1, 0], out[:, 0, 0]))
    assert np.std(yaw) == pytest.approx(0.4, rel=0.1)
    assert np.allclose(np.linalg.det(out[:, :3, :3]), 1.0)


def test_pose_and_delay_augmentation_settings_are_checked():
    with pytest.raises(ConfigError, match="pose_aug_share"):
        TrainConfig(pose_aug_share=-0.1)
    with pytest.raises(ConfigError, match="pose_aug_max_sigma"):
        TrainConfig(pose_aug_max_sigma=9.0)
    with pytest.raises(ConfigError, match="delay_aug_max_frames"):
        TrainConfig(delay_aug_max_frames=-1)
