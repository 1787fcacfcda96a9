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
* (not a message rejection) ``unsupported_boxes`` counts the boxes of admitted messages
  that their own PSM does not support (``codec.supported_boxes``): the decoder leaves
  them out, and the message's features, PSM and other boxes are fused as sent;
* ``pose_inconsistent`` (only with ``AdmissionConfig.pose_check``): a CAV chosen for
  fusion whose map, under its claimed pose, disagrees with the anchor's where both see
  the same objects (:mod:`conductor.edge.pose_check`: a shifted or turned pose
  explains at least twice the shared objects the claimed one does). It is checked
  after selection (``verify_poses``), on the CAVs about to be fused only (≈ 2 ms of
  CPU each), and left out of this update's fusion; the check is stateless: one
  message's verdict never changes how the next is judged.

If the configured RSU's message is not among the accepted (lost on its uplink, late, or
rejected), the RSU still anchors the canvas: the RSU is surveyed and does not move, so
with ``anchor_fallback`` (the default, for an RSU anchor only) the cycle fuses its CAVs
on the canvas at the RSU's last accepted pose, with an empty RSU map in its place
(``Admitted.anchor_absent``; counted in ``anchor_absent_cycles``). One world model per
cycle is what every recipient is promised; skipping the cycle would age every
recipient's view by a cycle while the CAVs' fresh features sit unused. Without an
RSU message ever accepted, without a CAV message, or with the fallback off, nothing
anchors fusion: :class:`NoAnchorError`, and no state has changed.
``commit(t_represent)`` records a published update; only ``step`` calls it, after
every stage succeeded.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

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
    # a cycle without the RSU's message fuses its CAVs at the RSU's last pose with an
    # empty RSU map (an RSU anchor only: a per-vehicle anchor moves); False: no update
    anchor_fallback: bool = True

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
    # the RSU's message was missing: ``messages[0]`` / ``decoded[0]`` stand in for it
    # (its last pose, an empty map, the newest CAV sense time)
    anchor_absent: bool = False


@dataclass
class Admission:
    config: AdmissionConfig = field(default_factory=AdmissionConfig)
    rejected: Counter = field(default_factory=Counter)
    now: float | None = None  # the last cycle clock seen
    t_represent: float | None = None  # the last published update's scene time
    # the last cycle's pose verdicts by CAV id (with ``config.pose_check``)
    pose_checks: dict[int, PoseCheck] = field(default_factory=dict)
    anchor_absent_cycles: int = 0  # admitted with a stand-in for the RSU's message
    # boxes of admitted messages left out because their own PSM does not support them
    unsupported_boxes: int = 0
    # the RSU's last accepted message and its decoded map (its pose and map shape)
    _anchor: tuple[FeatureMessage, codec.Decoded] | None = None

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
                continue
            # (a decode of another kind than codec.Decoded drops no boxes)
            self.unsupported_boxes += getattr(kept[-1][1], "unsupported_boxes", 0)
        kept.sort(key=lambda md: (md[0].agent_id != cfg.rsu_id, md[0].agent_id))
        absent = not kept or kept[0][0].agent_id != cfg.rsu_id
        if absent:
            kept.insert(0, self._stand_in(kept))
        else:
            self._anchor = kept[0]
        self.now = now
        if absent:
            self.anchor_absent_cycles += 1
        return Admitted([m for m, _ in kept], [d for _, d in kept], absent)

    def _stand_in(
        self, kept: list[tuple[FeatureMessage, codec.Decoded]]
    ) -> tuple[FeatureMessage, codec.Decoded]:
        """The RSU's place in a cycle without its message: its last accepted pose and an
        empty map at the newest CAV's sense time (so it never sets ``t_represent``)."""
        cfg = self.config
        if not cfg.anchor_fallback or cfg.anchor_kind != AgentKind.RSU:
            raise NoAnchorError("no admissible RSU message this cycle: nothing anchors fusion")
        if self._anchor is None or not kept or not isinstance(self._anchor[1], codec.Decoded):
            raise NoAnchorError(
                "no admissible RSU message this cycle, and no RSU pose or CAV message to "
                "fuse without it"
            )
        last, mapped = self._anchor
        t = max(m.t_sense for m, _ in kept)
        channels = mapped.values.shape[1]
        blank = codec.Decoded(
            np.zeros(0, np.int64),
            np.zeros((0, channels), np.float32),
            np.zeros_like(mapped.psm_q),
        )
        return FeatureMessage(cfg.rsu_id, cfg.anchor_kind, t, last.pose, b""), blank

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
