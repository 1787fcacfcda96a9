import numpy as np
import pytest
import torch

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.core.geometry import pose_matrix
from conductor.perception import codec
from conductor.perception.fusion import (
    OnlineAttention,
    attention_fuse,
    confidence_logit,
    pairwise_theta,
    warp,
)
from conductor.perception.grid import BevGrid
from conductor.perception.model import PerceptionConfig, WorldFusion

GRID = BevGrid(half_extent=16.0, voxel=1.0, stride=1)  # 32x32 cells of 1 m


def _cell(x, y, grid=GRID):
    return int((y + grid.half_extent) // grid.out_cell), int(
        (x + grid.half_extent) // grid.out_cell
    )


def test_warp_moves_a_one_hot_cell_by_the_pose():
    rsu = pose_matrix(0.0, 0.0, 5.0, 0.0)
    agent = pose_matrix(6.0, -4.0, 1.8, np.pi / 2)  # 6 m east, 4 m south, facing north
    # One-hot at agent-frame point (3, 2): forward 3 m, left 2 m -> locale (4, -1).
    fmap = torch.zeros(1, 1, GRID.out_size, GRID.out_size)
    r, c = _cell(3.5, 2.5)
    fmap[0, 0, r, c] = 1.0
    theta = torch.from_numpy(pairwise_theta(agent, rsu, GRID))[None]
    out = warp(fmap, theta)[0, 0]
    # Cell centre (3.5, 2.5) in the agent frame lands on locale (6 - 2.5, -4 + 3.5).
    assert tuple(np.unravel_index(int(out.argmax()), out.shape)) == _cell(3.5, -0.5)
    assert float(out.max()) > 0.99


def test_attention_of_one_agent_is_that_agent():
    f = torch.randn(1, 4, 8, 8)
    valid = torch.ones(1, 8, 8, dtype=torch.bool)
    assert torch.allclose(attention_fuse(f, valid), f[0])


def test_attention_ignores_agents_without_data():
    f = torch.randn(3, 4, 8, 8)
    valid = torch.ones(3, 8, 8, dtype=torch.bool)
    valid[2] = False
    assert torch.allclose(attention_fuse(f, valid), attention_fuse(f[:2], valid[:2]), atol=1e-6)


def test_streaming_attention_equals_the_batched_one_for_any_chunking():
    torch.manual_seed(1)
    f = 3.0 * torch.randn(7, 4, 6, 6)
    valid = torch.rand(7, 6, 6) > 0.4
    valid[:, 0, 0] = False  # no agent has data here: the RSU's row comes through
    valid[0, 1, :] = False  # RSU blind, others seeing
    expected = attention_fuse(f, valid)
    for chunk in (1, 2, 3, 7):
        online = OnlineAttention()
        for start in range(0, 7, chunk):
            online.add(f[start : start + chunk], valid[start : start + chunk])
        assert torch.allclose(online.result(), expected, atol=1e-5), chunk
    assert torch.equal(expected[:, 0, 0], f[0, :, 0, 0])


@pytest.mark.parametrize(
    "carried,rsu_empty,sampling",
    [
        (1.0, False, "bilinear"),
        (0.1, False, "bilinear"),
        (0.1, True, "bilinear"),
        (0.1, False, "nearest"),
    ],
)
def test_edge_fusion_is_the_same_whatever_the_chunk_size_or_form(carried, rsu_empty, sampling):
    """Dense streaming at any chunk size and the sparse form (on the carried cells)
    compute training's batched fusion, for whole maps and for sparse messages, also
    when the RSU sends no cell (its empty map stays the query)."""
    torch.manual_seed(0)
    grid = BevGrid(half_extent=16.0, voxel=0.5)
    rng = np.random.default_rng(3)
    side = grid.out_size
    poses = [pose_matrix(0.0, 0.0, 5.0, 0.0)] + [
        pose_matrix(*rng.uniform(-8, 8, 2), 1.8, rng.uniform(-np.pi, np.pi)) for _ in range(5)
    ]
    cells = int(carried * side**2)
    decoded = []
    for i, _ in enumerate(poses):
        comp = rng.normal(size=(8, side, side)).astype(np.float32)
        psm = (rng.uniform(size=(2, side, side)) > 0.5).astype(np.float32)
        if i == 0 and rsu_empty:
            psm[:] = 0.0
        payload = codec.encode(comp, psm, codec.CodecConfig(max_cells=cells))
        decoded.append(codec.decode(payload, codec.CodecLimits(side=side, max_cells=cells)))
        assert len(decoded[-1].cells) == (0 if i == 0 and rsu_empty else cells)
    reference = WorldFusion(PerceptionConfig(grid=grid, warp_sampling=sampling)).eval()
    with torch.no_grad():
        reference.confidence_weight.fill_(0.7)
    maps = []
    with torch.no_grad():
        forms = [("dense", 1), ("dense", 4), ("dense", 32), ("sparse", 3)]
        for form, chunk in forms:
            model = WorldFusion(
                PerceptionConfig(grid=grid, fusion_chunk=chunk, fusion=form, warp_sampling=sampling)
            )
            model.load_state_dict(reference.state_dict())
            maps.append(model.eval().fuse_decoded(decoded, poses, poses[0]))
        comp = torch.from_numpy(np.stack([d.features for d in decoded]))
        mask = torch.from_numpy(np.stack([d.mask for d in decoded])).float()
        psm = torch.from_numpy(np.stack([d.psm.max(axis=0) for d in decoded]))
        feats = reference.decompressor(comp) * mask[:, None]
        batched = reference.fuse_maps(feats, mask, psm, poses, poses[0])
    assert float(batched.abs().max()) > 0.1
    for m in maps:
        assert torch.allclose(m, batched, atol=1e-4)


