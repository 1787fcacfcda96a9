"""One whole service run as processes: ``conductor live`` and the service benchmark.

Starts the edge (waits until it serves), the recipients, then one process per
contributor on one shared epoch; runs for ``seconds``; injects the configured faults
(kill and restart a share of the CAV contributors, a contributor whose clock runs
ahead, recipients that never read, a message flood, duplicated and reordered frames);
stops everything with SIGTERM and gathers every process's JSON summary.
"""

from __future__ import annotations

import math
import shutil
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from conductor.core.errors import ConfigError
from conductor.service import replay
from conductor.service.keys import SCHEMES, generate
from conductor.service.launcher import Child, Locale, epoch_now, wait_for
from conductor.sim.ids import RSU_AGENT_ID
from conductor.sim.presets import DEFAULT_WORLD


@dataclass(frozen=True)
class LiveConfig:
    recording: Path | None  # the recorded locale to replay, or None with ``simulate``
    out: Path
    seconds: float = 20.0
    policy: str = "joint"
    profile: str = "paper-a10"
    uplink_mode: str = "selective"
    radio: str = "on"
    contributors: int | None = None  # at most this many agents, the RSU first
    threads: int = 1  # the edge's torch threads: one core stays for the receiver and the rest
    startup_timeout_s: float = 180.0
    kill_fraction: float = 0.0  # of the CAV contributors, SIGKILLed at kill_at_s ...
    kill_at_s: float = 0.0
    restart_after_s: float = 0.0  # ... and restarted this much later (0: never)
    skewed: int = 0  # contributors whose clock runs skew_s ahead
    skew_s: float = 2.0
    stalled_listeners: int = 0
    flood_multiplier: int = 1  # every contributor sends each tick this many times
    duplicate: float = 0.0
    reorder: float = 0.0
    metrics_port: int | None = None
    keep_tracks: bool = False  # the listener writes its tracks (listener-tracks.npz)
    spare_keys: tuple[int, ...] = ()  # keys issued to agents no contributor runs as
    warmup_s: float = 20.0  # after the contributors start, before ``seconds`` count
    # added niceness of the CAV contributors and the recipients: on a road they compute
    # on board, so on one machine the edge (and the RSU's contributor, its anchor) has
    # the cores first (docs/benchmarks.md, "Service": 1.62x -> 1.19x the composer's AoI
    # p95 on the report recording); 0 shares the cores equally
    others_nice: int = 19
    # A restarted contributor's start-up (imports, loading its messages) is its own
    # vehicle's compute; on this shared CPU it runs at the lowest priority so that it
    # does not take the edge's cycles (at 0, 7 restarts cost the edge 4-15 ticks).
    restart_nice: int = 19
    # run the simulator live in every contributor instead of replaying (a study preset)
    simulate: str | None = None
    scene_seed: int = 100
    world: str = DEFAULT_WORLD
    feature_hold_s: float = 0.0  # the CAVs' selective-uplink hold (contributor config)
    cycle_start: str = "inputs"  # the edge's (serve --cycle-start)
    rsu_link: str = "radio"  # the edge's (serve --rsu-link)
    forgers: int = 0  # CAV contributors (the most present first) that forge their pose ...
    forge_offset_m: float = 6.0  # ... claiming to be this far east of where they are
    pose_check: str = "on"  # the edge's (serve --pose-check)
    key_scheme: str = "hmac-sha256"  # the contributors' keys (conductor keys --scheme)
    gate: str = "inline"  # the edge's (serve --gate)

    def __post_init__(self) -> None:
        if (self.recording is None) == (self.simulate is None):
            raise ConfigError("a live run replays a recording or simulates, one of the two")
        if not (self.seconds > 0 and math.isfinite(self.seconds)):
            raise ConfigError("a live run needs a finite positive duration")
        if not 0.0 <= self.kill_fraction <= 1.0:
            raise ConfigError("kill_fraction must lie in [0, 1]")
        if self.gate not in ("inline", "process"):
            raise ConfigError(f"gate must be inline or process, not {self.gate!r}")
        if self.pose_check not in ("on", "off"):
            raise ConfigError("pose_check must be 'on' or 'off'")
        if self.key_scheme not in SCHEMES:
            raise ConfigError(f"key_scheme must be one of {', '.join(SCHEMES)}")
        if not (math.isfinite(self.forge_offset_m) and self.forgers >= 0):
            raise ConfigError("forgers must be ≥ 0 and forge_offset_m finite")


