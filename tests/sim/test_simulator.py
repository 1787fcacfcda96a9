import numpy as np
import pytest

from conductor.core.contracts import AgentKind
from conductor.sim.ids import FIRST_VEHICLE_ID, GROUND_ID, RSU_AGENT_ID
from conductor.sim.simulator import LocaleSimulator


def _frames(config, seed, n=3, lidar="all"):
    return list(LocaleSimulator(config, seed, lidar=lidar).frames(n / config.frame_rate))


def test_frames_follow_the_contract(tiny_config):
    frames = _frames(tiny_config, 0)
    assert [f.index for f in frames] == [0, 1, 2]
    np.testing.assert_allclose([f.t for f in frames], [0.0, 0.1, 0.2], atol=1e-9)
    for f in frames:
        rsu = f.agents[0].agent
        assert rsu.kind == AgentKind.RSU and rsu.agent_id == RSU_AGENT_ID
        assert rsu.pose[2, 3] == pytest.approx(tiny_config.geometry.rsu_height)
        gt = f.gt
        ids = set(gt.ids.tolist())
        for scan in f.agents[1:]:
            assert scan.agent.kind == AgentKind.CAV
            assert scan.agent.agent_id in ids and scan.agent.agent_id >= FIRST_VEHICLE_ID
            assert np.hypot(*scan.agent.pose[:2, 3]) <= tiny_config.traffic.comm_range + 1e-6
            assert scan.agent.agent_id not in set(scan.cloud.hit_id.tolist())  # no self hits
        # Visible point counts agree with the hit ids of each sweep.
        for col, scan in enumerate(f.agents):
            row = {int(i): r for r, i in enumerate(gt.ids)}
            for hid, count in zip(*np.unique(scan.cloud.hit_id, return_counts=True), strict=True):
                if int(hid) in row:
                    assert gt.visible_points[row[int(hid)], col] == count
        np.testing.assert_array_equal(gt.rsu_points, gt.visible_points[:, 0])
        assert np.all(gt.rsu_occluded_points <= (gt.rsu_points < 1))
        assert (f.agents[0].cloud.hit_id == GROUND_ID).any()
        assert gt.parked.any() and (~gt.parked).any()
        np.testing.assert_array_equal(np.linalg.norm(gt.velocities[gt.parked], axis=1), 0.0)


def test_points_land_on_what_they_hit(tiny_config):
    frame = _frames(tiny_config, 1, n=1)[0]
    from conductor.core.geometry import points_in_boxes, transform_points

    gt = frame.gt
    for scan in frame.agents[:3]:
        world = transform_points(scan.agent.pose, scan.cloud.xyz.astype(np.float64))
        on_objects = np.isin(scan.cloud.hit_id, gt.ids)
        order = np.argsort(gt.ids)
        rows = order[np.searchsorted(gt.ids[order], scan.cloud.hit_id[on_objects])]
        grown = gt.boxes.astype(np.float64).copy()
        grown[:, 3:6] += 0.2  # range noise 2 cm, generous margin
        inside = points_in_boxes(world[on_objects], grown)
        assert inside[np.arange(len(rows)), rows].mean() > 0.99
        ground = world[scan.cloud.hit_id == GROUND_ID]
        assert np.all(np.abs(ground[:, 2]) < 0.2)


def test_same_seed_same_frames(tiny_config):
    a = _frames(tiny_config, 7)
    b = _frames(tiny_config, 7)
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.gt.boxes, fb.gt.boxes)
        np.testing.assert_array_equal(fa.gt.rsu_occluded, fb.gt.rsu_occluded)
        for sa, sb in zip(fa.agents, fb.agents, strict=True):
            np.testing.assert_array_equal(sa.cloud.xyz, sb.cloud.xyz)
            np.testing.assert_array_equal(sa.cloud.hit_id, sb.cloud.hit_id)
    c = _frames(tiny_config, 8)
    assert not np.array_equal(a[-1].gt.boxes, c[-1].gt.boxes)


def test_rsu_only_mode_skips_cav_scans(tiny_config):
    frame = _frames(tiny_config, 0, n=1, lidar="rsu")[0]
    assert len(frame.agents[0].cloud) > 0
    assert all(len(s.cloud) == 0 for s in frame.agents[1:])


def test_negative_duration_is_rejected(tiny_config):
    with pytest.raises(ValueError):
        next(LocaleSimulator(tiny_config, 0).frames(-1.0))


def test_advance_moves_the_traffic_like_steps_without_sensing(tiny_config):
    stepped = LocaleSimulator(tiny_config, 4)
    for _ in range(3):
        stepped.step()
    skipped = LocaleSimulator(tiny_config, 4)
    skipped.advance(3)
    a, b = stepped.objects(), skipped.objects()
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert stepped.cooperating_ids() == skipped.cooperating_ids()
    with pytest.raises(ValueError):
        skipped.advance(-1)


def test_sense_only_scans_one_agent(tiny_config):
    sim = LocaleSimulator(tiny_config, 5)
    ids = sim.cooperating_ids()
    assert ids[0] == RSU_AGENT_ID and len(ids) >= 2
    frame = sim.sense(np.random.default_rng(0), only=ids[1])
    assert [s.agent.agent_id for s in frame.agents] == ids
    swept = {s.agent.agent_id: len(s.cloud) for s in frame.agents}
    assert swept[ids[1]] > 0
    assert all(n == 0 for a, n in swept.items() if a != ids[1])
