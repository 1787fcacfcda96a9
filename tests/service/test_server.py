"""The edge server's cycle: a cycle without a new world model re-sends the latest."""

import numpy as np
import zmq

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import FeatureMessage
from conductor.edge.pipeline import EdgePipeline
from conductor.service.edge_core import EdgeCore, ServiceConfig
from conductor.service.envelope import seal
from conductor.service.keys import AgentKey, Keyring
from conductor.service.listener import ListenConfig, Listener
from conductor.service.server import EdgeServer, Metrics, ServeConfig

BASE = 1_800_000_000.0


class Pub:
    """A PUB socket that keeps what was sent (``full``: every send refused)."""

    def __init__(self, full=False):
        self.sent, self.full = [], full

    def send(self, data, flags=0):
        if self.full:
            raise zmq.Again()
        self.sent.append(bytes(data))


def _server(scene, repeat):
    frames, messages, model, predictor = scene
    keys = {m.agent_id: AgentKey.generate(m.agent_id) for ms in messages for m in ms}
    pipe = EdgePipeline(
        model, predictor, PAPER_A10, policy("static-all"), clock=FakeClock(), timing="modelled"
    )
    core = EdgeCore(
        pipe, Keyring(tuple(keys.values())), np.random.default_rng(0), ServiceConfig(radio=False)
    )
    return EdgeServer(core, ServeConfig(repeat_latest=repeat)), keys


def _feed(server, keys, frame, msgs, seq):
    for m in msgs:
        shifted = FeatureMessage(m.agent_id, m.kind, m.t_sense + BASE, m.pose, m.payload)
        server.core.intake(seal(keys[m.agent_id], shifted, next(seq)), frame.t + BASE + 0.02)


def test_a_cycle_without_a_new_world_model_resends_the_latest(scene):
    frames, messages, _, _ = scene
    for repeat in (True, False):
        server, keys = _server(scene, repeat)
        metrics, pub, seq = Metrics(None), Pub(), iter(range(1, 10_000))
        server._one_cycle(frames[0].t + BASE - 0.04, pub, metrics)  # nothing ever came in
        assert pub.sent == [] and server.repeated == 0  # nothing to repeat yet
        assert server.skipped["no_rsu_message"] == 1
        _feed(server, keys, frames[0], messages[0], seq)
        server._one_cycle(frames[0].t + BASE + 0.06, pub, metrics)
        assert server.published == 1 and len(pub.sent) == 1
        # the next cycle's messages are all lost: no new world model
        server._one_cycle(frames[1].t + BASE + 0.06, pub, metrics)
        assert server.skipped["no_rsu_message"] == 2 and server.published == 1
        if repeat:
            assert pub.sent == [pub.sent[0]] * 2 and server.repeated == 1
            assert server.ticks[-1][1] == "no_rsu_message+repeated"
        else:
            assert len(pub.sent) == 1 and server.repeated == 0
            assert server.ticks[-1][1] == "no_rsu_message"
        # a new model replaces the one repeated
        _feed(server, keys, frames[2], messages[2], seq)
        server._one_cycle(frames[2].t + BASE + 0.06, pub, metrics)
        assert server.published == 2 and pub.sent[-1] != pub.sent[0]
        assert server.summary(1.0, "time")["repeated"] == (1 if repeat else 0)
        # a recipient decodes each new model once and counts the copy it already had
        listener = Listener(ListenConfig(radio=False))
        for data in pub.sent:
            listener._decode(data, BASE)
        assert listener.counts["decoded"] == 2 and listener.counts["gaps"] == 0
        assert listener.counts["repeats"] == (1 if repeat else 0)
        assert listener.counts["out_of_order"] == 0


def test_a_repeat_that_cannot_be_sent_counts_as_a_failed_publish(scene):
    frames, messages, _, _ = scene
    server, keys = _server(scene, True)
    metrics, seq = Metrics(None), iter(range(1, 10_000))
    _feed(server, keys, frames[0], messages[0], seq)
    server._one_cycle(frames[0].t + BASE + 0.06, Pub(), metrics)
    server._one_cycle(frames[1].t + BASE + 0.06, Pub(full=True), metrics)
    assert server.repeated == 0 and server.publish_failed == 1