def choose_agents(recording: Path, limit: int | None) -> list[int]:
    """The RSU, then the CAVs present in the most frames (ties: lower id)."""
    meta = replay.read_meta(recording)
    present = {a: len(replay.AgentReplay.load(recording, a).frames) for a in meta.agents}
    rsu = [a for a in meta.agents if a == RSU_AGENT_ID]
    cavs = sorted((a for a in meta.agents if a != RSU_AGENT_ID), key=lambda a: (-present[a], a))
    agents = rsu + cavs
    return agents[:limit] if limit else agents


def _locale_args(cfg: LiveConfig) -> list[str]:
    if cfg.recording is not None:
        return ["--recording", str(cfg.recording)]
    return ["--simulate", str(cfg.simulate), "--scene-seed", str(cfg.scene_seed),
            "--world", cfg.world]  # fmt: skip


def _agents(cfg: LiveConfig) -> list[int]:
    if cfg.recording is not None:
        return choose_agents(cfg.recording, cfg.contributors)
    from conductor.service.sim_source import simulated_agents
    from conductor.sim.presets import in_world, preset

    config = in_world(preset(str(cfg.simulate)), cfg.world)
    return simulated_agents(config, cfg.scene_seed, cfg.warmup_s + cfg.seconds, cfg.contributors)


def edge_periods(edge_summary: dict) -> int:
    """The 100 ms periods the edge's cycle loop ran: published, skipped and missed ticks.
    Uplink bytes are sent every period whether or not the edge kept up, so they are
    counted per period, not per published cycle (an overrun would inflate that)."""
    skipped = edge_summary.get("skipped") or {}
    return int(
        (edge_summary.get("published") or 0)
        + sum(skipped.values())
        + (edge_summary.get("missed_ticks") or 0)
    )


