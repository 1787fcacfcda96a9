"""The replay engine: the AoI of an update is the age of exactly the messages it fused."""

from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.core.clock import FakeClock
from conductor.edge.engine import EngineConfig, ReplayEngine
from conductor.edge.pipeline import EdgePipeline
from conductor.network.aoi import AoIModel
from conductor.network.transport import Trip
from conductor.perception.encoded import EncodedFrame


@dataclass
class ScriptedNetwork:
    """Uplink delays by agent id (NaN: lost); records every trip and load it made."""

    uplink_ms: dict[int, float]
    lost: set[tuple[int, int]] = field(default_factory=set)  # (frame index, agent id)
    model: AoIModel = field(default_factory=AoIModel)
    made: list[Trip] = field(default_factory=list)
    loads: list[int] = field(default_factory=list)
    frame: int = 0

    def trips(self, messages, n_active, rng):
        self.loads.append(n_active)
        out = []
        for m in messages:
            up = self.uplink_ms.get(m.agent_id, 20.0)
            if (self.frame, m.agent_id) in self.lost:
                up = float("nan")
            out.append(Trip(m, 15.0, up))
        self.frame += 1
        self.made.extend(out)
        return out

    def compose(self, fused, edge_ms, rng, recipients):
        return self.model.compose(fused, edge_ms, rng, recipients)


def _engine(scene, name, network, **config):
    _, _, model, predictor = scene
    pipe = EdgePipeline(model, predictor, PAPER_A10, policy(name), clock=FakeClock())
    return ReplayEngine(pipe, np.random.default_rng(0), network, EngineConfig(**config))


def _encoded(scene):
    frames, messages, _, _ = scene
    return [EncodedFrame(f, tuple(m)) for f, m in zip(frames, messages, strict=True)]


def test_the_aoi_is_the_age_of_the_fused_messages_from_their_own_draws(scene):
    frames = _encoded(scene)
    cav_ids = [m.agent_id for m in frames[0].messages[1:]]
    delays = {0: 5.0, **{a: 10.0 + 7.0 * i for i, a in enumerate(cav_ids)}}
    network = ScriptedNetwork(delays)
    updates = list(_engine(scene, "static-all", network).run(frames))
    assert len(updates) == len(frames)
    for u in updates:
        made = {(t.message.agent_id, t.message.t_sense): t for t in network.made}
        for trip in u.fused:  # the very trips the uplink made, not fresh draws
            assert made[(trip.message.agent_id, trip.message.t_sense)] is trip
            assert trip.arrival <= u.frame.t + 0.1  # in by the cycle's close
        assert [t.message.agent_id for t in u.fused] == list(u.result.decision.selected_ids)
        t_represent = u.result.world.t_represent
        assert t_represent == min(t.message.t_sense for t in u.fused)
        last_in = max(t.arrival for t in u.fused)
        edge = u.result.timings.total
        assert u.aoi.upstream == pytest.approx((last_in - t_represent) * 1e3 + edge + 3.0)
        # The slowest fused CAV is the one the update waited for.
        slowest = max(delays.get(i, 20.0) for i in u.result.decision.selected_ids)
        assert u.aoi.uplink == slowest and u.aoi.backbone == 15.0


def _without_fallback(engine: ReplayEngine) -> ReplayEngine:
    cfg = engine.pipeline.admission.config
    engine.pipeline.admission.config = replace(cfg, anchor_fallback=False)
    return engine


def test_a_late_packet_is_not_fused_and_a_skipped_cycle_lets_it_in_next(scene):
    """With the anchor fallback off, a lost RSU packet skips the cycle; the late agent's
    packet of that frame is in by the next close and fused with everyone's current ones:
    that update is as old as the packet."""
    frames = _encoded(scene)
    late = frames[0].messages[1].agent_id
    network = ScriptedNetwork({late: 150.0}, lost={(1, 0)})  # 150 + 15 ms > the 100 ms close
    engine = _without_fallback(_engine(scene, "static-all", network))
    updates = list(engine.run(frames))
    assert engine.skipped == {"no_rsu_message": 1}
    published = [f.frame.index for i, f in enumerate(frames) if i != 1]
    assert [u.frame.index for u in updates] == published
    first = updates[0]
    assert late not in first.result.decision.selected_ids  # still in the air at the close
    for u in updates[1:]:
        old = [t for t in u.fused if t.message.agent_id == late]
        assert old and old[0].message.t_sense < u.frame.t
        t_represent = u.result.world.t_represent
        assert t_represent == old[0].message.t_sense
        edge = u.result.timings.total
        assert u.aoi.upstream == pytest.approx(165.0 + edge + 3.0)
        assert (u.aoi.backbone, u.aoi.uplink, u.aoi.skew) == (15.0, 150.0, 0.0)