def test_the_fusion_form_is_checked():
    with pytest.raises(ConfigError, match="fusion"):
        PerceptionConfig(fusion="fast")
    with pytest.raises(ConfigError, match="warp_sampling"):
        PerceptionConfig(warp_sampling="bicubic")


def _lone_cav(model, comp, cav_pose, cfg):
    """(fused map, the CAV's own decoded map) of an empty RSU message at the origin and
    one CAV at ``cav_pose`` that sends ``comp`` everywhere, confidently."""
    side = model.config.grid.out_size
    rsu_pose = pose_matrix(0.0, 0.0, 5.0, 0.0)
    blank = codec.encode(np.zeros_like(comp), np.zeros((2, side, side)), cfg)
    cav = codec.encode(comp, np.full((2, side, side), 0.9, np.float32), cfg)
    fused = model.fuse(
        [
            FeatureMessage(0, AgentKind.RSU, 0.0, rsu_pose, blank),
            FeatureMessage(1001, AgentKind.CAV, 0.0, cav_pose, cav),
        ]
    )
    with torch.no_grad():
        own = model.decompressor(torch.from_numpy(model.decode(cav).features)[None])[0]
    return fused, own


@pytest.mark.parametrize("form", ["sparse", "dense"])
def test_a_nearest_warp_moves_a_lone_cavs_cells_whole_where_bilinear_blends_them(form):
    """A CAV off the RSU's lattice (0.4 and 0.3 of a cell, turned slightly): with
    ``warp_sampling="nearest"`` every fused cell is one of the CAV's own decoded cells,
    unblended; the bilinear warp mixes neighbours, so most cells are none of them."""
    grid = BevGrid(half_extent=16.0, voxel=0.5)
    cfg = codec.CodecConfig(max_cells=grid.out_size**2)
    side = grid.out_size
    rng = np.random.default_rng(2)
    cav_pose = pose_matrix(4.4, -3.3, 1.8, 0.05)
    found = {}
    comp = rng.normal(size=(8, side, side)).astype(np.float32)
    for sampling in ("bilinear", "nearest"):
        torch.manual_seed(0)
        model = WorldFusion(
            PerceptionConfig(grid=grid, codec=cfg, fusion=form, warp_sampling=sampling)
        ).eval()
        fused, own = _lone_cav(model, comp, cav_pose, cfg)
        cells = fused.reshape(fused.shape[0], -1).t()  # (H*W, C)
        filled = cells.abs().sum(dim=1) > 0
        own_rows = own.reshape(own.shape[0], -1).t()
        gap = torch.cdist(cells[filled], own_rows, compute_mode="donot_use_mm_for_euclid_dist")
        gap = gap.min(dim=1).values
        found[sampling] = (int(filled.sum()), float((gap < 1e-4).float().mean()))
    assert found["nearest"][0] > 0.7 * side * side
    assert found["nearest"][1] == 1.0
    assert found["bilinear"][1] < 0.2


def test_fusing_only_the_rsu_returns_its_decoded_map():
    torch.manual_seed(0)
    grid = BevGrid(half_extent=16.0, voxel=0.5)
    cells = codec.CodecConfig(max_cells=grid.out_size**2)
    model = WorldFusion(PerceptionConfig(grid=grid, codec=cells)).eval()
    side = model.config.grid.out_size
    c = model.config.net.compressed_channels
    rng = np.random.default_rng(0)
    comp = rng.normal(size=(c, side, side)).astype(np.float32)
    psm = np.full((2, side, side), 0.9, np.float32)
    pose = pose_matrix(0.0, 0.0, 5.0, 0.0)
    payload = codec.encode(comp, psm, codec.CodecConfig(max_cells=side * side))
    msg = FeatureMessage(0, AgentKind.RSU, 0.0, pose, payload)
    fused = model.fuse([msg])
    with torch.no_grad():
        expected = model.decompressor(torch.from_numpy(model.decode(payload).features)[None])[0]
    assert torch.allclose(fused, expected, atol=1e-5)