def run_live(cfg: LiveConfig, ensure_store=None, on_phase=None, while_running=None) -> dict:
    """The run's summaries. ``while_running(locale, keys, agents)`` runs in a thread once
    every contributor is started (the benchmark's attacker); it must end by itself."""
    say = on_phase or (lambda _msg: None)
    if ensure_store is not None and cfg.recording is not None:
        ensure_store(cfg.recording)
    agents = _agents(cfg)
    if shutil.os.path.exists(cfg.out):  # type: ignore[attr-defined]
        shutil.rmtree(cfg.out)
    keys = cfg.out / "keys"
    issued = agents + [a for a in cfg.spare_keys if a not in agents]
    generate(keys, issued, scheme=cfg.key_scheme)  # type: ignore[arg-type]
    locale = Locale(cfg.out)
    ready = cfg.out / "edge.ready"
    edge_args = [
        *_locale_args(cfg), "--policy", cfg.policy, "--profile", cfg.profile,
        "--keys", str(keys), "--ready-file", str(ready), "--radio", cfg.radio, "--quiet",
        "--threads", str(cfg.threads), "--cycle-log", str(cfg.out / "edge-cycles.csv"),
        "--cycle-start", cfg.cycle_start, "--rsu-link", cfg.rsu_link,
        "--pose-check", cfg.pose_check, "--gate", cfg.gate,
    ]  # fmt: skip
    if cfg.metrics_port is not None:
        edge_args += ["--metrics-port", str(cfg.metrics_port)]
    edge = locale.serve(*edge_args)
    edge.start()
    say("waiting for the edge to load its models")
    wait_for(ready, "the edge", cfg.startup_timeout_s, edge)
    listen_args = ["--radio", cfg.radio, "--quiet", "--log", str(cfg.out / "listener.csv")]
    if cfg.keep_tracks:
        listen_args += ["--tracks-out", str(cfg.out / "listener-tracks.npz")]
    listener = locale.listen("listener", *listen_args, nice=cfg.others_nice)
    listener.start()
    for i in range(cfg.stalled_listeners):
        locale.listen(f"stalled-{i}", "--stall", "--quiet", nice=cfg.others_nice).start()
    epoch = epoch_now()
    common = [*_locale_args(cfg), "--keys", str(keys), "--epoch", repr(epoch),
              "--uplink-mode", cfg.uplink_mode, "--quiet",
              "--feature-hold-ms", repr(cfg.feature_hold_s * 1e3)]  # fmt: skip
    cavs = [a for a in agents if a != RSU_AGENT_ID]
    skewed = set(cavs[-cfg.skewed :]) if cfg.skewed else set()
    forgers = set(cavs[: cfg.forgers]) if cfg.forgers else set()
    contributors: dict[int, Child] = {}
    for a in agents:
        extra = list(common)
        if a in skewed:
            extra += ["--clock-offset", str(cfg.skew_s)]
        if a in forgers:
            extra += ["--pose-offset", repr(cfg.forge_offset_m)]
        if cfg.flood_multiplier > 1:
            extra += ["--rate-multiplier", str(cfg.flood_multiplier)]
        # the CAVs' radio duplicates and reorders; the RSU's is the anchor
        if cfg.duplicate and a != RSU_AGENT_ID:
            extra += ["--duplicate", str(cfg.duplicate), "--seed", str(a)]
        if cfg.reorder and a != RSU_AGENT_ID:
            extra += ["--reorder", str(cfg.reorder), "--seed", str(a)]
        contributors[a] = locale.contribute(
            a, *extra, nice=0 if a == RSU_AGENT_ID else cfg.others_nice
        )
        contributors[a].start()
    say(f"{len(agents)} contributors started; {cfg.warmup_s:g} s of warm-up")
    time.sleep(cfg.warmup_s)
    measure_from = time.time()
    victims = cavs[: int(round(cfg.kill_fraction * len(cavs)))] if cfg.kill_fraction else []
    helper = None
    if while_running is not None:
        helper = threading.Thread(target=while_running, args=(locale, keys, agents), daemon=True)
        helper.start()
    t0 = time.monotonic()
    killed = restarted = False
    kill_wall = math.nan
    try:
        while (elapsed := time.monotonic() - t0) < cfg.seconds:
            if victims and not killed and elapsed >= cfg.kill_at_s:
                for a in victims:
                    contributors[a].kill()
                killed, kill_wall = True, time.time()
                say(f"killed {len(victims)} contributors")
            if (
                killed and not restarted and cfg.restart_after_s > 0
                and elapsed >= cfg.kill_at_s + cfg.restart_after_s
            ):  # fmt: skip
                for a in victims:
                    contributors[a] = locale.contribute(
                        a, *common, name=f"agent-{a}-restart", nice=cfg.restart_nice
                    )
                    contributors[a].start()
                restarted = True
                say(f"restarted {len(victims)} contributors")
            if not edge.alive:
                break
            time.sleep(0.1)
    finally:
        measure_to = time.time()
        if helper is not None:
            helper.join(timeout=60)
        for c in contributors.values():
            c.stop()
        time.sleep(0.5)
        locale.stop_all()
    edge_summary = edge.summary()
    listener_summary = listener.summary()
    sent = [c.summary() for c in locale.children if c.name.startswith("agent-")]
    periods = edge_periods(edge_summary or {})
    bytes_in = (edge_summary or {}).get("bytes_in") or {}
    return {
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
        "contributors": len(agents),
        "agents": agents,
        "epoch": epoch,
        "measure_from": measure_from,
        "measure_to": measure_to,
        "kill_wall_time": kill_wall,
        "victims": victims,
        "skewed": sorted(skewed),
        "forgers": sorted(forgers),
        "edge_alive_at_end": edge_summary is not None,
        "edge": edge_summary,
        "listener": listener_summary,
        "stalled": [c.summary() for c in locale.children if c.name.startswith("stalled-")],
        "contributor_summaries": [s for s in sent if s],
        "uplink_bytes_per_cycle": sum(bytes_in.values()) / periods if periods else math.nan,
        "uplink_bytes_by_type_per_cycle": {k: v / periods for k, v in bytes_in.items()}
        if periods
        else {},
    }
