import numpy as np
import torch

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
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b)