def test_a_lost_rsu_packet_fuses_the_cavs_alone_on_the_rsus_canvas(scene):
    frames = _encoded(scene)
    late = frames[0].messages[1].agent_id
    network = ScriptedNetwork({late: 150.0}, lost={(1, 0)})
    engine = _engine(scene, "static-all", network)
    updates = list(engine.run(frames))
    # the cycle whose RSU packet was lost still publishes, from its CAVs: every frame
    # has an update, and no fused trip is the RSU's
    assert not engine.skipped and engine.pipeline.admission.anchor_absent_cycles == 1
    assert [u.frame.index for u in updates] == [f.frame.index for f in frames]
    without = updates[1]
    assert without.fused and all(t.message.agent_id != 0 for t in without.fused)
    assert without.result.decision.selected_ids[0] == 0  # the anchor, as on the wire
    # the stand-in never sets the scene time: it is the fused CAVs' own
    assert without.result.world.t_represent == min(t.message.t_sense for t in without.fused)
    # the late agent's packets now always show a scene already published: refused
    assert all(late not in {t.message.agent_id for t in u.fused} for u in updates)
    assert engine.pipeline.rejected["late"] == len(frames) - 1


def test_without_any_rsu_message_yet_or_with_the_fallback_off_the_cycle_is_skipped(scene):
    frames = _encoded(scene)
    first_lost = _engine(scene, "static-all", ScriptedNetwork({}, lost={(0, 0)}))
    updates = list(first_lost.run(frames))  # no RSU pose known yet at frame 0
    assert first_lost.skipped == {"no_rsu_message": 1}
    assert [u.frame.index for u in updates] == [f.frame.index for f in frames[1:]]
    off = _without_fallback(_engine(scene, "static-all", ScriptedNetwork({}, lost={(1, 0)})))
    list(off.run(frames))
    assert off.skipped == {"no_rsu_message": 1}


def test_uplink_load_all_or_the_previous_fused_count(scene):
    frames = _encoded(scene)
    n = len(frames[0].messages)
    everyone = ScriptedNetwork({})
    list(_engine(scene, "joint", everyone).run(frames))
    assert everyone.loads == [len(f.messages) for f in frames]
    paper = ScriptedNetwork({})
    updates = list(_engine(scene, "joint", paper, uplink_load="selected").run(frames))
    assert paper.loads[0] == n  # nothing fused yet: everyone is active
    assert paper.loads[1:] == [len(u.fused) for u in updates[:-1]]


def test_an_undecodable_rsu_message_is_counted_and_its_cycle_fuses_the_cavs(scene):
    frames = _encoded(scene)
    rsu = frames[1].messages[0]
    broken = EncodedFrame(frames[1].frame, (replace(rsu, payload=b"junk"), *frames[1].messages[1:]))
    engine = _engine(scene, "joint", ScriptedNetwork({}))
    updates = list(engine.run([frames[0], broken, *frames[2:]]))
    assert not engine.skipped and len(updates) == len(frames)
    assert engine.pipeline.rejected["undecodable"] == 1
    assert engine.pipeline.admission.anchor_absent_cycles == 1
    assert updates[1].result.decision.k_cav >= 1  # Joint fuses at least one CAV then
    off = _without_fallback(_engine(scene, "joint", ScriptedNetwork({})))
    assert len(list(off.run([frames[0], broken, *frames[2:]]))) == len(frames) - 1
    assert off.skipped == {"no_valid_rsu_message": 1}


def test_a_frame_whose_time_goes_backwards_is_skipped_and_the_run_goes_on(scene):
    frames = _encoded(scene)
    engine = _engine(scene, "joint", ScriptedNetwork({}))
    order = [frames[0], frames[2], frames[1], frames[3]]  # frame 1 arrives after frame 2
    updates = list(engine.run(order))
    assert engine.skipped == {"clock_backwards": 1}
    assert [u.frame.index for u in updates] == [frames[i].frame.index for i in (0, 2, 3)]
