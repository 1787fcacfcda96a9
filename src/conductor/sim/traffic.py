"""Microscopic traffic: lane following with IDM, signals, spawning and despawning.

Each vehicle follows one movement (approach lane → connector → exit lane) at arc
length ``s`` (of its centre). Leaders are found per lane, so vehicles see each other
across lane joints and where two movements merge. Red lights, a stop decision on
yellow and a junction-occupancy check (no entry while a vehicle on a conflicting
movement is still inside) are obstacles at the stop line. Positions are clamped so
that a vehicle never advances into its leader or past a stop line it must respect,
which makes normal traffic collision-free by construction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import ObjectClass
from conductor.sim.config import TrafficConfig
from conductor.sim.ids import FIRST_VEHICLE_ID
from conductor.sim.locale_map import LocaleMap
from conductor.sim.signals import Light, SignalPlan
from conductor.sim.vehicle_sizes import draw_body

_CLASS_OF = {"car": ObjectClass.CAR, "van": ObjectClass.VAN, "truck": ObjectClass.TRUCK}


@dataclass
class _Path:
    """A movement's polyline with arc length and its lane segments."""

    points: np.ndarray  # (P, 2)
    cum: np.ndarray  # (P,)
    seg_lane: tuple[int, int, int]
    seg_start: tuple[float, float, float]
    seg_limit: tuple[float, float, float]
    length: float

    @property
    def stop_s(self) -> float:
        return self.seg_start[1]

    @property
    def exit_s(self) -> float:
        return self.seg_start[2]

    def segment(self, s: float) -> int:
        if s >= self.seg_start[2]:
            return 2
        return 1 if s >= self.seg_start[1] else 0

    def pose(self, s: float) -> tuple[float, float, float]:
        s = min(max(s, 0.0), self.length)
        i = int(np.clip(np.searchsorted(self.cum, s) - 1, 0, len(self.cum) - 2))
        seg = self.points[i + 1] - self.points[i]
        f = (s - self.cum[i]) / max(self.cum[i + 1] - self.cum[i], 1e-9)
        x, y = self.points[i] + f * seg
        return float(x), float(y), float(np.arctan2(seg[1], seg[0]))


COMMAND_DECEL = 9.0  # m/s², the hardest braking any vehicle can do


def offset_pose(
    path: _Path, s: float, lateral: tuple[np.ndarray, np.ndarray] | None
) -> tuple[float, float, float]:
    """The pose at arc position ``s``, moved ``lateral`` metres to the left of the
    centre line (heading turned by the offset's slope)."""
    x, y, yaw = path.pose(s)
    if lateral is None:
        return x, y, yaw
    knots, offsets = lateral
    d = float(np.interp(s, knots, offsets, left=0.0, right=0.0))
    ds = 0.5
    slope = (
        float(np.interp(s + ds, knots, offsets, left=0.0, right=0.0))
        - float(np.interp(s - ds, knots, offsets, left=0.0, right=0.0))
    ) / (2 * ds)
    return x - d * np.sin(yaw), y + d * np.cos(yaw), yaw + float(np.arctan(slope))


def idm_accel(
    v: float,
    v0: float,
    gap: float,
    v_lead: float,
    accel: float,
    decel: float,
    min_gap: float,
    headway: float,
    delta: float = 4.0,
) -> float:
    """The intelligent driver model's acceleration at speed ``v`` towards desired speed
    ``v0``, ``gap`` metres (bumper to bumper; inf: free road) behind a leader at
    ``v_lead``."""
    free = 1.0 - (v / max(v0, 0.1)) ** delta
    if not np.isfinite(gap):
        return accel * free
    s_star = min_gap + max(0.0, v * headway + v * (v - v_lead) / (2 * np.sqrt(accel * decel)))
    return accel * (free - (s_star / max(gap, 0.1)) ** 2)


