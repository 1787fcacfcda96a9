"""How big an experiment run is: frames per locale, sweep locales, repeats.

``QUICK`` fits ``conductor reproduce --quick`` in about 14 minutes on a 2-core CPU;
``FULL`` (58 minutes from scratch, 40 with cached encodings) follows the paper's
protocol more closely (50 steady-state updates per locale-a configuration after a
5-frame tracker warm-up, 32 sweep locales). The
selector figure samples locale-b as many short seeds, because a seed's frames share
one parking layout (``decisions/2026-12-12-selector-sampling.md``). Tests build a
tiny size with explicit small configurations.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from conductor.closedloop.methods import CLOSED_LOOP_ENCODER_DTYPE, CLOSED_LOOP_WORLD, METHODS
from conductor.closedloop.planner import DEFAULT_PLANNER, PLANNERS
from conductor.core.errors import ConfigError
from conductor.eval.experiments.cells import Scenario
from conductor.sim.config import SimConfig
from conductor.sim.presets import DEFAULT_WORLD


@dataclass(frozen=True)
class Size:
    name: str
    frames_a: int  # locale-a: deadline cliff, ablation, prediction by source, AoI at N≈24
    frames_b: int  # locale-b: selector quality, per traffic seed
    sweep_locales: int  # density sweep: compliance, AoI vs N, selection beyond one locale
    sweep_frames: int
    random_repeats: int  # independent draws of the random selector
    selector_seeds: int = 1  # locale-b traffic seeds pooled in the selector figure
    # First of them: a block no selector was developed on (dev seeds 103, 105-110).
    selector_seed: int = 200
    warmup: int = 5  # first updates of every cell left out (tracker warm-up)
    seed: int = 100  # held-out seeds: the models never trained on them
    cliff_k: tuple[int, ...] = (0, 2, 4, 8, 12, 16, 20)
    selector_k: tuple[int, ...] = (0, 1, 2, 4, 8)
    ablation_k: int = 4
    beyond_k: tuple[int, ...] = (2, 4)
    controller_frames: int = 60  # the controller studies (issue #20): frames per scenario
    controller_sweep: int = 1  # sweep locales in the hindsight comparison
    slowdown_at: int = 20  # the co-tenant study: the update the 1.5x slowdown starts at
    world: str = DEFAULT_WORLD  # the simulated world of the study locales and the sweep
    # the open loop's contributors uplink their own boxes and its edge refines the fused
    # boxes by them, by this rule (WorldFusion.set_box_refine; "off": the paper's boxes)
    box_refine: str = "on"
    # the closed loop (issue #21): report seeds from closedloop_seed (dev seeds: 0-9)
    closedloop_seed: int = 100
    closedloop_seeds: int = 10
    closedloop_geometries: tuple[str, ...] = ("ltap", "scp", "overtake")
    closedloop_cells: tuple[tuple[str, int], ...] = (
        ("clear", 4),
        ("occluded", 4),
        ("clear", 12),
        ("occluded", 12),
    )
    closedloop_methods: tuple[str, ...] = (
        "late", "late-paper", "late-wbf", "static", "joint", "joint-paper", "cmp",
    )  # fmt: skip
    # the contributors' backbone arithmetic in the closed loop (PerceptionConfig.encoder_dtype)
    closedloop_encoder_dtype: str = CLOSED_LOOP_ENCODER_DTYPE
    closedloop_world: str = CLOSED_LOOP_WORLD  # the closed loop's world (scenarios.build)
    closedloop_lattice: bool = False  # contributors on the locale's lattice
    closedloop_box_refine: str = "on"  # the edge methods refine boxes by the contributors'
    # the method matrix's planner (closedloop.planner.PLANNERS); the Oracle sweeps name theirs
    closedloop_planner: str = DEFAULT_PLANNER
    oracle_seeds: int = 10
    oracle_delays_ms: tuple[int, ...] = tuple(range(0, 3001, 250))
    # the same sweep with the authors' planner reading forecasts as present (``authors-stale``)
    oracle_stale_delays_ms: tuple[int, ...] = tuple(range(0, 1501, 100))
    # Tests replace the locales with tiny hand-built ones.
    config_a: SimConfig | None = None
    config_b: SimConfig | None = None
    sweep_config: SimConfig | None = None

    def __post_init__(self) -> None:
        """Reject a closed-loop choice no run could make, before any run starts (the
        CLI restricts these; a size built in code could name anything)."""
        from conductor.closedloop.scenarios import SCENARIOS
        from conductor.perception.box_refine import BOX_REFINES
        from conductor.perception.model import ENCODER_DTYPES
        from conductor.sim.presets import WORLDS

        def known(what: str, values: tuple[str, ...], allowed) -> None:
            bad = [v for v in values if v not in allowed]
            if bad:
                raise ConfigError(
                    f"Size {self.name!r}: unknown {what} {', '.join(map(repr, bad))} "
                    f"(known: {', '.join(sorted(allowed))})"
                )

        known("closed-loop geometry", self.closedloop_geometries, SCENARIOS)
        known("closed-loop method", self.closedloop_methods, METHODS)
        known("planner", (self.closedloop_planner,), PLANNERS)
        known("encoder dtype", (self.closedloop_encoder_dtype,), (*ENCODER_DTYPES, "auto"))
        known("world", (self.world, self.closedloop_world), WORLDS)
        known("box refinement", (self.box_refine, self.closedloop_box_refine), BOX_REFINES)
        known("visibility", tuple(v for v, _ in self.closedloop_cells), ("clear", "occluded"))
        if any(load < 0 for _, load in self.closedloop_cells):
            raise ConfigError(f"Size {self.name!r}: a closed-loop load must be >= 0")
        if self.closedloop_seeds < 0 or self.oracle_seeds < 0:
            raise ConfigError(f"Size {self.name!r}: seed counts must be >= 0")

    def locale_a(self) -> Scenario:
        return Scenario(
            "locale-a", self.seed, self.frames_a, self.config_a, self.world, self.box_refine
        )

    def locale_b(self) -> list[Scenario]:
        """Locale-b at ``selector_seeds`` consecutive held-out traffic seeds from
        ``selector_seed`` (each seed parks and routes a different set of vehicles
        behind the same buildings)."""
        return [
            Scenario(
                "locale-b",
                self.selector_seed + i,
                self.frames_b,
                self.config_b,
                self.world,
                self.box_refine,
            )
            for i in range(self.selector_seeds)
        ]

    def controller_scenarios(self) -> list[Scenario]:
        """Locale-a, locale-b and ``controller_sweep`` sweep locales, each
        ``controller_frames`` long (the controller studies)."""
        f = self.controller_frames
        out = [replace(self.locale_a(), frames=f)]
        if self.config_a is not None:  # tests: the tiny locale alone
            return out
        out.append(Scenario("locale-b", self.seed, f, None, self.world, self.box_refine))
        out += [
            Scenario(f"sweep-{i}", self.seed, f, world=self.world, box_refine=self.box_refine)
            for i in range(self.controller_sweep)
        ]
        return out

    def sweep(self) -> list[Scenario]:
        if self.sweep_config is not None:
            return [
                Scenario(
                    f"tiny-sweep-{i}",
                    self.seed + i,
                    self.sweep_frames,
                    self.sweep_config,
                    box_refine=self.box_refine,
                )
                for i in range(self.sweep_locales)
            ]
        return [
            Scenario(
                f"sweep-{i}",
                self.seed,
                self.sweep_frames,
                world=self.world,
                box_refine=self.box_refine,
            )
            for i in range(self.sweep_locales)
        ]


QUICK = Size(
    "quick",
    frames_a=20,
    frames_b=10,
    sweep_locales=16,
    sweep_frames=8,
    random_repeats=2,
    selector_seeds=10,
    controller_frames=60,
    controller_sweep=1,
    slowdown_at=20,
    closedloop_seeds=2,
    closedloop_geometries=("ltap",),
    closedloop_cells=(("clear", 4), ("occluded", 12)),
    closedloop_methods=("late", "static", "joint"),
    oracle_seeds=4,
    oracle_delays_ms=tuple(range(0, 3001, 500)),
    # past 1200 ms: on report seeds 100-103 LTAP/OD's stale success is still 0.5 at 1200
    oracle_stale_delays_ms=tuple(range(0, 2001, 250)),
)
FULL = Size(
    "full",
    frames_a=55,
    frames_b=15,
    sweep_locales=32,
    sweep_frames=25,
    random_repeats=3,
    selector_seeds=20,
    controller_frames=200,
    controller_sweep=3,
    slowdown_at=50,
)
SIZES = {"quick": QUICK, "full": FULL}
