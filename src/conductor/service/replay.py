"""A recording's contributor messages, encoded once and stored per agent.

A contributor replaying a recorded locale sends, at each 10 Hz tick, the message its
own encoder would make of its sweep. Encoding is the contributor's own compute (its
own GPU on a vehicle); on a shared 2-core machine two dozen live encoders cannot keep
10 Hz, so ``conductor contribute`` encodes the recording once with the shipped weights
(``encode_recording``, or live with ``--encode live``) and replays each agent's messages
from ``<recording>/service-encoded/agent-<id>.npz``, emulating the encoder's time with
the network model's backbone draw. The folder's ``meta.json`` names the weights and
recording it was made from; a mismatch re-encodes. Files load with
``allow_pickle=False`` and size checks.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConductorError
from conductor.perception import codec
from conductor.sim.recording import write_npz

FOLDER = "service-encoded"
FORMAT_VERSION = 1
MAX_STORE_BYTES = 1 << 30


class ReplayError(ConductorError):
    """A replay store is missing, stale or malformed."""


def _digest(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()[:12]


def store_key(recording: Path, weights: Path) -> dict:
    return {
        "format": FORMAT_VERSION,
        "recording_meta": _digest(recording / "meta.json"),
        "recording_index": _digest(recording / "index.jsonl"),
        "weights": _digest(weights),
    }


def store_folder(recording: str | Path) -> Path:
    return Path(recording) / FOLDER


def is_current(recording: str | Path, weights: Path) -> bool:
    meta = store_folder(recording) / "meta.json"
    try:
        return json.loads(meta.read_text()).get("key") == store_key(Path(recording), weights)
    except (OSError, ValueError):
        return False


def encode_recording(
    recording: str | Path,
    model,
    weights: Path,
    on_frame: Callable[[int], None] | None = None,
    agents: set[int] | None = None,
) -> Path:
    """Encode every agent's sweep of ``recording`` (only ``agents`` if given) with
    ``model``; one file per agent."""
    from conductor.sim.recording import Recording

    rec_path = Path(recording)
    rec = Recording(rec_path)
    per_agent: dict[int, list[tuple[int, FeatureMessage]]] = {}
    for k, frame in enumerate(rec):
        for scan in frame.agents:
            if agents is not None and scan.agent.agent_id not in agents:
                continue
            msg, _ = model.message_of(scan)
            per_agent.setdefault(msg.agent_id, []).append((k, msg))
        if on_frame:
            on_frame(k)
    out = store_folder(rec_path)
    out.mkdir(exist_ok=True)
    for old in out.glob("agent-*.npz"):
        old.unlink()
    for agent, items in per_agent.items():
        full = [m.payload for _, m in items]
        write_npz(
            out / f"agent-{agent}.npz",
            {
                "agent_id": np.array(agent, np.int64),
                "kind": np.array(int(items[0][1].kind), np.int64),
                "frame": np.array([k for k, _ in items], np.int64),
                "t": np.array([m.t_sense for _, m in items], np.float64),
                "pose": np.stack([m.pose for _, m in items]),
                "full_sizes": np.array([len(p) for p in full], np.int64),
                "full": np.frombuffer(b"".join(full), np.uint8),
            },
        )
    meta = {
        "key": store_key(rec_path, weights),
        "frames": len(rec),
        "frame_rate": rec.config.frame_rate,
        "t0": float(rec.frame(0).t) if len(rec) else 0.0,
        "agents": sorted(per_agent),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return out


@dataclass(frozen=True)
class StoreMeta:
    frames: int
    frame_rate: float
    t0: float
    agents: tuple[int, ...]

    @property
    def duration_s(self) -> float:
        return self.frames / self.frame_rate


def read_meta(recording: str | Path) -> StoreMeta:
    path = store_folder(recording) / "meta.json"
    try:
        data = json.loads(path.read_text())
        meta = StoreMeta(
            int(data["frames"]), float(data["frame_rate"]), float(data["t0"]),
            tuple(int(a) for a in data["agents"]),
        )  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ReplayError(f"{path}: no replay store ({exc}); encode it first") from None
    if meta.frames < 1 or not (0 < meta.frame_rate <= 100):
        raise ReplayError(f"{path}: implausible frames / frame rate")
    return meta


@dataclass(frozen=True)
class AgentReplay:
    """One agent's messages: frame index -> (full, PSM-only) message. The PSM-only ones
    are made from the full ones at load (``codec.psm_only``), as the contributor would."""

    agent_id: int
    kind: AgentKind
    frames: np.ndarray
    t: np.ndarray
    poses: np.ndarray
    full: tuple[bytes, ...]
    psm: tuple[bytes, ...]

    def at(self, frame: int) -> int | None:
        """Row of ``frame`` (None: the agent was not in the locale then)."""
        i = int(np.searchsorted(self.frames, frame))
        return i if i < len(self.frames) and self.frames[i] == frame else None

    def message(self, row: int, features: bool = True) -> FeatureMessage:
        payload = self.full[row] if features else self.psm[row]
        return FeatureMessage(
            self.agent_id, self.kind, float(self.t[row]), self.poses[row], payload
        )

    @classmethod
    def load(cls, recording: str | Path, agent_id: int) -> AgentReplay:
        path = store_folder(recording) / f"agent-{agent_id}.npz"
        if not path.exists():
            raise ReplayError(f"agent {agent_id} is not in the replay store {path.parent}")
        if path.stat().st_size > MAX_STORE_BYTES:
            raise ReplayError(f"{path}: larger than {MAX_STORE_BYTES} bytes")
        try:
            with np.load(path, allow_pickle=False) as d:
                frames, t, poses = d["frame"], d["t"], d["pose"]
                full = _split(d["full"], d["full_sizes"])
                kind = AgentKind(int(d["kind"]))
                stored = int(d["agent_id"])
            psm = tuple(codec.psm_only(p) for p in full)  # what it sends when not selected
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, codec.CodecError) as exc:
            raise ReplayError(f"{path}: unreadable ({exc})") from None
        n = len(frames)
        if stored != agent_id or not (len(t) == n == len(poses) == len(full) == len(psm)):
            raise ReplayError(f"{path}: inconsistent arrays")
        if n and np.any(np.diff(frames) <= 0):
            raise ReplayError(f"{path}: frames not increasing")
        return cls(agent_id, kind, frames, t, poses.reshape(n, 4, 4), full, psm)


def _split(blob: np.ndarray, sizes: np.ndarray) -> tuple[bytes, ...]:
    if np.any(sizes < 0) or int(sizes.sum()) != blob.size:
        raise ValueError("payload sizes do not add up")
    data = blob.tobytes()
    ends = np.cumsum(sizes)
    return tuple(data[e - s : e] for s, e in zip(sizes.tolist(), ends.tolist(), strict=True))
