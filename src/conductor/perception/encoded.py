"""A frame together with every cooperating agent's uplink message.

Encoding is each contributor's own work (on its own hardware, in parallel), so the
edge replays (``conductor.edge.engine``) can encode a scenario once and run any number
of policies over it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from conductor.core.contracts import AgentScan, FeatureMessage, Frame, PointCloud
from conductor.perception.model import WorldFusion


@dataclass(frozen=True)
class EncodedFrame:
    frame: Frame
    messages: tuple[FeatureMessage, ...]  # in the order of ``frame.agents``


def encode_frames(model: WorldFusion, frames: Iterable[Frame]) -> Iterator[EncodedFrame]:
    """Encode each agent's sweep of each frame into its message."""
    for frame in frames:
        messages = tuple(model.message_of(s)[0] for s in frame.agents)
        yield EncodedFrame(frame, messages)


def without_clouds(frame: Frame) -> Frame:
    """The frame with empty point clouds (ground truth, poses and times stay)."""
    empty = (np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32))
    scans = tuple(AgentScan(s.agent, PointCloud(*empty, s.cloud.t_sense)) for s in frame.agents)
    return replace(frame, agents=scans)
