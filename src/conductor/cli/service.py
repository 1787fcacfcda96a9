"""The edge as a service: ``keys``, ``serve``, ``contribute``, ``listen`` and ``live``.

Every process binds or connects on 127.0.0.1 only unless ``--allow-remote`` is given;
each prints a table at the end (SIGINT/SIGTERM or ``--seconds``) and writes the same
figures with ``--json FILE``. Logs are JSON lines on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from conductor.cli.options import (
    STUDY_PRESETS,
    add_config,
    add_json,
    add_threads,
    add_world,
    non_negative,
    positive_int,
    seed_value,
    unit_interval,
)
from conductor.cli.output import CliError, console, figure_table, write_json
from conductor.control.policy import POLICIES
from conductor.service.keys import SCHEMES
from conductor.service.ops import DEFAULT_DOWNLINK, DEFAULT_UPLINK
from conductor.sim.presets import DEFAULT_WORLD


def register(sub: argparse._SubParsersAction) -> None:
    _keys(sub)
    _serve(sub)
    _contribute(sub)
    _listen(sub)
    _live(sub)


# --------------------------------------------------------------------- parsers
def _endpoints(p: argparse.ArgumentParser) -> None:
    p.add_argument("--uplink", default=DEFAULT_UPLINK, help="contributors -> edge (PUSH/PULL)")
    p.add_argument("--downlink", default=DEFAULT_DOWNLINK, help="edge -> recipients (PUB/SUB)")
    p.add_argument(
        "--allow-remote", action="store_true", help="accept endpoints beyond the loopback"
    )
    p.add_argument(
        "--curve", type=Path, metavar="DIR",
        help="encrypt both links with CurveZMQ (DIR from `conductor keys --curve`)",
    )  # fmt: skip


def _locale_options(p: argparse.ArgumentParser, recording_help: str) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--recording", type=Path, help=recording_help)
    g.add_argument(
        "--simulate", choices=STUDY_PRESETS,
        help="run the simulator live instead (every process the same locale and seed)",
    )  # fmt: skip
    p.add_argument(
        "--scene-seed", type=seed_value, default=100, help="--simulate: the traffic seed"
    )
    add_config(p, world_default=None)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=non_negative, help="stop after this long (default: a signal)")
    p.add_argument("--quiet", action="store_true", help="log only warnings and the summary")
    add_json(p)


def _keys(sub) -> None:
    p = sub.add_parser("keys", help="generate per-contributor keys (HMAC or Ed25519)")
    p.add_argument("--dir", type=Path, required=True, help="key folder")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--agents", help="agent ids, e.g. 0,1000-1099")
    g.add_argument("--recording", type=Path, help="every agent of a recording")
    p.add_argument("--overwrite", action="store_true", help="replace existing key files")
    p.add_argument(
        "--scheme",
        choices=SCHEMES,
        default="hmac-sha256",
        help="hmac-sha256: one shared secret per agent (the edge holds it too); ed25519: "
        "a key pair per agent, the edge holds only agent-<id>.pub",
    )
    p.add_argument("--curve", action="store_true", help="also the edge's CurveZMQ key pair")
    p.set_defaults(handler=keys)


def _serve(sub) -> None:
    p = sub.add_parser("serve", help="run the edge service (receive, fuse, publish at 10 Hz)")
    _locale_options(p, "the recorded locale (its map and world)")
    p.add_argument("--policy", choices=list(POLICIES), default="joint", help="controller policy")
    p.add_argument("--profile", default="paper-a10", help="cost profile (name or JSON file)")
    p.add_argument("--deadline", type=non_negative, default=130.0, help="D, ms (capped below)")
    p.add_argument(
        "--compute-cap-ms", type=non_negative, default=85.0,
        help="the most compute D_t may plan per cycle: a live edge must finish inside its "
        "100 ms period (the offline engine has no such limit)",
    )  # fmt: skip
    p.add_argument("--keys", type=Path, help="key folder (required unless --insecure)")
    p.add_argument("--insecure", action="store_true", help="accept unsigned messages")
    p.add_argument("--radio", choices=("on", "off"), default="on", help="emulate uplink delay/loss")
    p.add_argument(
        "--rsu-link", choices=("radio", "wired"), default="radio",
        help="the RSU's link to the edge: the uplink model (as offline) or a wire (no "
        "delay or loss)",
    )  # fmt: skip
    p.add_argument(
        "--cycle-offset-ms", type=non_negative, default=85.0,
        help="the cycle's phase: it closes this long after sensing (at the latest, with "
        "--cycle-start inputs)",
    )  # fmt: skip
    p.add_argument(
        "--cycle-start", choices=("phase", "inputs"), default="inputs",
        help="inputs: as soon as the RSU's frame and every CAV that sent features the tick "
        "before are in (the phase at the latest; the offline composer's assumption); "
        "phase: every cycle at its phase",
    )  # fmt: skip
    p.add_argument(
        "--pose-check", choices=("on", "off"), default="on",
        help="refuse to fuse a CAV whose map contradicts the RSU's under its claimed pose",
    )  # fmt: skip
    p.add_argument(
        "--gate", choices=("inline", "process"), default="inline",
        help="inline: the edge's receiving thread checks every frame; process: a child "
        "process binds the uplink, checks and hands the edge only what it passed",
    )  # fmt: skip
    p.add_argument(
        "--repeat-latest", choices=("on", "off"), default="on",
        help="a cycle without a new world model re-sends the latest one (counted as "
        "repeated): recipients hear the edge every cycle",
    )  # fmt: skip
    p.add_argument("--metrics-port", type=int, help="Prometheus metrics on 127.0.0.1:PORT")
    p.add_argument("--ready-file", type=Path, help="touch this file once serving")
    p.add_argument("--cycle-log", type=Path, help="per-tick CSV: published, skipped or missed")
    p.add_argument("--seed", type=seed_value, default=0, help="radio emulation seed")
    _endpoints(p)
    _common(p)
    add_threads(p)
    p.set_defaults(handler=serve)


def _contribute(sub) -> None:
    p = sub.add_parser("contribute", help="one RSU or CAV (or --all) uplinking at 10 Hz")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--agent", type=int, help="agent id")
    g.add_argument("--all", action="store_true", help="every agent of the locale, one process each")
    _locale_options(p, "recorded locale to replay")
    p.add_argument(
        "--threads", type=positive_int, default=1, help="--simulate: the encoder's torch threads"
    )
    p.add_argument("--keys", type=Path, help="key folder (omit: send unsigned)")
    p.add_argument("--epoch", type=float, default=0.0, help="wall time of scene frame 0")
    p.add_argument("--no-loop", action="store_true", help="stop at the end of the recording")
    p.add_argument(
        "--uplink-mode", choices=("selective", "full"), default="selective",
        help="selective: features only when the world model asks; full: always",
    )  # fmt: skip
    p.add_argument(
        "--feature-hold-ms", type=non_negative, default=0.0,
        help="selective: keep sending features this long after a world model last asked",
    )  # fmt: skip
    p.add_argument("--clock-offset", type=float, default=0.0, help="fault: clock ahead, s")
    p.add_argument("--rate-multiplier", type=positive_int, default=1, help="fault: flood ×N")
    p.add_argument("--duplicate", type=unit_interval, default=0.0, help="fault: P(duplicate)")
    p.add_argument("--reorder", type=unit_interval, default=0.0, help="fault: P(reorder)")
    p.add_argument(
        "--pose-offset", type=float, default=0.0,
        help="fault: claim a pose shifted this many metres along x (pose forgery)",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_value, default=0, help="backbone-time and fault seed")
    _endpoints(p)
    _common(p)
    p.set_defaults(handler=contribute)


def _listen(sub) -> None:
    p = sub.add_parser("listen", help="one recipient: AoI, compliance and gaps per update")
    p.add_argument(
        "--radio", choices=("on", "off"), default="on", help="emulate downlink delay/loss"
    )
    p.add_argument("--log", type=Path, help="per-update CSV")
    p.add_argument("--tracks-out", type=Path, help="per-update track ids and centres (.npz)")
    p.add_argument("--stall", action="store_true", help="fault: subscribe and never read")
    p.add_argument("--seed", type=seed_value, default=0)
    _endpoints(p)
    _common(p)
    p.set_defaults(handler=listen)


def _live(sub) -> None:
    p = sub.add_parser("live", help="start a whole locale: edge, listener, every contributor")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--recording", type=Path, help="recorded locale to replay")
    g.add_argument(
        "--simulate", choices=STUDY_PRESETS,
        help="every contributor runs the simulator and encodes its own sweeps (real compute: "
        "on a small machine keep --contributors low)",
    )  # fmt: skip
    p.add_argument("--scene-seed", type=seed_value, default=100, help="--simulate: traffic seed")
    add_world(p, default=None)
    p.add_argument("--contributors", type=positive_int, help="at most this many agents (RSU first)")
    p.add_argument("--policy", choices=list(POLICIES), default="joint")
    p.add_argument("--profile", default="paper-a10")
    p.add_argument("--uplink-mode", choices=("selective", "full"), default="selective")
    p.add_argument("--radio", choices=("on", "off"), default="on")
    p.add_argument("--cycle-start", choices=("phase", "inputs"), default="inputs",
                   help="the edge's cycle start (see serve)")  # fmt: skip
    p.add_argument("--key-scheme", choices=SCHEMES, default="hmac-sha256",
                   help="the contributors' keys (see keys --scheme)")  # fmt: skip
    p.add_argument("--gate", choices=("inline", "process"), default="inline",
                   help="where the edge checks frames (see serve --gate)")  # fmt: skip
    p.add_argument(
        "--others-nice", type=int, choices=range(20), default=19, metavar="0-19",
        help="start the CAV contributors and the recipient at this niceness, so that on "
        "one machine the edge and the RSU's contributor have the cores first (on a road "
        "they compute on board; 0: share the cores equally)",
    )  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("runs/live"), help="logs and summaries")
    p.add_argument("--seconds", type=non_negative, default=20.0, help="run time after start-up")
    add_json(p)
    p.set_defaults(handler=live)


# --------------------------------------------------------------------- handlers
def _agent_ids(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo or hi - lo > 100000:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            elif part:
                out.append(int(part))
        except ValueError:
            raise CliError(f"--agents: bad id or range {part!r}") from None
    if not out:
        raise CliError("--agents is empty")
    return out


def _recording_agents(recording: Path) -> list[int]:
    from conductor.sim.recording import Recording

    rec = Recording(recording)
    ids: set[int] = set()
    for k in range(len(rec)):
        ids.update(int(s.agent.agent_id) for s in rec.frame(k).agents)
    return sorted(ids)


def keys(args) -> int:
    from conductor.service.keys import generate

    agents = _agent_ids(args.agents) if args.agents else _recording_agents(args.recording)
    paths = generate(args.dir, agents, args.overwrite, args.scheme)
    console.print(f"wrote {len(paths)} {args.scheme} keys to {args.dir} (mode 0600)")
    if args.scheme == "ed25519":
        console.print("the edge needs only the agent-<id>.pub files (public keys, mode 0644)")
    if args.curve:
        from conductor.service.curve import write_server_keys

        secret, public = write_server_keys(args.dir, args.overwrite)
        console.print(f"wrote the edge's CURVE key pair: {secret} (secret), {public} (public)")
    return 0


def _stop(args):
    from conductor.service.ops import JsonLog, StopFlag, check_endpoint

    check_endpoint(args.uplink, args.allow_remote)
    check_endpoint(args.downlink, args.allow_remote)
    return StopFlag(args.seconds), JsonLog(args.command, level="quiet" if args.quiet else "info")


def ensure_store(recording: Path, on_progress=None) -> None:
    """Encode the recording's messages once (the contributors' own compute)."""
    from conductor.eval.edge_setup import shipped_perception
    from conductor.perception.model import weights_for
    from conductor.service import replay
    from conductor.sim.presets import world_of
    from conductor.sim.recording import Recording

    world = world_of(Recording(recording).config)
    if not replay.is_current(recording, weights_for(world)):
        console.print(f"encoding {recording} with the shipped {world} weights (once)")
        replay.encode_recording(
            recording, shipped_perception(world), weights_for(world), on_progress
        )


def serve(args) -> int:
    import numpy as np

    from conductor.control.cost_model import profile as load_profile
    from conductor.core.threads import set_compute_threads
    from conductor.eval.edge_setup import build_pipeline, shipped_models
    from conductor.service.edge_core import EdgeCore, ServiceConfig
    from conductor.service.envelope import GateConfig
    from conductor.service.keys import Keyring
    from conductor.service.server import EdgeServer, ServeConfig

    stop, log = _stop(args)
    if args.keys is None and not args.insecure:
        raise CliError("serve needs --keys DIR (or --insecure to accept unsigned messages)")
    # torch's and numpy's BLAS pools both (OpenBLAS's spinning helpers took ~0.7 of a
    # core from a 2-core edge at its default of one thread per core)
    set_compute_threads(args.threads)
    load_profile(args.profile)
    keyring = Keyring.from_folder(args.keys) if args.keys else None
    config, scene_seed = _locale(args)
    model, predictor = shipped_models(config, scene_seed)
    pipeline = build_pipeline(
        model, predictor, args.policy, args.seed, args.profile, args.deadline, "measured",
        controller=live_controller(args.policy, args.deadline, args.compute_cap_ms),
        pose_check=args.pose_check == "on",
    )  # fmt: skip
    cfg = ServiceConfig(
        cycle_offset_s=args.cycle_offset_ms / 1e3,
        cycle_start=args.cycle_start,
        radio=args.radio == "on",
        gate=GateConfig(require_signature=not args.insecure),
    )
    from conductor.network.aoi import AoIModel

    network = AoIModel(rsu_wired=args.rsu_link == "wired")
    core = EdgeCore(pipeline, keyring, np.random.default_rng(args.seed), cfg, network, time.time)
    serve_cfg = ServeConfig(
        args.uplink, args.downlink, args.metrics_port, ready_file=args.ready_file,
        cycle_log=args.cycle_log, curve=args.curve, gate=args.gate, keys=args.keys,
        repeat_latest=args.repeat_latest == "on",
    )  # fmt: skip
    server = EdgeServer(core, serve_cfg, log)
    summary = server.run(stop)
    _print("serve", summary, [
        ("published", "world models published"),
        ("repeated", "cycles that re-sent the latest (no new model)"),
        ("missed_ticks", "ticks missed (overrun)"),
        ("k_cav_mean", "K*_cav, mean"), ("active_contributors", "active contributors at stop"),
    ], [("cycle_ms", "edge cycle"), ("upstream_ms", "sense -> published (upstream)")],
       extra={"rejected": summary["rejected"], "skipped": summary["skipped"]})  # fmt: skip
    _write(args, "serve", summary)
    return 0


def _locale(args) -> tuple:
    """(SimConfig, traffic seed) of ``--recording`` or ``--simulate``."""
    if args.recording is not None:
        from conductor.sim.recording import Recording

        if args.config is not None or args.world is not None:
            raise CliError("--config and --world apply to --simulate (a recording has its own)")
        rec = Recording(args.recording)
        return rec.config, rec.seed
    from conductor.cli.simulate import apply_overrides
    from conductor.sim.presets import preset

    return apply_overrides(preset(args.simulate), args.config, _world(args)), args.scene_seed


def _world(args) -> str:
    """The simulated world: ``--world``, else the default."""
    return args.world if args.world is not None else DEFAULT_WORLD


def live_controller(policy: str, deadline_ms: float, cap_ms: float):
    """The policy's controller with D (and the network-adaptive D_t's range) capped at
    ``cap_ms``: compute planned past the cycle period would overrun every cycle."""
    from dataclasses import replace

    from conductor.control.deadline import DeadlineConfig
    from conductor.control.policy import policy as policy_of
    from conductor.eval.edge_setup import controller_config

    if cap_ms <= 0:
        raise CliError("--compute-cap-ms must be > 0")
    d = min(deadline_ms, cap_ms)
    cfg = controller_config(policy_of(policy), d)
    lo = min(DeadlineConfig().min_ms, d)
    return replace(cfg, deadline=DeadlineConfig(initial_ms=d, min_ms=lo, max_ms=cap_ms))


def contribute(args) -> int:
    from conductor.service import replay
    from conductor.service.contributor import Contributor, ContributorConfig
    from conductor.service.keys import key_path, load_key

    if args.all:
        return _contribute_all(args)
    stop, log = _stop(args)
    key = load_key(key_path(args.keys, args.agent)) if args.keys else None
    cfg = ContributorConfig(
        args.uplink, args.downlink, args.epoch, not args.no_loop,
        args.uplink_mode == "selective", clock_offset_s=args.clock_offset,
        rate_multiplier=args.rate_multiplier, duplicate=args.duplicate, reorder=args.reorder,
        seed=args.seed, curve=args.curve, feature_hold_s=args.feature_hold_ms / 1e3,
        pose_offset_m=args.pose_offset,
    )  # fmt: skip
    if args.recording is not None:
        meta = replay.read_meta(args.recording)
        agent = replay.AgentReplay.load(args.recording, args.agent)
        contributor = Contributor.replaying(agent, meta, key, cfg, log)
    else:
        contributor = Contributor(_sim_source(args), key, cfg, log)
    stop.start_clock()  # --seconds of sending, after loading the messages or the model
    summary = contributor.run(stop)
    _write(args, "contribute", summary)
    if not args.quiet:
        console.print(f"agent {args.agent}: sent {summary['sent']}, bytes {summary['bytes']}")
    return 0


def _sim_source(args):
    from conductor.core.threads import set_compute_threads
    from conductor.eval.edge_setup import shipped_perception
    from conductor.service.sim_source import SimSource
    from conductor.sim.presets import world_of
    from conductor.sim.simulator import LocaleSimulator

    if args.agent < 0:
        raise CliError(f"--agent must be >= 0, got {args.agent}")
    set_compute_threads(args.threads)
    config, seed = _locale(args)
    model = shipped_perception(world_of(config))
    return SimSource(LocaleSimulator(config, seed), args.agent, model, seed)


def _contribute_all(args) -> int:
    from conductor.service import replay
    from conductor.service.launcher import Locale, epoch_now, terminate_on_signal

    if args.recording is not None:
        ensure_store(args.recording)
        agents = list(replay.read_meta(args.recording).agents)
        source = ["--recording", str(args.recording)]
    else:
        # each process runs the simulator and encodes for real: on one small machine
        # a few contributors at most keep their 10 Hz
        from conductor.service.sim_source import simulated_agents

        config, seed = _locale(args)
        horizon = args.seconds if args.seconds is not None else 60.0
        agents = simulated_agents(config, seed, horizon)
        source = ["--simulate", args.simulate, "--scene-seed", str(args.scene_seed),
                  "--world", _world(args), "--threads", str(args.threads)]  # fmt: skip
        if args.config is not None:
            source += ["--config", str(args.config)]
        console.print(f"{len(agents)} agents cooperate in the first seconds: one process each")
    folder = (args.json.parent if args.json else Path("runs/contributors")) / "contributors"
    locale = Locale(folder, args.uplink, args.downlink)
    epoch = args.epoch or epoch_now()
    extra = [*source, "--epoch", repr(epoch), "--quiet", "--uplink-mode", args.uplink_mode,
             "--feature-hold-ms", repr(args.feature_hold_ms)]  # fmt: skip
    if args.keys:
        extra += ["--keys", str(args.keys)]
    if args.curve:
        extra += ["--curve", str(args.curve)]
    if args.seconds is not None:
        extra += ["--seconds", str(args.seconds)]
    for a in agents:
        locale.contribute(a, *extra).start()
    terminate_on_signal(locale)
    try:
        for c in locale.children:
            c.wait(args.seconds + 30 if args.seconds is not None else 1e9)
    except KeyboardInterrupt:
        locale.stop_all()
    sent = sum(sum((c.summary() or {}).get("sent", {}).values()) for c in locale.children)
    console.print(f"{len(locale.children)} contributors stopped; {sent} frames sent")
    _write(args, "contribute", {"contributors": len(locale.children), "sent": sent})
    return 0


def listen(args) -> int:
    from conductor.service.listener import ListenConfig, Listener

    stop, log = _stop(args)
    cfg = ListenConfig(
        args.downlink, args.radio == "on", stall=args.stall, seed=args.seed, log=args.log,
        tracks_out=args.tracks_out, curve=args.curve,
    )  # fmt: skip
    summary = Listener(cfg, log).run(stop)
    _print("listen", summary, [
        ("updates", "world models decoded"), ("compliance", "AoI <= bound, share"),
        ("k_cav_mean", "K*_cav, mean"), ("tracks_mean", "tracks, mean"),
    ], [("aoi_ms", "AoI sense -> decoded"), ("inter_update_ms", "between updates")],
       extra={"counts": summary["counts"]})  # fmt: skip
    _write(args, "listen", summary)
    return 0


def live_config(args):
    """The ``LiveConfig`` that ``conductor live`` runs with these arguments."""
    from conductor.service.live import LiveConfig

    return LiveConfig(
        args.recording, args.out, args.seconds, args.policy, args.profile, args.uplink_mode,
        args.radio, args.contributors, simulate=args.simulate, scene_seed=args.scene_seed,
        world=_world(args), cycle_start=args.cycle_start, others_nice=args.others_nice,
        key_scheme=args.key_scheme, gate=args.gate,
    )  # fmt: skip


def live(args) -> int:
    from conductor.service.live import run_live

    summary = run_live(live_config(args), ensure_store, on_phase=lambda m: console.print(m))
    listener = summary.get("listener") or {}
    edge = summary.get("edge") or {}
    rows = [
        ["contributors", str(summary["contributors"])],
        ["world models published", str(edge.get("published", "-"))],
        ["ticks missed", str(edge.get("missed_ticks", "-"))],
        ["AoI p50 / p95 ms (sense -> decoded)",
         f"{listener.get('aoi_ms', {}).get('p50', math.nan):.0f} / "
         f"{listener.get('aoi_ms', {}).get('p95', math.nan):.0f}"],
        ["AoI <= 300 ms", f"{listener.get('compliance', math.nan):.3f}"],
        ["K*_cav mean", f"{edge.get('k_cav_mean', math.nan):.2f}"],
        ["uplink bytes per 100 ms", f"{summary.get('uplink_bytes_per_cycle', math.nan):.0f}"],
    ]  # fmt: skip
    where = args.recording or f"--simulate {args.simulate} (seed {args.scene_seed})"
    console.print(figure_table(f"live {where} ({args.seconds:g} s)", ["", "value"], rows))
    console.print(f"logs and summaries: {args.out}")
    _write(args, "live", summary)
    return 0


# --------------------------------------------------------------------- output
def _print(title, summary, scalars, dists, extra=None) -> None:
    rows = [[label, _fmt(summary.get(key))] for key, label in scalars]
    for key, label in dists:
        d = summary.get(key) or {}
        spread = " / ".join(_fmt(d.get(q)) for q in ("p50", "p95", "max"))
        rows.append([f"{label}, p50 / p95 / max ms", spread])
    for name, counts in (extra or {}).items():
        rows.append([name, json.dumps(counts, sort_keys=True) if counts else "none"])
    console.print(figure_table(title, ["", "value"], rows))


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.3g}" if abs(v) < 10 else f"{v:.0f}"
    return str(v)


def _write(args, command: str, summary: dict) -> None:
    if args.json:
        from conductor.service.ops import jsonable

        write_json(args.json, {"command": command, **jsonable(summary)})
