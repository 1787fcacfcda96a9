import numpy as np
import torch

from conductor.prediction.data import make_batch, record_log, sample_index
from conductor.prediction.model import MTRConfig, MTRLite, endpoint_nms, knn_mask, to_tensors


def test_output_shapes_and_parameter_budget(tiny_config):
    log = record_log(tiny_config, 1, 6.0)
    idx = sample_index(log, stride=5)[:5]
    batch = make_batch([log], [(0, int(f), int(c)) for f, c in idx])
    points = np.random.default_rng(0).uniform(-40, 40, (64, 2)).astype(np.float32)
    model = MTRLite(points).eval()
    assert sum(p.numel() for p in model.parameters()) <= 2_000_000
    with torch.no_grad():
        traj, logits = model(to_tensors(batch))
    assert traj.shape == (5, 64, 50, 5) and logits.shape == (5, 64)
    assert torch.isfinite(traj).all() and torch.isfinite(logits).all()


def test_knn_mask_keeps_k_nearest_valid_tokens():
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [100.0, 0.0]]])
    valid = torch.tensor([[True, True, True, False]])
    blocked = knn_mask(pos, valid, k=2)[0]
    assert not blocked[0, 0] and not blocked[0, 1] and blocked[0, 2] and blocked[0, 3]
    assert not blocked[3, 3]  # an invalid token still attends to itself (no empty rows)


def test_endpoint_nms_spreads_modes():
    t = np.zeros((1, 8, 50, 2))
    t[0, :, -1, 0] = [0, 0.5, 1.0, 10, 10.2, 20, 30, 40]
    probs = np.array([[0.3, 0.2, 0.1, 0.15, 0.1, 0.05, 0.05, 0.05]])
    modes, p = endpoint_nms(t, probs, modes=4, distance=2.5)
    assert sorted(modes[0, :, -1, 0].tolist()) == [0.0, 10.0, 20.0, 30.0]
    np.testing.assert_allclose(p.sum(), 1.0)
    assert MTRConfig().modes == 6
