"""Unsynchronised sweeps: each CAV senses a fixed phase before the RSU, and what it
sees (the scene and its own pose) is the scene of that earlier instant."""

from dataclasses import replace

import numpy as np
import pytest

from conductor.core.contracts import AgentKind
from conductor.core.geometry import invert_pose
from conductor.sim.config import AsynchronyConfig
from conductor.sim.ids import FIRST_VEHICLE_ID
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator

ASYNC = replace(LOCALE_A, asynchrony=AsynchronyConfig(sweep_phase_s=0.1))


def test_cavs_sense_a_fixed_phase_before_the_rsu():
    sim = LocaleSimulator(ASYNC, 11)
    f1, f2 = sim.step(), sim.step()
    assert f1.agents[0].cloud.t_sense == f1.t  # the RSU is the time reference
    lags = {s.agent.agent_id: f1.t - s.cloud.t_sense for s in f1.agents[1:]}
    assert all(0.0 <= lag < 0.1 for lag in lags.values()) and len(set(lags.values())) > 1
    for s in f2.agents[1:]:
        if s.agent.agent_id in lags:
            assert f2.t - s.cloud.t_sense == pytest.approx(lags[s.agent.agent_id], abs=1e-9)


def test_a_cav_sees_the_scene_of_its_sense_time():
    sim = LocaleSimulator(ASYNC, 11)
    frame = sim.step()
    gt = frame.gt
    row_of = {int(i): r for r, i in enumerate(gt.ids)}
    checked = 0
    for scan in frame.agents[1:]:
        lag = frame.t - scan.cloud.t_sense
        own = row_of[scan.agent.agent_id]
        # its pose is where it was at its sense time
        expect = gt.boxes[own, :2] - gt.velocities[own, :2] * lag
        np.testing.assert_allclose(scan.agent.pose[:2, 3], expect, atol=1e-3)
        world = (
            scan.cloud.xyz.astype(np.float64) @ scan.agent.pose[:3, :3].T + scan.agent.pose[:3, 3]
        )
        for hid in np.unique(scan.cloud.hit_id):
            r = row_of.get(int(hid))
            if hid < FIRST_VEHICLE_ID or r is None or np.hypot(*gt.velocities[r, :2]) < 5:
                continue
            pts = world[scan.cloud.hit_id == hid]
            box = gt.boxes[r].astype(np.float64)
            shift = gt.velocities[r, :2] * lag
            if len(pts) < 30 or np.hypot(*shift) < 0.3:
                continue
            then = box.copy()
            then[:2] -= shift
            # returns lie on the surface of the box where it was, not where it is now
            assert np.abs(_sdf(pts, then)).mean() < 0.5 * np.abs(_sdf(pts, box)).mean()
            checked += 1
    assert checked > 0


def _sdf(points, box):
    """Signed distance of points to a yawed box's surface."""
    c, s = np.cos(box[6]), np.sin(box[6])
    d = points - box[:3]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    q = np.abs(local) - box[3:6] / 2
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return outside + np.minimum(q.max(axis=1), 0.0)


def test_synchronous_sensing_is_unchanged():
    a = LocaleSimulator(LOCALE_A, 11).step()
    assert all(s.cloud.t_sense == a.t for s in a.agents)
    assert invert_pose(a.agents[0].agent.pose) is not None
    assert a.agents[1].agent.kind == AgentKind.CAV
