"""What the ego expects of vehicles facing a red light: that they stop if they still can.

An ego turning left on its protected arrow while cross traffic approaches its red at
speed must assume that traffic will stop; otherwise it would brake for every car it
sees coming (a planner's traffic-rule layer does this; the ego knows the signal
phases from the RSU's SPaT broadcast, SAE J2735). What it cannot assume is the
impossible: a vehicle whose stop at its line would take more than ``decel`` m/s² is
no longer expected to stop, and from then on it is checked on its forecast as it
is. This is what makes the age of the world model matter to a crossing threat that
runs its red: the ego learns that the threat will not stop only from a world model
made after the threat passed the point where it could have, so every millisecond of
age comes out of the ego's braking reserve (the paper's derivation of Z, §3 and
§5.10.1).

``decel`` = 4 m/s² by default: the traffic model's own drivers stop at a yellow light
when they can at that deceleration (``TrafficConfig.max_decel_to_stop``), so the ego
expects of the other drivers what they do; field studies of drivers stopping at the
onset of yellow measure mean decelerations near 3 m/s² with upper percentiles of
4–5 m/s² (ITE's yellow-interval formula uses 3.05 m/s²).

A vehicle is checked against a light when, at its forecast's origin, its centre lies
on an approach lane's centre line (within half a lane), upstream of the stop line,
and it heads along the lane. Its speed is its track's (the forecast's first step where
it has none): a forecast the edge reused from an earlier update is anchored to the
times, not to the track's new position, so its first waypoint may lag the track by up
to the cache's divergence radius (1.3 m at 13 m/s), and the step from the track to it
read a red-runner at 13 m/s as a car at 2.7–10 m/s that could still stop (LTAP/OD,
occluded, load 12, Joint, seed 102: held at its line for 0.6 s, then an emergency stop
in its path). Each forecast mode that would take a movement showing
red or yellow (the connector nearest to where the mode crosses into the junction) is
then held at the stop line from the first sample where the front would pass it; a
mode into a green movement (a right turn beside a red through) is left as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from conductor.closedloop.planner import Obstacle
from conductor.core.errors import ConfigError
from conductor.sim.locale_map import LocaleMap
from conductor.sim.signals import Light, SignalPlan

LANE_HALF_WIDTH_M = 1.75
ALIGNED_COS = 0.85  # |heading − lane direction| < ≈ 32°
REACH_M = 120.0  # how far upstream of its line a vehicle is still checked


@dataclass(frozen=True)
class StopLine:
    """An approach lane's stop line: where its centre line meets it, the driving
    direction there, and the movements that leave from the lane with their connectors'
    centre lines through the junction."""

    point: np.ndarray  # (2,)
    direction: np.ndarray  # (2,) unit
    movements: tuple[int, ...]
    connectors: tuple[np.ndarray, ...]  # (P, 2) each

    def movement_of(self, mode: np.ndarray, half_length: float) -> int | None:
        """The movement a (T, 2) forecast mode takes: the connector nearest to its centre
        where its front is ``PAST_LINE_M`` past the line (or its last sample past the
        line); None where the mode never passes the line."""
        along = (mode - self.point) @ self.direction + half_length
        over = np.flatnonzero(along > 0.0)
        if not over.size:
            return None
        deep = np.flatnonzero(along > PAST_LINE_M)
        xy = mode[deep[0] if deep.size else over[-1]]
        gaps = [float(np.hypot(*(c - xy).T).min()) for c in self.connectors]
        return self.movements[int(np.argmin(gaps))]


PAST_LINE_M = 4.0  # how far past its line a mode is read to tell which movement it takes


class SignalExpectation:
    """Holds the forecasts of vehicles expected to stop at their red light."""

    def __init__(
        self,
        locale: LocaleMap,
        signals: SignalPlan,
        decel: float = 4.0,
        runners: bool = False,
    ) -> None:
        if not decel > 0:
            raise ConfigError("the expected stopping deceleration must be positive")
        self.signals = signals
        self.decel = float(decel)
        # the mirror of the rule: a vehicle that can no longer stop for its red is also
        # checked running it (``running_mode``), not only on forecasts that still stop
        self.runners = bool(runners)
        self.stop_lines = stop_lines(locale)

    def apply(self, obstacles: list[Obstacle], t_now: float) -> list[Obstacle]:
        """``obstacles`` with the forecast modes of those expected to stop held at their
        line: each mode that would take a movement showing red or yellow now."""
        lights = self.signals.state(t_now)
        if not any(light in (Light.RED, Light.YELLOW) for light in lights):
            return obstacles
        return [self._expect(ob, lights) for ob in obstacles]

    def _expect(self, ob: Obstacle, lights: np.ndarray) -> Obstacle:
        path = ob.modes[0]
        p0 = path[0]
        if ob.velocity is not None:
            v = ob.velocity
        else:
            v = (path[1] - p0) / ob.dt if len(path) > 1 else np.zeros(2)
        speed = float(np.hypot(*v))
        heading = v / speed if speed > 0.1 else np.array([np.cos(ob.yaw), np.sin(ob.yaw)])
        half = ob.size[0] / 2.0
        for line in self.stop_lines:
            rel = p0 - line.point
            along = float(rel @ line.direction)
            lateral = abs(float(rel[0] * line.direction[1] - rel[1] * line.direction[0]))
            if not (-REACH_M < along and lateral < LANE_HALF_WIDTH_M):
                continue
            if float(heading @ line.direction) < ALIGNED_COS:
                continue
            to_line = -along - half  # front bumper to the stop line
            if to_line <= 0.0:
                return ob  # already over its line: it is in the junction
            if speed**2 / (2.0 * to_line) > self.decel:
                # it can no longer stop: checked as forecast, and with ``runners`` also
                # going on at its speed where its lane shows red or yellow
                if self.runners and any(
                    lights[m] in (Light.RED, Light.YELLOW) for m in line.movements
                ):
                    return running_mode(ob, v)
                return ob
            red = [
                k
                for k, mode in enumerate(ob.modes)
                if (m := line.movement_of(mode, half)) is not None
                and lights[m] in (Light.RED, Light.YELLOW)
            ]
            if not red:
                return ob
            modes = ob.modes.copy()
            modes[red] = hold_at_line(ob.modes[red], line, half)
            return replace(ob, modes=modes)
        return ob


def running_mode(ob: Obstacle, velocity: np.ndarray) -> Obstacle:
    """``ob`` with a constant-velocity path from its position at ``velocity`` as its
    second mode (the planner checks the top two): the vehicle keeps going where its
    forecast may still have it stopping (a learned predictor's prior that cars stop at
    red; LTAP/OD, realistic world, dev seed 5: the forecast moved a 13.6 m/s red-runner
    5–6 m a second, decisions/2026-12-24-closed-loop-world.md)."""
    steps = np.arange(ob.modes.shape[1], dtype=np.float64)[:, None] * ob.dt
    cv = ob.modes[0, 0] + steps * np.asarray(velocity, np.float64)
    modes = np.concatenate([ob.modes[:1], cv[None], ob.modes[1:]], axis=0)
    return replace(ob, modes=modes)


def hold_at_line(modes: np.ndarray, line: StopLine, half_length: float) -> np.ndarray:
    """(M, T, 2) ``modes`` held, from the first sample whose front would pass the stop
    line, with the front on the line (each mode keeps its lateral offset there)."""
    out = modes.copy()
    for mode in out:
        along = (mode - line.point) @ line.direction + half_length  # front past the line
        over = np.flatnonzero(along > 0.0)
        if not over.size:
            continue
        k = int(over[0])
        base = mode[max(k - 1, 0)]
        mode[k:] = (
            base - (float((base - line.point) @ line.direction) + half_length) * line.direction
        )
    return out


def stop_lines(locale: LocaleMap) -> list[StopLine]:
    """One per approach lane that has movements leaving from it."""
    by_lane: dict[int, list[int]] = {}
    for mv in locale.movements:
        by_lane.setdefault(mv.lanes[0], []).append(mv.id)
    out = []
    for lane_id, movements in sorted(by_lane.items()):
        poly = locale.lane(lane_id).polyline
        d = poly[-1] - poly[-2]
        connectors = tuple(
            _resampled(locale.lane(locale.movements[m].lanes[1]).polyline) for m in movements
        )
        out.append(StopLine(poly[-1].copy(), d / np.hypot(*d), tuple(movements), connectors))
    return out


def _resampled(poly: np.ndarray, step: float = 0.5) -> np.ndarray:
    """(P, 2) ``poly`` with a point at least every ``step`` metres along it."""
    seg = np.hypot(*np.diff(poly, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.append(np.arange(0.0, arc[-1], step), arc[-1])
    return np.stack([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])], axis=1)
