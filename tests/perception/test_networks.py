import numpy as np
import pytest
import torch

from conductor.perception import anchors as anchor_ops
from conductor.perception.model import PerceptionConfig, WorldFusion
from conductor.perception.networks import PillarFeatureNet, scatter, scatter_batch
from conductor.perception.nms import rotated_nms
from conductor.perception.pillars import N_FEATURES, Pillars


def _trained_looking_pfn(seed: int) -> PillarFeatureNet:
    torch.manual_seed(seed)
    pfn = PillarFeatureNet(16)
    with torch.no_grad():  # BN statistics that shift the zero padding away from 0
        pfn.norm.running_mean.uniform_(-1.0, 1.0)
        pfn.norm.running_var.uniform_(0.5, 2.0)
        pfn.norm.bias.uniform_(-0.5, 0.5)
    return pfn.eval()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_inference_path_equals_the_masked_max_of_training(seed):
    pfn = _trained_looking_pfn(seed)
    rng = np.random.default_rng(seed)
    p, t = 300, 8
    counts = rng.integers(1, t + 1, p).astype(np.int32)
    counts[:5] = t  # full pillars: no padding in the max
    feats = rng.normal(size=(p, t, N_FEATURES)).astype(np.float32)
    feats[np.arange(t)[None, :] >= counts[:, None]] = 0.0  # padding as pillarize writes it
    f, c = torch.from_numpy(feats), torch.from_numpy(counts)
    with torch.enable_grad():
        masked = pfn(f, c)
    with torch.inference_mode():
        fast = pfn(f, c)
    assert torch.equal(masked.detach(), fast)
    # the padding itself is not zero after the layers, so masking is what keeps it out
    with torch.inference_mode():
        padded_out = torch.relu(pfn.norm(pfn.linear(torch.zeros(1, N_FEATURES))))
    assert padded_out.abs().sum() > 0


def test_garbage_in_the_padding_never_reaches_the_inference_output():
    pfn = _trained_looking_pfn(3)
    rng = np.random.default_rng(3)
    counts = np.array([1, 2, 4], np.int32)
    feats = rng.normal(size=(3, 4, N_FEATURES)).astype(np.float32)
    clean = feats.copy()
    clean[np.arange(4)[None, :] >= counts[:, None]] = 0.0
    feats[np.arange(4)[None, :] >= counts[:, None]] = 50.0
    with torch.inference_mode():
        a = pfn(torch.from_numpy(feats), torch.from_numpy(counts))
        b = pfn(torch.from_numpy(clean), torch.from_numpy(counts))
    assert torch.equal(a, b)


def _whole_map_decode(model: WorldFusion, heads: dict) -> tuple[np.ndarray, np.ndarray]:
    """decode_heads as first written: argmax over the whole map, then index."""
    cfg = model.config
    scores = torch.sigmoid(heads["cls"][0]).numpy().reshape(-1)
    keep = np.nonzero(scores > cfg.score_threshold)[0]
    if keep.size > 4 * cfg.max_detections:
        keep = keep[np.argsort(-scores[keep])[: 4 * cfg.max_detections]]
    reg = heads["reg"][0].permute(0, 2, 3, 1).numpy().reshape(-1, 7)[keep]
    direction = heads["dir"][0].argmax(dim=1).numpy().reshape(-1)[keep]
    kind = heads["kind"][0].argmax(dim=1).numpy().reshape(-1)[keep]
    boxes = anchor_ops.decode(reg, model._anchors.reshape(-1, 7)[keep], direction)
    kept = rotated_nms(boxes, scores[keep], cfg.nms_iou)[: cfg.max_detections]
    return boxes[kept], kind[kept]


def test_decoding_reads_the_kept_cells_as_a_whole_map_argmax_would():
    model = WorldFusion(PerceptionConfig())
    torch.manual_seed(0)
    a, side = len(model.config.anchors.yaws), model.config.grid.out_size
    classes = model.config.net.classes
    heads = {
        "cls": torch.randn(1, a, side, side) * 3 - 4,
        "reg": torch.randn(1, a, 7, side, side) * 0.3,
        "dir": torch.randn(1, a, 2, side, side),
        "kind": torch.randn(1, a, classes, side, side),
    }
    heads["dir"][0, :, :, :3, :3] = 0.0  # ties: both must take the first bin
    det = model.decode_heads(heads, np.eye(4), 0.0)
    boxes, kind = _whole_map_decode(model, heads)
    assert len(det.boxes) > 10
    np.testing.assert_array_equal(det.labels, kind)
    np.testing.assert_allclose(det.boxes, boxes, atol=1e-4)  # yaw carries the direction bin


