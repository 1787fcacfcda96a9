import numpy as np
import pytest
import torch

from conductor.core.errors import ConfigError
from conductor.core.geometry import yaw_of
from conductor.perception.canvas import on_lattice, to_locale_axes, turn_sensor
from conductor.perception.grid import BevGrid
from conductor.perception.model import PerceptionConfig, WorldFusion
from conductor.perception.training import sensor_turns
from conductor.sim.simulator import LocaleSimulator


def _small(canvas: str) -> WorldFusion:
    torch.manual_seed(0)
    return WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8), canvas=canvas))


def test_the_locale_canvas_has_the_locale_axes_and_keeps_the_scene(tiny_config):
    scan = next(LocaleSimulator(tiny_config, 0).frames(0.1)).agents[1]
    assert abs(yaw_of(scan.agent.pose)) > 0.1  # a CAV not already on the locale's axes
    cloud, pose = to_locale_axes(scan.cloud, scan.agent.pose)
    assert yaw_of(pose) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(pose[:3, 3], scan.agent.pose[:3, 3])
    before = scan.cloud.xyz @ scan.agent.pose[:3, :3].T + scan.agent.pose[:3, 3]
    after = cloud.xyz @ pose[:3, :3].T + pose[:3, 3]
    np.testing.assert_allclose(before, after, atol=1e-4)


@torch.inference_mode()
def test_with_the_locale_canvas_a_turned_sensor_sends_the_same_map(tiny_config):
    """The same scene seen by the sensor at two headings: the locale canvas turns both
    back to the locale's axes, so the two messages carry the same grid (up to points
    that land on the other side of a pillar edge); the sensor canvas does not."""
    scan = next(LocaleSimulator(tiny_config, 0).frames(0.1)).agents[1]
    turned_cloud, turned_pose = turn_sensor(scan.cloud, scan.agent.pose, 0.9)
    diffs = {}
    for canvas in ("sensor", "locale"):
        model = _small(canvas)
        a_msg, a = model.message(0, scan.agent.kind, scan.cloud, scan.agent.pose)
        b_msg, b = model.message(0, scan.agent.kind, turned_cloud, turned_pose)
        np.testing.assert_allclose(
            a_msg.pose, b_msg.pose, atol=1e-9
        ) if canvas == "locale" else None
        occupied = (a.features.abs().sum(0) > 0) | (b.features.abs().sum(0) > 0)
        same = torch.isclose(a.features, b.features, atol=1e-4).all(0)
        diffs[canvas] = float((~same & occupied).sum() / occupied.sum())
    assert diffs["locale"] < 0.05
    assert diffs["sensor"] > 0.5


@pytest.mark.parametrize("canvas", ["sensor", "locale"])
def test_on_the_lattice_two_grids_differ_by_whole_cells_and_the_scene_stays(tiny_config, canvas):
    """Every agent's grid on the locale's lattice: its centre on a whole output cell and
    its axes a quarter turn of the locale's, so the edge's bilinear warp between two
    of them puts all the weight on one tap (it moves cells, it does not blend them)."""
    from conductor.perception.fusion import pairwise_theta
    from conductor.perception.sparse_fusion import sampling_taps

    frame = next(LocaleSimulator(tiny_config, 0).frames(0.1))
    model = _small(canvas).set_lattice(True)
    grid = model.config.grid
    poses, plain = [], []
    for scan in frame.agents:
        msg, _ = model.message(scan.agent.agent_id, scan.agent.kind, scan.cloud, scan.agent.pose)
        cell = msg.pose[:2, 3] / grid.out_cell
        np.testing.assert_allclose(cell, np.round(cell), atol=1e-6)
        quarter = yaw_of(msg.pose) / (np.pi / 2)
        assert quarter == pytest.approx(round(quarter), abs=1e-9)
        poses.append(msg.pose)
        model.set_lattice(False)
        plain.append(model.message(0, scan.agent.kind, scan.cloud, scan.agent.pose)[0].pose)
        model.set_lattice(True)
    cloud, pose = on_lattice(frame.agents[1].cloud, frame.agents[1].agent.pose, grid.out_cell)
    before = frame.agents[1].cloud.xyz @ frame.agents[1].agent.pose[:3, :3].T
    before += frame.agents[1].agent.pose[:3, 3]
    np.testing.assert_allclose(before, cloud.xyz @ pose[:3, :3].T + pose[:3, 3], atol=1e-3)
    side = grid.out_size
    off_lattice = 0
    for k in range(1, len(poses)):
        theta = pairwise_theta(poses[k], poses[0], grid)
        _, weights = sampling_taps(theta, side, side, np.arange(side * side))
        assert np.allclose(weights.max(axis=1), 1.0, atol=1e-3)  # one tap takes it all
        theta = pairwise_theta(plain[k], plain[0], grid)
        _, weights = sampling_taps(theta, side, side, np.arange(side * side))
        off_lattice += not np.allclose(weights.max(axis=1), 1.0, atol=1e-3)
    assert off_lattice > 0  # without the lattice some warp blends (the test can fail)
    with pytest.raises(ConfigError, match="cell"):
        on_lattice(cloud, pose, 0.0)


