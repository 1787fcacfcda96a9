"""The edge as a service, measured: end to end, faults, overload and security, each a
bounded run of real processes on loopback (``conductor.service.live``).

Scenarios (``--scenario``, several allowed; each stops by itself):

- ``baseline``: N contributors (RSU first) replaying a recorded locale for
  ``--seconds``; the edge publishes every cycle? The listener's AoI (sense → decoded)
  p95 beside the offline composer's (``ReplayEngine`` over the same messages, profile
  and policy; its AoI less the consume lag and drop penalty, which the listener does
  not have). Also scrapes the Prometheus endpoint once.
- ``offline``: the offline composer's figures alone; ``uplink-full``: a fault-free run
  with every CAV sending features every cycle (the selective uplink's reference).
- ``kill-restart``: SIGKILL 30 % of the CAV contributors, restart them 10 s later:
  missed publishes, and track-id switches against ground truth before / during /
  after, beside the same windows of a fault-free run.
- ``stalled``: two recipients subscribe and never read: the edge's cycle time.
- ``skewed``: one contributor's clock runs 2 s ahead: its frames rejected and
  counted; K*_cav and publishes of the rest.
- ``dup-reorder``: every contributor duplicates 20 % and reorders 20 % of frames.
- ``forged``: the three CAVs present in most frames claim poses 6 m east of the truth
  (``contribute --pose-offset``; key holders lying): the edge's pose check
  (``serve --pose-check``) per agent — how often each forger and each honest CAV was
  checked, refused, fused — beside the same run with the check off.
- ``overload``: every contributor sends each tick 10 times (fresh sequence numbers)
  for ``--overload-seconds``, beside a 1× run of the same length: publishes, edge
  RSS, frames refused by the rate limit.
- ``security``: the locale plus an attacker on the uplink socket: ≥ 10,000
  unsigned / forged / spoofed-id / replayed frames and ≥ 100,000 random or mutated
  frames; every one must be refused and the edge keep publishing.
- ``simulated``: ``--sim-contributors`` contributors (RSU first) that run the
  simulator live and encode their own sweeps (``contribute --simulate``, the
  recording's preset and ``--scene-seed``): each one's real encoder time and the
  sweeps it skipped, the edge's publishes and the listener's AoI.

Usage: python benchmarks/bench_service.py --recording DIR [--scenario NAME ...]
           [--contributors 24] [--seconds 300] [--profile local] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import time
import urllib.request
from pathlib import Path

import numpy as np

from conductor.cli.service import ensure_store, live_controller
from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.edge.pose_check import PoseVerdict
from conductor.service.live import LiveConfig, run_live

SCENARIOS = (
    "offline",
    "uplink-full",
    "uplink-selective",
    "baseline",
    "kill-restart",
    "stalled",
    "skewed",
    "dup-reorder",
    "forged",
    "overload",
    "security",
    "simulated",
)


VERDICTS = tuple(v.value for v in PoseVerdict)


def _say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------- offline composer
def offline_aoi(recording: Path, agents: list[int], policy: str, profile: str) -> dict:
    """The replay engine over the same messages: AoI and its sense -> decoded part."""
    from conductor.core.contracts import FeatureMessage
    from conductor.eval.run_locale import run_frames
    from conductor.perception.encoded import EncodedFrame, without_clouds
    from conductor.service import replay
    from conductor.sim.recording import Recording

    rec = Recording(recording)
    stores = [replay.AgentReplay.load(recording, a) for a in agents]
    encoded = []
    for k in range(len(rec)):
        frame = without_clouds(rec.frame(k))
        msgs: list[FeatureMessage] = []
        for s in stores:
            row = s.at(k)
            if row is not None:
                msgs.append(s.message(row))
        encoded.append(EncodedFrame(frame, tuple(msgs)))
    from conductor.eval.edge_setup import build_pipeline, shipped_models
    from conductor.network.aoi import AoIModel

    model, predictor = shipped_models(rec.config, rec.seed)
    pipe = build_pipeline(
        model, predictor, policy, rec.seed, profile, 130.0, "measured",
        controller=live_controller(policy, 130.0, 85.0),
    )  # fmt: skip
    rows = run_frames(pipe, encoded, AoIModel(), np.random.default_rng(rec.seed + 1))
    total = np.array([r.aoi_ms for r in rows])
    decoded = total - np.array([r.aoi_consume_ms + r.aoi_drop_ms for r in rows])
    edge = np.array([r.edge_ms for r in rows])
    # The composer starts the edge when the last fused message is in (the paper's
    # assumption); a clock-driven edge starts at its cycle phase (85 ms after sensing)
    # if that is later: the same AoI with that wait added.
    arrived = np.array([r.aoi_backbone_ms + r.aoi_uplink_ms for r in rows])
    phased = decoded + np.maximum(0.0, 85.0 - arrived)
    return {
        "updates": len(rows),
        "aoi_p50_ms": float(np.percentile(total, 50)),
        "aoi_p95_ms": float(np.percentile(total, 95)),
        "sense_to_decoded_p50_ms": float(np.percentile(decoded, 50)),
        "sense_to_decoded_p95_ms": float(np.percentile(decoded, 95)),
        "with_cycle_phase_p50_ms": float(np.percentile(phased, 50)),
        "with_cycle_phase_p95_ms": float(np.percentile(phased, 95)),
        "edge_p95_ms": float(np.percentile(edge, 95)),
        "k_cav_mean": float(np.mean([r.k_cav for r in rows])),
    }


# ----------------------------------------------------------------- track-id switches
def id_switches(out: Path, recording: Path, epoch: float, windows: list[tuple[float, float]]):
    """Per window (wall-time bounds): id switches per matched ground-truth object-update,
    matching each published track to the recording's object within 2 m."""
    from conductor.sim.recording import Recording

    path = out / "listener-tracks.npz"
    if not path.exists():
        return [math.nan] * len(windows)
    d = np.load(path)
    t, sizes, ids, xy = d["t"], d["sizes"], d["ids"], d["xy"]
    starts = np.cumsum(sizes) - sizes
    rec = Recording(recording)
    n = len(rec)
    gts = {}
    res = []
    for lo, hi in windows:
        last: dict[int, int] = {}
        switches = matched = 0
        for i in np.nonzero((t >= lo) & (t < hi))[0]:
            k = int(round((t[i] - epoch) * rec.config.frame_rate)) % n
            if k not in gts:
                g = rec.frame(k).gt
                gts[k] = (g.ids[g.in_locale], g.boxes[g.in_locale, :2])
            gid, gxy = gts[k]
            txy = xy[starts[i] : starts[i] + sizes[i]]
            tid = ids[starts[i] : starts[i] + sizes[i]]
            if not len(txy) or not len(gxy):
                continue
            dist = np.hypot(*(gxy[:, None, :] - txy[None, :, :]).transpose(2, 0, 1))
            for g in range(len(gid)):
                j = int(np.argmin(dist[g]))
                if dist[g, j] < 2.0:
                    matched += 1
                    prev = last.get(int(gid[g]))
                    if prev is not None and prev != int(tid[j]):
                        switches += 1
                    last[int(gid[g])] = int(tid[j])
        res.append(switches / matched if matched else math.nan)
    return res