def test_a_lone_cav_fuses_to_its_decoded_map_moved_into_the_rsu_frame():
    # The RSU sends nothing confident (an empty message); one CAV, 4 m east and 3 m
    # south of it and turned a quarter, sees everything. Whole-cell offsets and a
    # quarter turn map cell centres onto cell centres, so the warp is exact.
    torch.manual_seed(0)
    grid = BevGrid(half_extent=16.0, voxel=0.5)  # 32x32 output cells of 1 m
    cfg = codec.CodecConfig(max_cells=grid.out_size**2)
    model = WorldFusion(PerceptionConfig(grid=grid, codec=cfg)).eval()
    side, c = grid.out_size, model.config.net.compressed_channels
    rng = np.random.default_rng(1)
    cav_pose = pose_matrix(4.0, -3.0, 1.8, np.pi / 2)
    comp = rng.normal(size=(c, side, side)).astype(np.float32)
    fused, own = _lone_cav(model, comp, cav_pose, cfg)
    xs, ys = grid.out_centres()
    # RSU-frame point p is CAV-frame point R^T (p - t); R turns by a quarter.
    qx, qy = ys - (-3.0), -(xs - 4.0)
    inside = (np.abs(qx) < grid.half_extent) & (np.abs(qy) < grid.half_extent)
    rows = ((qy + grid.half_extent) // grid.out_cell).astype(int)
    cols = ((qx + grid.half_extent) // grid.out_cell).astype(int)
    r, cc = np.nonzero(inside)
    assert r.size == 28 * 29  # the overlap of the two 32 m squares
    expected = own[:, rows[r, cc], cols[r, cc]]
    assert torch.allclose(fused[:, r, cc], expected, atol=1e-5)
    # Where the CAV has no data either, the RSU's (empty) row comes through.
    assert torch.allclose(fused[:, ~torch.from_numpy(inside)], torch.zeros(1), atol=1e-6)


def test_bad_messages_never_reach_fusion():
    import pytest

    from conductor.core.errors import ConductorError

    model = WorldFusion().eval()
    side = model.config.grid.out_size
    pose = pose_matrix(0.0, 0.0, 5.0, 0.0)
    good = codec.encode(
        np.zeros((8, side, side), np.float32), np.zeros((2, side, side), np.float32)
    )
    wrong_shape = codec.encode(np.zeros((8, 40, 40), np.float32), np.zeros((2, 40, 40), np.float32))
    rsu = FeatureMessage(0, AgentKind.RSU, 0.0, pose, good)
    for payload in (wrong_shape, good[:-3], b"\x00" * 10):
        cav = FeatureMessage(1001, AgentKind.CAV, 0.0, pose, payload)
        with pytest.raises(codec.CodecError):
            model.fuse([rsu, cav])
    with pytest.raises(ConductorError, match="RSU"):
        model.fuse([FeatureMessage(1001, AgentKind.CAV, 0.0, pose, good)])


def test_confidence_term_routes_a_cell_to_the_agent_that_sees_it():
    # RSU empty at the cell (zero features), two CAVs there: one confident, one not
    f = torch.zeros(3, 4, 1, 1)
    f[1, :, 0, 0] = 1.0
    f[2, :, 0, 0] = -1.0
    valid = torch.ones(3, 1, 1, dtype=torch.bool)
    plain = attention_fuse(f, valid)
    assert torch.allclose(plain, torch.zeros(4, 1, 1), atol=1e-6)  # the two cancel out
    psm = torch.tensor([0.01, 0.99, 0.01]).reshape(3, 1, 1)
    routed = attention_fuse(f, valid, 3.0 * confidence_logit(psm))
    assert (routed[:, 0, 0] > 0.99).all()
    online = OnlineAttention()
    online.add(f[:1], valid[:1], 3.0 * confidence_logit(psm[:1]))
    online.add(f[1:], valid[1:], 3.0 * confidence_logit(psm[1:]))
    assert torch.allclose(online.result(), routed, atol=1e-6)


def test_old_checkpoints_load_with_plain_attention(tmp_path):
    model = WorldFusion()
    state = {k: v for k, v in model.state_dict().items() if k != "confidence_weight"}
    torch.save({"state_dict": state, "meta": {}}, tmp_path / "old.pt")
    loaded = WorldFusion.load(tmp_path / "old.pt")
    assert float(loaded.confidence_weight.detach()) == 0.0
    assert torch.equal(loaded.heads.cls.weight, model.heads.cls.weight)


def test_each_world_has_its_own_shipped_weights():
    from conductor.perception.model import weights_for

    assert weights_for("ideal") != weights_for("realistic")
    with pytest.raises(ConfigError, match="no shipped perception weights"):
        weights_for("underwater")


def test_the_shipped_realistic_weights_load_and_name_their_world():
    from conductor.perception.model import weights_for

    model = WorldFusion.load(weights_for("realistic"))
    assert model.meta["world"] == "realistic"
    assert model.meta["fusion_calibration"]["world"] == "realistic"
    assert float(model.confidence_weight.detach()) == model.meta["fusion_calibration"]["chosen"]
