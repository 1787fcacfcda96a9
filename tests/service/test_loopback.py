"""A few seconds of a 3-contributor service on loopback, through the real commands:
`conductor keys`, `conductor serve` (its own process), contributors and a recipient."""

import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
import zmq

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.eval.edge_setup import shipped_perception
from conductor.perception.model import weights_for
from conductor.service import replay
from conductor.service.contributor import Contributor, ContributorConfig
from conductor.service.envelope import seal
from conductor.service.keys import AgentKey, key_path, load_key
from conductor.service.launcher import epoch_now, free_port
from conductor.service.listener import ListenConfig, Listener
from conductor.service.ops import JsonLog, StopFlag
from conductor.sim.presets import LOCALE_B
from conductor.sim.recording import RecordingWriter
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    cfg = replace(LOCALE_B, name="tiny-service", traffic=replace(LOCALE_B.traffic, warmup_s=30.0))
    folder = tmp_path_factory.mktemp("rec")
    sim = LocaleSimulator(cfg, 3)
    writer = RecordingWriter(folder, cfg, 3, sim.locale)
    frames = list(sim.frames(0.5))
    for f in frames:
        writer.write(f)
    common = set.intersection(*({s.agent.agent_id for s in f.agents} for f in frames))
    agents = [0, *sorted(a for a in common if a != 0)[:2]]
    replay.encode_recording(
        folder, shipped_perception("ideal"), weights_for("ideal"), agents=set(agents)
    )
    return folder, agents


def _cli(*args):
    return [sys.executable, "-m", "conductor.cli", *args]