class Vehicle:
    """One simulated vehicle (mutable traffic state)."""

    __slots__ = (
        "id",
        "movement",
        "s",
        "v",
        "length",
        "width",
        "height",
        "cls",
        "v_desired",
        "is_cav",
        "committed",
        "control",
        "command",
        "lateral",
        "body",
    )

    def __init__(
        self,
        vid: int,
        movement: int,
        s: float,
        v: float,
        size: tuple[float, float, float],
        cls: ObjectClass,
        v_desired: float,
        is_cav: bool,
    ) -> None:
        self.id = vid
        self.movement = movement
        self.s = s
        self.v = v
        self.length, self.width, self.height = size
        self.cls = cls
        self.v_desired = v_desired
        self.is_cav = is_cav
        self.body = -1  # vehicle_sizes.BODY_TYPES row; -1: its class's mean size
        self.committed = False
        # "idm": the traffic model drives it; "commanded": it follows ``command`` (an
        # acceleration, e.g. the closed loop's planner) and no light, leader or rule;
        # "scripted": it keeps its speed whatever is ahead (a threat that does not yield).
        self.control = "idm"
        self.command = 0.0
        # (s knots, offsets): metres to the left of the movement's centre line at arc
        # position s (linear between knots, 0 outside): a commanded vehicle leaving
        # its lane, e.g. an overtake through the oncoming lane. None: on the line.
        self.lateral: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class TrafficState:
    """Snapshot of the moving vehicles, locale frame.

    boxes (V, 7) float32; velocities (V, 3) float32 m/s; ids (V,) int64;
    classes (V,) int8; is_cav (V,) bool; bodies (V,) int16 (``vehicle_sizes.BODY_TYPES``
    rows, -1 for a class's mean size).
    """

    ids: np.ndarray
    classes: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    is_cav: np.ndarray
    bodies: np.ndarray


