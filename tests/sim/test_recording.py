import json

import numpy as np
import pytest

from conductor.core.errors import RecordingError
from conductor.sim.recording import Recording, RecordingWriter
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture
def recorded(tiny_config, tmp_path):
    sim = LocaleSimulator(tiny_config, 3)
    writer = RecordingWriter(tmp_path / "rec", tiny_config, 3, sim.locale)
    frames = []
    for frame in sim.frames(0.3):
        writer.write(frame)
        frames.append(frame)
    return tmp_path / "rec", frames, sim


def test_round_trip(recorded):
    folder, frames, sim = recorded
    rec = Recording(folder)
    assert len(rec) == len(frames) == 3
    assert rec.config == sim.config and rec.seed == 3
    for original, loaded in zip(frames, rec, strict=True):
        assert loaded.index == original.index and loaded.t == pytest.approx(original.t)
        assert loaded.signal_phase == original.signal_phase
        for name in (
            "ids",
            "classes",
            "boxes",
            "velocities",
            "parked",
            "in_locale",
            "rsu_occluded",
            "rsu_points",
            "rsu_occluded_points",
            "visible_points",
        ):
            np.testing.assert_array_equal(getattr(loaded.gt, name), getattr(original.gt, name))
        assert len(loaded.agents) == len(original.agents)
        for a, b in zip(original.agents, loaded.agents, strict=True):
            assert a.agent.agent_id == b.agent.agent_id and a.agent.kind == b.agent.kind
            np.testing.assert_array_equal(a.agent.pose, b.agent.pose)
            np.testing.assert_array_equal(a.cloud.ray_index, b.cloud.ray_index)
            np.testing.assert_array_equal(a.cloud.hit_id, b.cloud.hit_id)
            np.testing.assert_allclose(b.cloud.xyz, a.cloud.xyz, atol=1.5e-3)
            np.testing.assert_allclose(b.cloud.intensity, a.cloud.intensity, atol=1 / 255)
    locale = rec.locale
    assert len(locale.lanes) == len(sim.locale.lanes)
    np.testing.assert_array_equal(locale.parked, sim.locale.parked)
    np.testing.assert_array_equal(locale.conflicts, sim.locale.conflicts)
    for la, lb in zip(locale.lanes, sim.locale.lanes, strict=True):
        np.testing.assert_allclose(la.polyline, lb.polyline)


def test_corrupt_frame_gives_a_typed_error(recorded):
    folder, _, _ = recorded
    path = folder / "frames" / "000001.npz"
    path.write_bytes(path.read_bytes()[:200])
    rec = Recording(folder)
    rec.frame(0)
    with pytest.raises(RecordingError, match="frame 1: corrupt"):
        rec.frame(1)
    with pytest.raises(RecordingError, match="out of range"):
        rec.frame(99)


def test_missing_or_foreign_folders(tmp_path, recorded):
    with pytest.raises(RecordingError, match="not a folder"):
        Recording(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="no meta.json"):
        Recording(tmp_path / "empty")
    folder, _, _ = recorded
    meta = json.loads((folder / "meta.json").read_text())
    meta["version"] = 99
    (folder / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="version 99"):
        Recording(folder)


def test_writer_refuses_unwritable_or_used_folders(tiny_config, tmp_path, recorded):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    sim_locale = recorded[2].locale
    with pytest.raises(RecordingError, match="cannot write"):
        RecordingWriter(blocker / "sub", tiny_config, 0, sim_locale)
    with pytest.raises(RecordingError, match="already holds"):
        RecordingWriter(recorded[0], tiny_config, 0, sim_locale)
