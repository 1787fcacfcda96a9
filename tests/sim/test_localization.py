"""Contributors' own pose estimates: error size, correlation in time, the surveyed RSU,
and the estimate reaching the uplink message and the recording."""

from dataclasses import replace

import numpy as np
import pytest

from conductor.core.contracts import AgentKind, AgentPose, AgentScan, PointCloud
from conductor.core.errors import ContractError
from conductor.core.geometry import pose_matrix
from conductor.sim.config import LocalizationConfig
from conductor.sim.localization import Localization
from conductor.sim.presets import LOCALE_A
from conductor.sim.recording import Recording, RecordingWriter
from conductor.sim.simulator import LocaleSimulator

NOISY = LocalizationConfig(sigma_xy=0.2, sigma_yaw_deg=0.2)


def _errors(config, kind=AgentKind.CAV, n=4000, dt=0.1, seed=0):
    loc = Localization(config, np.random.default_rng(seed))
    agent = AgentPose(7, kind, pose_matrix(10.0, -3.0, 1.9, 0.7))
    out = []
    for k in range(n):
        pose = loc.estimate(agent, k * dt)
        yaw = np.arctan2(pose[1, 0], pose[0, 0]) - 0.7
        out.append((pose[0, 3] - 10.0, pose[1, 3] + 3.0, yaw, pose[2, 3] - 1.9))
    return np.array(out)


def test_errors_have_the_configured_size_and_keep_height():
    e = _errors(NOISY)
    assert e[:, 0].std() == pytest.approx(0.2, rel=0.1)
    assert e[:, 1].std() == pytest.approx(0.2, rel=0.1)
    assert np.rad2deg(e[:, 2]).std() == pytest.approx(0.2, rel=0.1)
    assert np.abs(e[:, 3]).max() < 1e-12
    assert abs(np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]) < 0.1  # independent per frame


def test_gauss_markov_errors_drift_slowly_with_the_same_spread():
    e = _errors(replace(NOISY, correlation_s=5.0), n=20000)
    lag1 = np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.1 / 5.0), abs=0.01)
    assert e[:, 0].std() == pytest.approx(0.2, rel=0.15)


def test_the_rsu_is_surveyed_unless_configured():
    assert np.abs(_errors(NOISY, AgentKind.RSU, n=50)).max() == 0.0
    e = _errors(replace(NOISY, rsu_sigma_xy=0.05), AgentKind.RSU)
    assert e[:, 0].std() == pytest.approx(0.05, rel=0.1)


def test_scans_carry_the_estimate_into_messages_and_recordings(tmp_path):
    config = replace(LOCALE_A, localization=NOISY)
    sim = LocaleSimulator(config, 5)
    frame = sim.step()
    cavs = [s for s in frame.agents if s.agent.kind == AgentKind.CAV]
    assert cavs and all(s.localized is not None for s in frame.agents)
    offsets = [np.linalg.norm(s.reported_pose[:2, 3] - s.agent.pose[:2, 3]) for s in cavs]
    assert max(offsets) > 0.01
    np.testing.assert_array_equal(frame.agents[0].reported_pose, frame.agents[0].agent.pose)
    writer = RecordingWriter(tmp_path / "rec", config, 5, sim.locale)
    writer.write(frame)
    back = Recording(tmp_path / "rec").frame(0)
    for a, b in zip(frame.agents, back.agents, strict=True):
        np.testing.assert_allclose(a.reported_pose, b.reported_pose)
    exact = LocaleSimulator(LOCALE_A, 5).step()
    assert all(s.localized is None for s in exact.agents)
    cloud = PointCloud(np.zeros((0, 3), np.float32), np.zeros(0, np.float32),
                       np.zeros(0, np.int32), 0.0)  # fmt: skip
    with pytest.raises(ContractError):
        AgentScan(frame.agents[1].agent, cloud, np.full((4, 4), np.nan))