# ----------------------------------------------------------------- security corpus
SPARE = (4242, 4243)  # keys the edge issued that no running contributor uses


def attacker(n_attacks: int, n_fuzz: int, report: dict):
    """Frames under the spare agents' ids: one valid frame of 4242 (then every replay of
    it is stale), then unsigned, forged (a flipped tag bit), spoofed-id (4242's key
    claiming 4243) and replayed frames in turn, then random and mutated frames."""
    import zmq

    from conductor.core.contracts import AgentKind, FeatureMessage
    from conductor.service.envelope import seal
    from conductor.service.keys import key_path, load_key

    def run(locale, keys, agents):
        time.sleep(3.0)
        rng = np.random.default_rng(7)
        push = zmq.Context.instance().socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 2000)
        push.connect(locale.uplink)
        key = load_key(key_path(keys, SPARE[0]))

        def msg(agent: int) -> FeatureMessage:
            return FeatureMessage(agent, AgentKind.CAV, time.time(), np.eye(4), b"x" * 2000)

        seq = time.time_ns() // 1000
        primer = seal(key, msg(SPARE[0]), seq)
        push.send(primer)
        time.sleep(0.5)
        kinds = {"unsigned": 0, "forged": 0, "spoofed_id": 0, "replayed": 0}
        for i in range(n_attacks):
            kind = ("unsigned", "forged", "spoofed_id", "replayed")[i % 4]
            if kind == "unsigned":
                frame = seal(None, msg(SPARE[0]), seq + 1 + i)
            elif kind == "forged":
                b = bytearray(seal(key, msg(SPARE[0]), seq + 1 + i))
                b[-1 - int(rng.integers(0, 32))] ^= 1 << int(rng.integers(0, 8))
                frame = bytes(b)
            elif kind == "spoofed_id":
                frame = seal(key, msg(SPARE[1]), seq + 1 + i, agent_id=SPARE[1])
            else:
                frame = primer if i % 8 == 3 else seal(key, msg(SPARE[0]), seq - i)
            kinds[kind] += 1
            push.send(frame)
        for i in range(n_fuzz):
            if i % 2:
                frame = rng.bytes(int(rng.integers(0, 3000)))
            else:
                b = bytearray(primer)
                for _ in range(int(rng.integers(1, 8))):
                    b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
                frame = bytes(b[: int(rng.integers(1, len(b) + 1))])
            push.send(frame)
        push.close()
        report.update(attacks=kinds, fuzz=n_fuzz)

    return run