@pytest.mark.parametrize("gate", ["inline", "process"])
def test_three_contributors_feed_an_edge_that_publishes_to_a_recipient(recording, tmp_path, gate):
    folder, agents = recording
    # The RSU signs with an HMAC key, the CAVs with Ed25519 key pairs whose private
    # halves stay with them: the edge's folder gets only their public keys.
    keys, own = tmp_path / "keys", tmp_path / "cav-keys"
    for folder_, ids, scheme in ((keys, agents[:1], "hmac-sha256"), (own, agents[1:], "ed25519")):
        done = subprocess.run(
            _cli("keys", "--dir", str(folder_), "--agents", ",".join(map(str, ids)),
                 "--scheme", scheme),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
    for pub in own.glob("agent-*.pub"):
        (keys / pub.name).write_bytes(pub.read_bytes())
    assert not list(keys.glob(f"agent-{agents[1]}.key"))

    def key_of(agent):
        return load_key(key_path(keys if agent == agents[0] else own, agent))

    up, down = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    ready, summary_path = tmp_path / "ready", tmp_path / "edge.json"
    edge = subprocess.Popen(
        _cli("serve", "--recording", str(folder), "--keys", str(keys), "--uplink", up,
             "--downlink", down, "--ready-file", str(ready), "--json", str(summary_path),
             "--policy", "static-all", "--quiet", "--seconds", "60", "--rsu-link", "wired",
             "--gate", gate),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        while not ready.exists():
            assert edge.poll() is None, edge.communicate()[1]
            assert time.monotonic() < deadline, "the edge did not start"
            time.sleep(0.1)
        meta = replay.read_meta(folder)
        stop = StopFlag(5.0, install=False)
        quiet = JsonLog("test", stream=None)
        listener = Listener(ListenConfig(down), quiet)
        workers = [threading.Thread(target=listener.run, args=(stop,))]
        contributors = []
        for a in agents:
            c = Contributor.replaying(
                replay.AgentReplay.load(folder, a), meta, key_of(a),
                ContributorConfig(up, down, epoch_now()), quiet,
            )  # fmt: skip
            contributors.append(c)
            workers.append(threading.Thread(target=c.run, args=(stop,)))
        for w in workers:
            w.start()
        # an attacker on the same socket: unsigned, forged, spoofed and replayed frames
        push = zmq.Context.instance().socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.connect(up)
        time.sleep(1.0)
        pose = np.eye(4)
        msg = FeatureMessage(agents[1], AgentKind.CAV, time.time(), pose, b"x" * 64)
        stolen = seal(key_of(agents[2]), msg, 1)  # agents[2]'s key
        attacks = [
            seal(None, msg, 2**62), seal(AgentKey.generate(agents[1], "ed25519"), msg, 2**62),
            stolen,
            b"\x00" * 10, b"CNDU" + bytes(100),
        ]  # fmt: skip
        for frame in attacks:
            push.send(frame)
        for w in workers:
            w.join(20)
        push.close(0)
        edge.send_signal(signal.SIGTERM)
        out, err = edge.communicate(timeout=30)
    finally:
        if edge.poll() is None:
            edge.kill()
    assert edge.returncode == 0, err
    summary = json.loads(summary_path.read_text())
    assert summary["stopped_by"] == "SIGTERM"
    # (how many cycles publish depends on this machine's speed: an overrun skips ticks)
    assert summary["published"] >= 5, json.dumps(summary)
    ticks = summary["published"] + summary["missed_ticks"] + sum(summary["skipped"].values())
    assert ticks >= 40  # 10 Hz for the ~5 s the contributors ran
    rejected = summary["rejected"]
    assert rejected.get("gate.unsigned") == 1 and rejected.get("gate.forged") == 1
    assert rejected.get("gate.spoofed_id") == 1 and rejected.get("gate.malformed") == 1
    assert rejected.get("gate.version") == 1
    assert summary["k_cav_mean"] > 0.5  # the CAVs' features were fused
    got = listener.summary()
    assert got["updates"] >= 5 and got["counts"].get("decode_errors", 0) == 0
    assert 0 < got["aoi_ms"]["p50"] < 1000
    for c in contributors:
        assert sum(c.sent.values()) >= 30
    assert "world models published" in out


def test_a_simulating_contributor_sends_its_own_encoded_sweeps(tmp_path):
    from conductor.perception import codec
    from conductor.service.envelope import Gate, GateConfig

    up = f"tcp://127.0.0.1:{free_port()}"
    pull = zmq.Context.instance().socket(zmq.PULL)
    pull.setsockopt(zmq.LINGER, 0)
    pull.bind(up)
    summary = tmp_path / "c.json"
    gate = Gate(None, GateConfig(max_age_s=600.0, require_signature=False, burst=100.0))
    got, done = [], None
    try:
        child = subprocess.Popen(
            _cli("contribute", "--agent", "0", "--simulate", "locale-b", "--scene-seed", "3",
                 "--uplink", up, "--downlink", f"tcp://127.0.0.1:{free_port()}",
                 "--seconds", "4", "--quiet", "--json", str(summary)),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 120
        while done is None and time.monotonic() < deadline:
            while pull.poll(100):
                got.append(gate.check(pull.recv(), time.time()).message)
            done = child.poll()
        while pull.poll(500):
            got.append(gate.check(pull.recv(), time.time()).message)
        if done is None:
            child.kill()
        _, err = child.communicate(timeout=30)
        assert done == 0, err
    finally:
        pull.close(0)
    assert len(got) >= 3
    limits = shipped_perception("ideal").config.codec_limits
    for m in got:
        assert m.agent_id == 0 and m.kind == AgentKind.RSU
        assert len(codec.decode(m.payload, limits).cells) > 0
    ticks = np.array([m.t_sense for m in got]) * 10.0
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-3)  # on the sweep grid
    report = json.loads(summary.read_text())
    assert report["sent"]["features"] == len(got) and report["compute_ms"]["p50"] > 0


def test_a_recording_has_its_own_world(recording, tmp_path):
    folder, _ = recording
    done = subprocess.run(
        _cli("serve", "--recording", str(folder), "--world", "realistic", "--insecure"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode != 0 and "--simulate" in done.stderr


def test_live_passes_cycle_start_and_contributor_niceness_to_the_launcher(tmp_path):
    from conductor.cli import build_parser
    from conductor.cli.service import live_config

    args = build_parser().parse_args(
        ["live", "--recording", str(tmp_path), "--cycle-start", "phase", "--others-nice", "0",
         "--gate", "process"]
    )  # fmt: skip
    cfg = live_config(args)
    assert (cfg.cycle_start, cfg.others_nice, cfg.recording) == ("phase", 0, tmp_path)
    assert cfg.gate == "process"
    default = live_config(build_parser().parse_args(["live", "--simulate", "locale-a"]))
    assert (default.cycle_start, default.others_nice, default.gate) == ("inputs", 19, "inline")
    with pytest.raises(SystemExit):  # niceness is 0-19
        build_parser().parse_args(["live", "--recording", str(tmp_path), "--others-nice", "20"])
