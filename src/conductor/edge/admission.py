"""Admission: which of a cycle's messages the edge fuses, checked before any state moves.

The edge keeps its own notion of time, the cycle clock ``now`` handed to ``step``
(finite, never going backwards), and the scene time of its last published update,
``t_represent``. A message is rejected, counted by reason, when

* ``unknown_agent``: a list of known agents is configured and its id is not on it;
* ``false_rsu``: it claims the RSU role (``kind = RSU``) from an id that is not the
  locale's configured RSU id, or it carries the anchor's id without the anchor's kind
  (``anchor_kind``: the RSU, or a CAV anchoring its own per-vehicle canvas). The
  anchor is a role given by configuration (later by a key), not a claim in a message;
* ``future``: its ``t_sense`` lies beyond ``now + max_skew_s``;
* ``stale``: its ``t_sense`` lies before ``now - max_age_s``;
* ``late``: its ``t_sense`` is not after the last update's ``t_represent``: it shows a
  scene already published, and fusing it would move ``t_represent`` backwards (the
  late packet is dropped, not fused at the current represent time: its features show
  objects where they were, not where they are);
* ``duplicate_agent``: its agent id appears more than once among the cycle's messages
  that passed the checks above (every copy is rejected: the edge cannot tell the
  honest one; a forger copying an agent's id, kind and a plausible time can so deny
  that agent a cycle, which only authenticated senders prevent);
* ``undecodable``: its payload fails the codec's checks (size, grid, CRC, values);
* ``pose_inconsistent`` (only with ``AdmissionConfig.pose_check``): a CAV chosen for
  fusion whose map, under its claimed pose, disagrees with the anchor's where both see
  the same objects (:mod:`conductor.edge.pose_check`: a shifted or turned pose
  explains at least twice the shared objects the claimed one does). It is checked
  after selection (``verify_poses``), on the CAVs about to be fused only (≈ 2 ms of
  CPU each), and left out of this update's fusion; the check is stateless: one
  message's verdict never changes how the next is judged.

If the configured RSU's message is not among the accepted, nothing anchors fusion:
:class:`NoAnchorError`, and no state has changed. ``commit(t_represent)`` records a
published update; only ``step`` calls it, after every stage succeeded.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConductorError, ConfigError, TimeOrderError
from conductor.edge.pose_check import (
    PoseCheck,
    PoseCheckConfig,
    PoseVerdict,
    check_pose,
    objects_of,
)
from conductor.perception import codec
from conductor.perception.grid import BevGrid
from conductor.sim.ids import RSU_AGENT_ID


class NoAnchorError(ConductorError):
    """No admissible RSU message this cycle: nothing anchors fusion (no state changed)."""


@dataclass(frozen=True)
class AdmissionConfig:
    rsu_id: int = RSU_AGENT_ID
    max_age_s: float = 0.5  # oldest t_sense accepted, behind the cycle clock
    max_skew_s: float = 0.05  # newest t_sense accepted, ahead of the cycle clock
    known_agents: frozenset[int] | None = None  # None: any id may contribute
    # the anchor's kind: the RSU for the edge; a CAV for a per-vehicle (CMP-class)
    # canvas, whose anchor (``rsu_id``) is that vehicle
    anchor_kind: AgentKind = AgentKind.RSU
    # check each CAV's claimed pose against the anchor's map (None: off, the offline
    # studies' default; ``conductor serve`` turns it on)
    pose_check: PoseCheckConfig | None = None

    def __post_init__(self) -> None:
        for name in ("max_age_s", "max_skew_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"admission {name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class Admitted:
    """The accepted messages, the configured RSU's first, then by agent id, and their
    decoded payloads in the same order."""

    messages: list[FeatureMessage]
    decoded: list[codec.Decoded]


@dataclass
class Admission:
    config: AdmissionConfig = field(default_factory=AdmissionConfig)
    rejected: Counter = field(default_factory=Counter)
    now: float | None = None  # the last cycle clock seen
    t_represent: float | None = None  # the last published update's scene time
    # the last cycle's pose verdicts by CAV id (with ``config.pose_check``)
    pose_checks: dict[int, PoseCheck] = field(default_factory=dict)

    def check_clock(self, now: float) -> float:
        """The cycle clock must be finite and must not go backwards."""
        if isinstance(now, bool) or not isinstance(now, int | float):
            raise TimeOrderError(f"the cycle clock must be a number, got {type(now).__name__}")
        now = float(now)
        if not math.isfinite(now):
            raise TimeOrderError(f"the cycle clock is not finite: {now}")
        if self.now is not None and now < self.now:
            raise TimeOrderError(f"the cycle clock went backwards: {now} after {self.now}")
        return now

    def admit(
        self,
        messages: Sequence[FeatureMessage],
        now: float,
        decode: Callable[[bytes], codec.Decoded],
    ) -> Admitted:
        """The admissible messages of one cycle; raises NoAnchorError without one from
        the RSU. Counts every rejection; changes nothing else."""
        now = self.check_clock(now)
        cfg = self.config
        lo, hi = now - cfg.max_age_s, now + cfg.max_skew_s
        plausible = []
        for m in messages:
            reason = self._reason(m, lo, hi)
            if reason is None:
                plausible.append(m)
            else:
                self.rejected[reason] += 1
        ids = Counter(m.agent_id for m in plausible)
        kept: list[tuple[FeatureMessage, codec.Decoded]] = []
        for m in plausible:
            if ids[m.agent_id] > 1:
                self.rejected["duplicate_agent"] += 1
                continue
            try:
                kept.append((m, decode(m.payload)))
            except codec.CodecError:
                self.rejected["undecodable"] += 1
        kept.sort(key=lambda md: (md[0].agent_id != cfg.rsu_id, md[0].agent_id))
        if not kept or kept[0][0].agent_id != cfg.rsu_id:
            raise NoAnchorError("no admissible RSU message this cycle: nothing anchors fusion")
        self.now = now
        return Admitted([m for m, _ in kept], [d for _, d in kept])

    def verify_poses(self, admitted: Admitted, chosen: Sequence[int], grid: BevGrid) -> list[int]:
        """``chosen`` (indices into ``admitted``, the anchor's 0 first) less the CAVs
        whose claimed pose the anchor's map contradicts (counted); all of ``chosen``
        when the check is off. The verdicts are kept in ``pose_checks``."""
        cfg = self.config.pose_check
        self.pose_checks = {}
        if cfg is None or len(chosen) <= 1:
            return list(chosen)
        msgs, dec = admitted.messages, admitted.decoded
        anchor = objects_of(dec[0], msgs[0].pose, grid, cfg.confident)
        out = []
        for i in chosen:
            if i == 0:
                out.append(i)
                continue
            m = msgs[i]
            objects = objects_of(dec[i], m.pose, grid, cfg.confident)
            verdict = check_pose(anchor, objects, cfg, m.pose[:2, 3])
            self.pose_checks[int(m.agent_id)] = verdict
            if verdict.verdict is PoseVerdict.INCONSISTENT:
                self.rejected["pose_inconsistent"] += 1
            else:
                out.append(i)
        return out

    def _reason(self, m: FeatureMessage, lo: float, hi: float) -> str | None:
        cfg = self.config
        if cfg.known_agents is not None and m.agent_id not in cfg.known_agents:
            return "unknown_agent"
        if m.agent_id == cfg.rsu_id:
            if m.kind != cfg.anchor_kind:
                return "false_rsu"
        elif m.kind == AgentKind.RSU:
            return "false_rsu"
        if m.t_sense > hi:
            return "future"
        if m.t_sense < lo:
            return "stale"
        if self.t_represent is not None and m.t_sense <= self.t_represent:
            return "late"
        return None

    def commit(self, t_represent: float) -> None:
        """Record a published update (its represent time only ever increases)."""
        if self.t_represent is not None and t_represent <= self.t_represent:
            raise TimeOrderError(f"t_represent {t_represent} after {self.t_represent}")
        self.t_represent = t_represent