# ----------------------------------------------------------------- scenarios
def _live(args, name: str, **kw) -> dict:
    cfg = LiveConfig(
        args.recording, args.out / name, kw.pop("seconds", args.fault_seconds), args.policy,
        args.profile, contributors=kw.pop("contributors", args.contributors),
        keep_tracks=True, others_nice=args.others_nice, threads=args.threads,
        feature_hold_s=args.feature_hold_ms / 1e3, cycle_start=args.cycle_start,
        rsu_link=args.rsu_link, gate=args.gate, **kw,
    )  # fmt: skip
    _say(f"{name}: {cfg.seconds:g} s, {cfg.contributors} contributors")
    return run_live(cfg, on_phase=lambda m: _say(f"{name}: {m}"))


def window(s: dict) -> dict:
    """The run's figures over its measured window (after the warm-up): from the edge's
    per-tick log and the listener's per-update log."""
    out = Path(s["config"]["out"])
    lo, hi = s["measure_from"], s["measure_to"]
    ticks = np.genfromtxt(out / "edge-cycles.csv", delimiter=",", names=True, dtype=None,
                          encoding=None)  # fmt: skip
    ticks = np.atleast_1d(ticks)
    inside = (ticks["t"] >= lo) & (ticks["t"] < hi)
    pub = inside & (ticks["outcome"] == "published")
    rows = np.atleast_1d(np.genfromtxt(out / "listener.csv", delimiter=",", names=True))
    got = rows[(rows["t_decoded"] >= lo) & (rows["t_decoded"] < hi)] if rows.size else rows
    aoi = got["aoi_ms"] if got.size else np.zeros(0)
    return {
        "seconds": hi - lo,
        "ticks": int(inside.sum()),
        "published": int(pub.sum()),
        "missed": int((inside & (ticks["outcome"] == "missed")).sum()),
        "skipped": int((inside & ~pub & (ticks["outcome"] != "missed")).sum()),
        # skipped cycles that re-sent the latest world model (serve's repeat)
        "repeated": int(
            (inside & np.char.endswith(ticks["outcome"].astype(str), "+repeated")).sum()
        ),
        "cycle_p50_ms": float(np.percentile(ticks["compute_ms"][pub], 50)) if pub.any() else None,
        "cycle_p95_ms": float(np.percentile(ticks["compute_ms"][pub], 95)) if pub.any() else None,
        "k_cav_mean": float(ticks["k_cav"][pub].mean()) if pub.any() else None,
        "aoi_p50_ms": float(np.percentile(aoi, 50)) if aoi.size else None,
        "aoi_p95_ms": float(np.percentile(aoi, 95)) if aoi.size else None,
        "compliance": float(np.mean(aoi <= 300.0)) if aoi.size else None,
        "listener_updates": int(aoi.size),
    }


def _edge(s: dict) -> dict:
    e = s.get("edge") or {}
    li = s.get("listener") or {}
    return {
        "window": window(s),
        "whole_run": {
            "published": e.get("published"),
            "repeated": e.get("repeated"),
            "missed_ticks": e.get("missed_ticks"),
            "early_starts": e.get("early_starts"),
            "skipped": e.get("skipped"),
            "listener_counts": li.get("counts"),
        },
        "rejected": e.get("rejected"),
        "counts": e.get("counts"),
        "rss_mb": e.get("rss_mb"),
        "uplink_bytes_per_cycle": s.get("uplink_bytes_per_cycle"),
        "uplink_bytes_by_type_per_cycle": s.get("uplink_bytes_by_type_per_cycle"),
        "edge_alive_at_end": s.get("edge_alive_at_end"),
    }


