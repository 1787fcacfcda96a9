"""Fixed-time signal plans whose phases never give green to conflicting movements.

4-way junctions get protected lefts: (N/S through + right), (N/S left),
(E/W through + right), (E/W left); or, with ``protected_left = false``, a two-phase
plan (N/S, E/W) where lefts only go permissively. T junctions: (through road straight),
(through road left), (stem). Each phase is then widened with every movement
that conflicts with none already in it (typically right turns). Left turns are
also *permissive* during the through phase of their approach: they may enter
through gaps in the opposing traffic (the traffic model checks the gap). Every
phase ends with yellow then all-red.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from conductor.sim.config import TrafficConfig
from conductor.sim.locale_map import LocaleMap


class Light(IntEnum):
    GREEN = 0
    YELLOW = 1
    RED = 2
    PERMISSIVE = 3  # left turn may go through gaps in opposing traffic (yield)


@dataclass(frozen=True)
class Phase:
    """Movements with right of way, and left turns that may yield through gaps."""

    movements: frozenset[int]
    green_s: float
    permissive: frozenset[int] = frozenset()


@dataclass(frozen=True)
class SignalPlan:
    """A cycle of phases; ``state(t)`` gives every movement's light at time ``t``."""

    phases: tuple[Phase, ...]
    yellow_s: float
    all_red_s: float
    n_movements: int
    offset_s: float = 0.0  # the plan's time at t = 0 (where in its cycle a run starts)

    @property
    def cycle_s(self) -> float:
        return sum(p.green_s + self.yellow_s + self.all_red_s for p in self.phases)

    def phase_at(self, t: float) -> tuple[int, Light]:
        """Active phase index and whether it shows green, yellow or all-red."""
        tau = (t + self.offset_s) % self.cycle_s
        for i, phase in enumerate(self.phases):
            if tau < phase.green_s:
                return i, Light.GREEN
            tau -= phase.green_s
            if tau < self.yellow_s:
                return i, Light.YELLOW
            tau -= self.yellow_s
            if tau < self.all_red_s:
                return i, Light.RED
            tau -= self.all_red_s
        return len(self.phases) - 1, Light.RED  # float round-off at the cycle's end

    def state(self, t: float) -> np.ndarray:
        """(n_movements,) int8 :class:`Light` per movement."""
        idx, light = self.phase_at(t)
        out = np.full(self.n_movements, Light.RED, dtype=np.int8)
        if light != Light.RED:
            out[list(self.phases[idx].movements)] = light
        if self.phases[idx].permissive:  # through yellow and clearance too ("sneakers")
            out[list(self.phases[idx].permissive)] = Light.PERMISSIVE
        return out


def _base_groups(locale: LocaleMap, protected_left: bool) -> list[tuple[set[int], set[str], float]]:
    if len(locale.arms) == 4:
        ns = {i for i, c in enumerate(locale.arm_ids) if c in (1, 3)}
        ew = {i for i, c in enumerate(locale.arm_ids) if c in (0, 2)}
        if not protected_left:  # two-phase plan, lefts only permissive
            return [(ns, {"straight", "right"}, 0.0), (ew, {"straight", "right"}, 0.0)]
        return [
            (ns, {"straight", "right"}, 0.0),
            (ns, {"left"}, 1.0),
            (ew, {"straight", "right"}, 0.0),
            (ew, {"left"}, 1.0),
        ]
    through = {i for i, c in enumerate(locale.arm_ids) if c in (0, 2)}
    stem = {i for i, c in enumerate(locale.arm_ids) if c == 3}
    return [
        (through, {"straight"}, 0.0),
        (through, {"left"}, 1.0),
        (stem, {"left", "right"}, 0.0),
    ]


def build_signal_plan(locale: LocaleMap, traffic: TrafficConfig) -> SignalPlan:
    conflicts = locale.conflicts
    phases: list[tuple[set[int], float]] = []
    for arms, turns, is_left in _base_groups(locale, traffic.protected_left):
        group = [m.id for m in locale.movements if m.approach_arm in arms and m.turn in turns]
        # Greedy split into conflict-free subsets (one subset for regular geometry).
        subsets: list[set[int]] = []
        for m in group:
            for sub in subsets:
                if not any(conflicts[m, o] for o in sub):
                    sub.add(m)
                    break
            else:
                subsets.append({m})
        green = traffic.left_green_s if is_left else traffic.green_s
        phases.extend((sub, green) for sub in subsets)
    for sub, _ in phases:
        for mv in locale.movements:
            if mv.id not in sub and not any(conflicts[mv.id, o] for o in sub):
                sub.add(mv.id)
    # Left turns yield during the through phase of their own approach.
    permissive: list[frozenset[int]] = []
    for sub, _ in phases:
        green_arms = {
            locale.movements[m].approach_arm for m in sub if locale.movements[m].turn == "straight"
        }
        permissive.append(
            frozenset(
                mv.id
                for mv in locale.movements
                if traffic.permissive_left
                and mv.turn == "left"
                and mv.id not in sub
                and mv.approach_arm in green_arms
            )
        )
    covered = set().union(*(s for s, _ in phases), *permissive)
    for mv in locale.movements:
        if mv.id not in covered:
            phases.append(({mv.id}, traffic.left_green_s))
            permissive.append(frozenset())
    return SignalPlan(
        phases=tuple(
            Phase(frozenset(s), g, p) for (s, g), p in zip(phases, permissive, strict=True)
        ),
        yellow_s=traffic.yellow_s,
        all_red_s=traffic.all_red_s,
        n_movements=len(locale.movements),
        offset_s=traffic.signal_offset_s,
    )