def test_the_canvas_travels_with_the_weights(tmp_path):
    path, old = tmp_path / "w.pt", tmp_path / "old.pt"
    WorldFusion(PerceptionConfig(canvas="locale")).save(path, {"note": "x"})
    assert WorldFusion.load(path).config.canvas == "locale"
    blob = torch.load(path, weights_only=False)
    blob["meta"].pop("canvas")  # a checkpoint from before the canvas existed
    torch.save(blob, old)
    assert WorldFusion.load(old).config.canvas == "sensor"


def test_an_unknown_canvas_is_an_error():
    with pytest.raises(ConfigError, match="canvas"):
        PerceptionConfig(canvas="rsu")


def test_training_turns_keep_the_locale_grids_aligned():
    """Locale canvas: each agent turned by its reported yaw plus one common yaw, so
    every grid's axes end up at the same heading; sensor canvas: independent turns."""
    from conductor.core.geometry import pose_matrix

    reported = [pose_matrix(float(x), 0.0, 0.0, yaw) for x, yaw in ((0, 0.3), (5, -1.2), (9, 2.0))]
    for seed in range(20):
        turns = sensor_turns("locale", reported, np.random.default_rng(seed), 0.5)
        headings = [
            yaw_of(r @ pose_matrix(0.0, 0.0, 0.0, -t)) for r, t in zip(reported, turns, strict=True)
        ]
        assert np.ptp(np.unwrap(headings)) == pytest.approx(0.0, abs=1e-9)
    spreads = []
    for seed in range(20):
        turns = sensor_turns("sensor", reported, np.random.default_rng(seed), 0.5)
        if turns is not None:
            headings = [
                yaw_of(r @ pose_matrix(0.0, 0.0, 0.0, -t))
                for r, t in zip(reported, turns, strict=True)
            ]
            spreads.append(np.ptp(np.unwrap(headings)))
    assert spreads and max(spreads) > 0.5
    assert sensor_turns("sensor", reported, np.random.default_rng(0), 0.0) is None


def test_a_locale_canvas_training_step_fuses_grids_that_share_their_axes(tiny_config, monkeypatch):
    from conductor.perception import training
    from conductor.perception.training import TrainConfig

    frame = next(LocaleSimulator(tiny_config, 0).frames(0.1))
    model = _small("locale")
    seen = []
    real = model.fuse_maps

    def spy(maps, mask, psm, poses, rsu_pose):
        seen.append([yaw_of(p) for p in poses])
        return real(maps, mask, psm, poses, rsu_pose)

    monkeypatch.setattr(model, "fuse_maps", spy)
    cfg = TrainConfig(max_cavs=4, yaw_aug_share=1.0, pose_aug_share=0.0)
    for seed in range(4):
        loss = training.training_step(model, frame, np.random.default_rng(seed), cfg)
        assert torch.isfinite(loss)
    multi = [yaws for yaws in seen if len(yaws) > 1]
    assert multi  # some steps fused CAVs
    for yaws in multi:  # one common heading per step (the scene turned in all grids)
        assert np.ptp(np.unwrap(yaws)) == pytest.approx(0.0, abs=1e-6)
    assert np.ptp([yaws[0] for yaws in seen]) > 0.1  # ... and it differs between steps