def scenario(args, name: str) -> dict:
    if name == "offline":  # the offline composer alone (the baseline includes it)
        from conductor.service.live import choose_agents

        agents = choose_agents(args.recording, args.contributors)
        return offline_aoi(args.recording, agents, args.policy, args.profile)
    if name == "uplink-full":  # every CAV sends features: the selective uplink's reference
        return _edge(_live(args, name, uplink_mode="full"))
    if name == "uplink-selective":  # a fault-free run as the baseline, ``--fault-seconds``
        return _edge(_live(args, name))
    if name == "baseline":
        port = _free_port()
        scrape: dict = {}

        def scraper(locale, keys, agents):
            time.sleep(20.0)
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as r:
                    text = r.read().decode()
                names = {ln.split("{")[0].split(" ")[0] for ln in text.splitlines()}
                scrape["series"] = sorted(n for n in names if n.startswith("conductor_"))
            except OSError as exc:
                scrape["error"] = str(exc)

        cfg = LiveConfig(
            args.recording, args.out / name, args.seconds, args.policy, args.profile,
            contributors=args.contributors, metrics_port=port, others_nice=args.others_nice,
            threads=args.threads, feature_hold_s=args.feature_hold_ms / 1e3,
            cycle_start=args.cycle_start, rsu_link=args.rsu_link,
        )  # fmt: skip
        _say(f"baseline: {cfg.seconds:g} s, {cfg.contributors} contributors")
        s = run_live(cfg, on_phase=lambda m: _say(f"baseline: {m}"), while_running=scraper)
        out = _edge(s)
        _say("baseline: the offline composer over the same messages")
        out["offline"] = offline_aoi(args.recording, s["agents"], args.policy, args.profile)
        out["metrics_series"] = scrape
        li = out["window"]["aoi_p95_ms"]
        off = out["offline"]["sense_to_decoded_p95_ms"]
        out["aoi_p95_vs_offline"] = li / off if li else None
        phased = out["offline"]["with_cycle_phase_p95_ms"]
        out["aoi_p95_vs_offline_with_cycle_phase"] = li / phased if li else None
        return out
    if name == "kill-restart":
        clean = _live(args, "kill-restart-clean")
        faulty = _live(args, name, kill_fraction=0.3, kill_at_s=20.0, restart_after_s=10.0)
        res = {"clean": _edge(clean), "faulty": _edge(faulty), "victims": faulty["victims"]}
        for key, s in (("clean", clean), ("faulty", faulty)):
            # the clean run's windows sit at the same offset from its measured start
            t_kill = s["measure_from"] + (faulty["kill_wall_time"] - faulty["measure_from"])
            windows = [(t_kill - 15, t_kill), (t_kill, t_kill + 10), (t_kill + 10, t_kill + 25)]
            res[key]["id_switches_before_during_after"] = id_switches(
                args.out / ("kill-restart-clean" if key == "clean" else name), args.recording,
                s["epoch"], windows,
            )  # fmt: skip
        return res
    if name == "stalled":
        return {"clean": _edge(_live(args, "stalled-clean")),
                "stalled": _edge(_live(args, name, stalled_listeners=2))}  # fmt: skip
    if name == "skewed":
        s = _live(args, name, skewed=1)
        out = _edge(s)
        sent = [c for c in s["contributor_summaries"] if c["agent"] in s["skewed"]]
        out["skewed_sent"] = sum(sum(c["sent"].values()) for c in sent)
        out["skewed_agents"] = s["skewed"]
        return out
    if name == "dup-reorder":
        return _edge(_live(args, name, duplicate=0.2, reorder=0.2))
    if name == "forged":
        out = {}
        for check in ("on", "off"):
            s = _live(args, f"forged-check-{check}", forgers=3, pose_check=check)
            res = _edge(s)
            e = s.get("edge") or {}
            verdicts = e.get("pose_checks_by_agent") or {}
            fused = e.get("fused_by_agent") or {}
            forgers = {str(a) for a in s["forgers"]}

            def total(agents, what, verdicts=verdicts):
                return sum(verdicts.get(a, {}).get(what, 0) for a in agents)

            honest = {a for a in verdicts if a not in forgers}
            res["forgers"] = sorted(forgers)
            res["forger_checks"] = {v: total(forgers, v) for v in VERDICTS}
            res["honest_checks"] = {v: total(honest, v) for v in VERDICTS}
            res["forger_updates_fused"] = sum(fused.get(a, 0) for a in forgers)
            res["pose_checks_by_agent"] = verdicts
            res["fused_by_agent"] = fused
            out[check] = res
        return out
    if name == "overload":
        one = _live(args, "overload-1x", seconds=args.overload_seconds)
        ten = _live(args, name, seconds=args.overload_seconds, flood_multiplier=10)
        a, b = _edge(one), _edge(ten)
        ratio = (b["rss_mb"] or {}).get("max", math.nan) / (a["rss_mb"] or {}).get("max", math.nan)
        return {"1x": a, "10x": b, "rss_max_ratio": ratio}
    if name == "security":
        report: dict = {}
        cfg = LiveConfig(
            args.recording, args.out / name, args.security_seconds, args.policy, args.profile,
            contributors=args.contributors, spare_keys=SPARE,
        )  # fmt: skip
        _say(f"security: {args.attacks} attack frames, {args.fuzz} random/mutated frames")
        s = run_live(cfg, on_phase=lambda m: _say(f"security: {m}"),
                     while_running=attacker(args.attacks, args.fuzz, report))  # fmt: skip
        out = _edge(s)
        out.update(report)
        by_agent = (s.get("edge") or {}).get("accepted_by_agent") or {}
        # the one valid primer frame is the only frame of the spare ids the edge may take
        out["attack_frames_accepted"] = (
            by_agent.get(str(SPARE[0]), 0) - 1 + by_agent.get(str(SPARE[1]), 0)
        )
        return out
    if name == "simulated":
        from conductor.sim.recording import Recording

        rec = Recording(args.recording)
        cfg = LiveConfig(
            None, args.out / name, args.fault_seconds, args.policy, args.profile,
            contributors=args.sim_contributors, others_nice=args.others_nice,
            threads=args.threads, simulate=rec.config.name, scene_seed=args.scene_seed,
        )  # fmt: skip
        _say(f"simulated: {cfg.seconds:g} s, {cfg.contributors} live-simulating contributors")
        s = run_live(cfg, on_phase=lambda m: _say(f"simulated: {m}"))
        out = _edge(s)
        out["preset"], out["scene_seed"] = rec.config.name, args.scene_seed
        out["contributors"] = [
            {k: c.get(k) for k in ("agent", "sent", "compute_ms", "skipped_compute")}
            for c in s["contributor_summaries"]
        ]
        return out
    raise SystemExit(f"unknown scenario {name}")