def _cloud_with_boxes(seed: int):
    """A sweep of two box-shaped vehicles and a ground plane, sensor frame."""
    from conductor.core.contracts import PointCloud

    rng = np.random.default_rng(seed)
    ground = np.column_stack(
        [rng.uniform(-20, 20, 3000), rng.uniform(-20, 20, 3000), np.full(3000, -1.7)]
    )
    cars = [
        np.column_stack(
            [
                rng.uniform(x - 2, x + 2, 400),
                rng.uniform(y - 1, y + 1, 400),
                rng.uniform(-1.7, 0, 400),
            ]
        )
        for x, y in ((8.0, 3.0), (-6.0, -9.0))
    ]
    xyz = np.concatenate([ground, *cars]).astype(np.float32)
    n = len(xyz)
    return PointCloud(xyz, rng.uniform(0, 1, n).astype(np.float32), np.zeros(n, np.int32), 0.0)


def test_a_bf16_encoder_stays_within_a_percent_of_fp32_and_training_stays_fp32():
    from conductor.perception.grid import BevGrid

    torch.manual_seed(0)
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8))).eval()
    cloud, pose = _cloud_with_boxes(0), np.eye(4)
    with torch.inference_mode():
        fp32 = model.encode_agent(cloud, pose).features
        model.set_encoder_dtype("bf16")
        bf16 = model.encode_agent(cloud, pose).features
    assert bf16.dtype == torch.float32 and bf16.is_contiguous()
    scale = fp32.abs().max()
    assert scale > 0
    diff = (bf16 - fp32).abs().max() / scale
    assert 0 < diff < 0.03  # it really ran in bf16, and stayed close
    with torch.enable_grad():  # training never autocasts
        trained = model.encode_agent(cloud, pose).features
        model.set_encoder_dtype("fp32")
        reference = model.encode_agent(cloud, pose).features
    assert torch.equal(trained, reference)


def test_a_view_with_other_options_shares_the_weights_and_leaves_the_model_as_it_was():
    from conductor.perception.grid import BevGrid

    torch.manual_seed(0)
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=25.6, voxel=0.8))).eval()
    before = model.config
    view = model.with_options(encoder_dtype="bf16", warp_sampling="nearest", box_refine="off")
    assert model.config == before  # the shared model keeps its options
    assert (view.config.encoder_dtype, view.config.warp_sampling) == ("bf16", "nearest")
    assert not view.config.uplink_boxes and view.config.lattice == before.lattice
    assert view.backbone is model.backbone  # the same weights, not a copy
    assert view.confidence_weight is model.confidence_weight
    cloud, pose = _cloud_with_boxes(1), np.eye(4)
    with torch.inference_mode():
        through_view = view.encode_agent(cloud, pose).features
        plain = model.encode_agent(cloud, pose).features
        model.set_encoder_dtype("bf16")  # the mutating setter on the model itself
        mutated = model.encode_agent(cloud, pose).features
    assert torch.equal(through_view, mutated) and not torch.equal(through_view, plain)


def test_an_unknown_encoder_dtype_is_a_config_error():
    from conductor.core.errors import ConfigError

    with pytest.raises(ConfigError, match="encoder_dtype"):
        PerceptionConfig(encoder_dtype="fp16")
    with pytest.raises(ConfigError, match="encoder dtype"):
        WorldFusion(PerceptionConfig()).set_encoder_dtype("int8")


def test_auto_takes_bf16_only_where_the_cpu_runs_it_natively(monkeypatch):
    from conductor.perception import model as model_module

    for native, expected in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(model_module, "native_bf16", lambda native=native: native)
        assert model_module.resolve_encoder_dtype("auto") == expected
        assert WorldFusion(PerceptionConfig()).set_encoder_dtype("auto").config.encoder_dtype == (
            expected
        )
    assert model_module.resolve_encoder_dtype("fp32") == "fp32"  # explicit wins


def test_a_channels_last_canvas_holds_each_agents_pillars_where_the_plain_one_does():
    rng = np.random.default_rng(4)
    size, c = 12, 5
    pillars = [
        Pillars(
            np.zeros((n, 2, N_FEATURES), np.float32),
            np.ones(n, np.int32),
            np.sort(rng.choice(size * size, n, replace=False)).astype(np.int64),
        )
        for n in (7, 0, 30)
    ]
    pf = torch.from_numpy(rng.normal(size=(37, c)).astype(np.float32))
    plain = scatter_batch(pf, pillars, size)
    fast = scatter_batch(pf, pillars, size, channels_last=True)
    assert plain.shape == fast.shape == (3, c, size, size)
    assert torch.equal(plain, fast)
    assert fast.is_contiguous(memory_format=torch.channels_last) and not fast.is_contiguous()
    assert torch.equal(plain[0], scatter(pf[:7], torch.from_numpy(pillars[0].cells), size))
    assert not plain[1].any()  # the agent without pillars
    row, col = divmod(int(pillars[2].cells[3]), size)
    assert torch.equal(fast[2, :, row, col], pf[7 + 3])