class Traffic:
    """The traffic model of one locale. Randomness comes only from ``rng``."""

    def __init__(
        self,
        locale: LocaleMap,
        signals: SignalPlan,
        config: TrafficConfig,
        rng: np.random.Generator,
        sizes: str = "class-means",
        body_shares: Mapping[str, float] | None = None,
    ) -> None:
        """``sizes``: "class-means" (the fleet's mean sizes with uniform jitter) or
        "published" (``sim.vehicle_sizes``: body types within each class, with
        ``body_shares`` replacing the shares they name)."""
        if sizes not in ("class-means", "published"):
            raise ValueError(f"sizes must be class-means or published, not {sizes!r}")
        self.sizes = sizes
        self.body_shares = dict(body_shares or {})
        self.locale = locale
        self.signals = signals
        self.config = config
        self.rng = rng
        self.t = -config.warmup_s
        self.vehicles: list[Vehicle] = []
        self._next_id = FIRST_VEHICLE_ID
        self._paths = [self._make_path(m.id) for m in locale.movements]
        self._lane_movements: dict[int, list[int]] = {}
        for m in locale.movements:
            self._lane_movements.setdefault(m.lanes[0], []).append(m.id)
        self._spawn_lanes = sorted(self._lane_movements)
        self._next_arrival = {lane: self.t + self._interarrival() for lane in self._spawn_lanes}
        fleet = config.fleet
        shares = np.array([v.share for v in fleet], dtype=float)
        self._fleet_p = shares / shares.sum()
        while self.t < -1e-9:
            self.step()

    # ------------------------------------------------------------------ setup
    def _make_path(self, movement_id: int) -> _Path:
        m = self.locale.movements[movement_id]
        lanes = [self.locale.lanes[i] for i in m.lanes]
        pts = self.locale.movement_path(movement_id)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        l0, l1 = lanes[0].length, lanes[1].length
        return _Path(
            points=pts,
            cum=cum,
            seg_lane=m.lanes,
            seg_start=(0.0, l0, l0 + l1),
            seg_limit=tuple(ln.speed_limit for ln in lanes),  # type: ignore[arg-type]
            length=float(cum[-1]),
        )

    def _interarrival(self) -> float:
        rate = self.config.arrival_rate
        return float(self.rng.exponential(1.0 / rate)) if rate > 0 else float("inf")

    # ------------------------------------------------------------------ queries
    def path(self, movement_id: int) -> _Path:
        return self._paths[movement_id]

    def state(self) -> TrafficState:
        n = len(self.vehicles)
        boxes = np.zeros((n, 7), np.float32)
        vel = np.zeros((n, 3), np.float32)
        for k, veh in enumerate(self.vehicles):
            x, y, yaw = offset_pose(self._paths[veh.movement], veh.s, veh.lateral)
            boxes[k] = (x, y, veh.height / 2, veh.length, veh.width, veh.height, yaw)
            vel[k, :2] = (veh.v * np.cos(yaw), veh.v * np.sin(yaw))
        return TrafficState(
            ids=np.array([v.id for v in self.vehicles], dtype=np.int64),
            classes=np.array([int(v.cls) for v in self.vehicles], dtype=np.int8),
            boxes=boxes,
            velocities=vel,
            is_cav=np.array([v.is_cav for v in self.vehicles], dtype=bool),
            bodies=np.array([v.body for v in self.vehicles], dtype=np.int16),
        )

    # ------------------------------------------------------------------ dynamics
    def _lane_index(self) -> dict[int, list[tuple[float, Vehicle]]]:
        """lane id -> [(centre coordinate in that lane, vehicle)], incl. overhangs."""
        index: dict[int, list[tuple[float, Vehicle]]] = {}
        for veh in self.vehicles:
            p = self._paths[veh.movement]
            k = p.segment(veh.s)
            ks = {k}
            if k > 0 and veh.s - veh.length / 2 < p.seg_start[k]:
                ks.add(k - 1)
            if k < 2 and veh.s + veh.length / 2 > p.seg_start[k + 1]:
                ks.add(k + 1)
            for j in ks:
                index.setdefault(p.seg_lane[j], []).append((veh.s - p.seg_start[j], veh))
        return index

    def _leader(
        self, veh: Vehicle, index: dict[int, list[tuple[float, Vehicle]]]
    ) -> tuple[float, float]:
        """(gap to the leader's rear in metres, leader speed); inf gap if none."""
        p = self._paths[veh.movement]
        best_gap, best_v = np.inf, 0.0
        for k in range(p.segment(veh.s), 3):
            if p.seg_start[k] > veh.s + 150.0:
                break
            for coord, other in index.get(p.seg_lane[k], ()):
                if other is veh:
                    continue
                pos = p.seg_start[k] + coord
                if pos <= veh.s:
                    continue
                gap = pos - veh.s - (veh.length + other.length) / 2
                if gap < best_gap:
                    best_gap, best_v = gap, other.v
        return best_gap, best_v

    def _junction_blocked(self, movement: int) -> bool:
        conflicts = self.locale.conflicts[movement]
        for other in self.vehicles:
            if not conflicts[other.movement]:
                continue
            p = self._paths[other.movement]
            if other.s + other.length / 2 > p.stop_s and other.s - other.length / 2 < p.exit_s:
                return True
        return False

    def _gap_rejected(self, movement: int, lights: np.ndarray) -> bool:
        """Permissive left: an opposing vehicle with right of way is about to enter."""
        conflicts = self.locale.conflicts[movement]
        horizon = self.config.gap_acceptance_s
        for other in self.vehicles:
            if not conflicts[other.movement]:
                continue
            if lights[other.movement] == Light.RED and not other.committed:
                continue
            p = self._paths[other.movement]
            to_line = p.stop_s - (other.s + other.length / 2)
            if 0.0 <= to_line < 60.0 and to_line < horizon * other.v + 3.0:
                return True
        return False

    def _idm(self, veh: Vehicle, v0: float, gap: float, v_lead: float) -> float:
        c = self.config
        return idm_accel(
            veh.v, v0, gap, v_lead, c.idm_accel, c.idm_decel, c.idm_min_gap, c.idm_headway,
            c.idm_delta,
        )  # fmt: skip

    def _desired_speed(self, veh: Vehicle) -> float:
        p = self._paths[veh.movement]
        k = p.segment(veh.s)
        v0 = min(veh.v_desired, p.seg_limit[k])
        front = veh.s + veh.length / 2
        for j in range(k + 1, 3):
            d = max(p.seg_start[j] - front, 0.0)
            v0 = min(v0, float(np.sqrt(p.seg_limit[j] ** 2 + 2 * self.config.idm_decel * d)))
        return v0

    def step(self) -> None:
        """Advance the traffic by ``config.dt`` seconds."""
        c = self.config
        dt = c.dt
        lights = self.signals.state(self.t)
        index = self._lane_index()
        plans: list[tuple[Vehicle, float, float, float]] = []  # veh, accel, max advance, lead v
        claimed: set[int] = set()
        for veh in self.vehicles:
            if veh.control != "idm":
                accel = veh.command if veh.control == "commanded" else 0.0
                plans.append((veh, float(np.clip(accel, -COMMAND_DECEL, c.idm_accel)), np.inf, 0.0))
                continue
            p = self._paths[veh.movement]
            gap, v_lead = self._leader(veh, index)
            limit = gap + v_lead * dt - 0.3 if np.isfinite(gap) else np.inf
            front = veh.s + veh.length / 2
            if front < p.stop_s and not veh.committed:
                gap_stop = p.stop_s - front
                light = Light(int(lights[veh.movement]))
                must_stop = light == Light.RED
                if light == Light.YELLOW:
                    if gap_stop >= veh.v**2 / (2 * c.max_decel_to_stop):
                        must_stop = True
                    else:
                        veh.committed = True
                if not must_stop and not veh.committed:
                    near = gap_stop < veh.v**2 / (2 * c.idm_decel) + 6.0
                    if near and (
                        self._junction_blocked(veh.movement)
                        or any(self.locale.conflicts[veh.movement, m] for m in claimed)
                        or (light == Light.PERMISSIVE and self._gap_rejected(veh.movement, lights))
                    ):
                        must_stop = True
                    elif gap_stop < veh.v * dt + 1.0:
                        claimed.add(veh.movement)
                if must_stop:
                    if gap_stop < gap:
                        gap, v_lead = gap_stop, 0.0
                    limit = min(limit, gap_stop)
            accel = self._idm(veh, self._desired_speed(veh), gap, v_lead)
            plans.append((veh, float(np.clip(accel, -9.0, c.idm_accel)), limit, v_lead))
        for veh, accel, limit, _ in plans:
            v_new = max(0.0, veh.v + accel * dt)
            ds = max(0.0, 0.5 * (veh.v + v_new) * dt)
            if ds > limit:
                ds = max(0.0, limit)
                v_new = min(v_new, ds / dt)
            veh.s += ds
            veh.v = v_new
            p = self._paths[veh.movement]
            if veh.committed and veh.s - veh.length / 2 > p.stop_s:
                veh.committed = False
        self.vehicles = [
            v for v in self.vehicles if v.s - v.length / 2 < self._paths[v.movement].length
        ]
        self._spawn(index)
        self.t += dt

    def add_vehicle(
        self,
        movement: int,
        s: float,
        v: float,
        size: tuple[float, float, float],
        cls: ObjectClass,
        is_cav: bool,
        control: str = "idm",
        v_desired: float | None = None,
    ) -> Vehicle:
        """Place a vehicle on ``movement`` at arc position ``s`` (a scenario's actor)."""
        if control not in ("idm", "commanded", "scripted"):
            raise ValueError(f"control must be idm, commanded or scripted, not {control!r}")
        if not 0 <= movement < len(self._paths):
            raise ValueError(f"no movement {movement}")
        want = float(v if v_desired is None else v_desired)
        veh = Vehicle(self._next_id, movement, float(s), float(v), size, cls, want, is_cav)
        veh.control = control
        self._next_id += 1
        self.vehicles.append(veh)
        return veh

    def path_length(self, movement: int) -> float:
        return float(self._paths[movement].length)

    def path_points(
        self, movement: int, lateral: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """(P, 2) the movement's centre line, approach lane → connector → exit
        (``lateral``: moved to the left as a vehicle with that offset drives it,
        sampled every 0.5 m)."""
        path = self._paths[movement]
        if lateral is None:
            return path.points.copy()
        s = np.append(np.arange(0.0, path.length, 0.5), path.length)
        return np.array([offset_pose(path, float(v), lateral)[:2] for v in s])

    def stop_line(self, movement: int) -> float:
        """Arc position of the movement's stop line."""
        return float(self._paths[movement].stop_s)

    def speed_cap(self, veh: Vehicle) -> float:
        """The speed the lane's limits and curvature allow ``veh`` now (and ahead)."""
        return self._desired_speed(veh) if veh.v_desired > 0 else 0.0

    # ------------------------------------------------------------------ spawning
    def _spawn(self, index: dict[int, list[tuple[float, Vehicle]]]) -> None:
        c = self.config
        for lane in self._spawn_lanes:
            if self.t < self._next_arrival[lane]:
                continue
            kind = c.fleet[int(self.rng.choice(len(c.fleet), p=self._fleet_p))]
            body = -1
            if self.sizes == "published":
                body, size = draw_body(_CLASS_OF[kind.name], self.rng, shares=self.body_shares)
            else:
                size = (
                    kind.length * self.rng.uniform(0.92, 1.08),
                    kind.width * self.rng.uniform(0.95, 1.05),
                    kind.height * self.rng.uniform(0.95, 1.05),
                )
            s0 = size[0] / 2
            nearest = min((coord for coord, _ in index.get(lane, ())), default=np.inf)
            occupant = [o for coord, o in index.get(lane, ()) if coord == nearest]
            gap = nearest - s0 - (occupant[0].length / 2 if occupant else 0.0)
            if gap < c.idm_min_gap + 3.0:
                continue  # keep the arrival pending until there is room
            movement = self._choose_movement(lane)
            # Desired speeds near the limit, within [6, 18] m/s at the default 50 km/h and
            # scaled with faster limits (a 28 m/s arterial must reach 28 m/s).
            lo, hi = min(6.0, 0.5 * c.speed_limit), max(18.0, 1.3 * c.speed_limit)
            v_des = float(
                np.clip(self.rng.normal(c.speed_limit * 0.95, c.desired_speed_sd), lo, hi)
            )
            v = v_des
            if np.isfinite(gap):
                v = min(v, float(np.sqrt(2 * c.idm_decel * max(gap - c.idm_min_gap, 0.0))))
                if occupant:
                    v = min(v, occupant[0].v + 2.0)
            veh = Vehicle(
                self._next_id,
                movement,
                s0,
                v,
                size,
                _CLASS_OF[kind.name],
                v_des,
                bool(self.rng.uniform() < c.cav_share),
            )
            veh.body = body
            self._next_id += 1
            self.vehicles.append(veh)
            index.setdefault(lane, []).append((s0, veh))
            self._next_arrival[lane] = self.t + self._interarrival()

    def _choose_movement(self, lane: int) -> int:
        options = self._lane_movements[lane]
        left, right = self.config.turn_share
        weights = []
        for m in options:
            turn = self.locale.movements[m].turn
            weights.append(left if turn == "left" else right if turn == "right" else 0.0)
        n_straight = sum(1 for m in options if self.locale.movements[m].turn == "straight")
        rest = max(1.0 - sum(weights), 0.0)
        weights = [
            rest / n_straight if self.locale.movements[m].turn == "straight" else w
            for m, w in zip(options, weights, strict=True)
        ]
        total = sum(weights)
        if total <= 0:
            return options[int(self.rng.integers(len(options)))]
        p = np.asarray(weights) / total
        return options[int(self.rng.choice(len(options), p=p))]