def _free_port() -> int:
    from conductor.service.launcher import free_port

    return free_port()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--recording", type=Path, required=True)
    p.add_argument("--scenario", action="append", choices=SCENARIOS)
    p.add_argument("--contributors", type=int, default=24)
    p.add_argument("--seconds", type=float, default=300.0, help="baseline run time")
    p.add_argument("--fault-seconds", type=float, default=50.0)
    p.add_argument("--overload-seconds", type=float, default=120.0)
    p.add_argument("--security-seconds", type=float, default=60.0)
    p.add_argument("--attacks", type=int, default=10_000)
    p.add_argument("--fuzz", type=int, default=100_000)
    p.add_argument("--sim-contributors", type=int, default=3, help="simulated: how many")
    p.add_argument("--scene-seed", type=int, default=100, help="simulated: traffic seed")
    p.add_argument("--feature-hold-ms", type=float, default=0.0, help="CAVs' feature hold")
    p.add_argument("--cycle-start", choices=("phase", "inputs"), default="inputs")
    p.add_argument("--rsu-link", choices=("radio", "wired"), default="radio")
    p.add_argument("--gate", choices=("inline", "process"), default="inline",
                   help="where the edge checks frames (serve --gate)")  # fmt: skip
    p.add_argument("--policy", default="joint")
    p.add_argument(
        "--others-nice", type=int, default=19, help="CAV contributors' and recipients' niceness"
    )
    p.add_argument("--threads", type=int, default=1, help="the edge's torch threads")
    p.add_argument("--profile", default="paper-a10")
    p.add_argument("--out", type=Path, default=Path("runs/bench-service"))
    p.add_argument("--json", help="also write the figures as JSON here")
    args = p.parse_args()

    set_compute_threads(args.threads)  # the offline composer's edge as the live one's
    ensure_store(args.recording)
    results = {}
    for name in args.scenario or SCENARIOS:
        results[name] = scenario(args, name)
        print(json.dumps({name: results[name]}, indent=1, default=str), flush=True)
    if args.json:
        write_figures(args.json, {"benchmark": "service", "recording": str(args.recording),
                                  "contributors": args.contributors, "profile": args.profile,
                                  "policy": args.policy, "results": results})  # fmt: skip


if __name__ == "__main__":
    main()
