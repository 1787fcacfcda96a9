"""The on-disk cache of encoded scenarios: data only, keyed so it cannot go stale.

An entry holds one scenario's frames (ground truth, poses, times; no point clouds)
and every contributor's encoded message, as one ``.npz`` read with
``allow_pickle=False``: loading a cache folder never runs code, whoever wrote it.

Its key covers everything that produces an entry: the package version, a hash of the
source files of the stages that make the frames and messages (``core``, ``sim``,
``perception`` and this module), the scenario's full simulator config, seed and
length, and the perception weights. A changed simulator, codec or model therefore
never reuses an old entry. An entry whose stored key differs, or that does not
parse, is a miss (recomputed and overwritten), never an error.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from conductor import __version__
from conductor.core.contracts import (
    AgentKind,
    AgentPose,
    AgentScan,
    FeatureMessage,
    Frame,
    GroundTruth,
    PointCloud,
)
from conductor.core.errors import ContractError
from conductor.perception.encoded import EncodedFrame
from conductor.sim.recording import write_npz

FORMAT_VERSION = 1
_SOURCE_PACKAGES = ("core", "sim", "perception")
_GT = tuple(GroundTruth.__dataclass_fields__)


@lru_cache(maxsize=1)
def source_hash() -> str:
    """sha1 over the source files whose code decides what an entry holds."""
    root = Path(__file__).resolve().parents[2]
    files = sorted(p for pkg in _SOURCE_PACKAGES for p in (root / pkg).rglob("*.py"))
    files.append(Path(__file__).resolve())
    digest = hashlib.sha1()
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


@lru_cache(maxsize=1)
def weights_hash(world: str) -> str:
    from conductor.perception.model import weights_for

    return hashlib.sha1(weights_for(world).read_bytes()).hexdigest()[:12]


def entry_key(scenario_repr: str, world: str) -> str:
    """The full key of an entry; ``scenario_repr`` names config, seed and length,
    ``world`` the shipped weights that encode it."""
    parts = (FORMAT_VERSION, __version__, source_hash(), weights_hash(world), scenario_repr)
    return hashlib.sha1("|".join(map(str, parts)).encode()).hexdigest()


def save(path: Path, key: str, frames: list[EncodedFrame]) -> None:
    arrays: dict[str, np.ndarray] = {"key": np.array(key), "frames": np.array(len(frames))}
    for i, enc in enumerate(frames):
        f, msgs = enc.frame, enc.messages
        p = f"f{i}_"
        arrays[p + "index"] = np.array(f.index, np.int64)
        arrays[p + "t"] = np.array(f.t, np.float64)
        arrays[p + "phase"] = np.array(f.signal_phase, np.int64)
        arrays[p + "agent_ids"] = np.array([s.agent.agent_id for s in f.agents], np.int64)
        arrays[p + "agent_kinds"] = np.array([int(s.agent.kind) for s in f.agents], np.int8)
        arrays[p + "agent_poses"] = np.stack([s.agent.pose for s in f.agents])
        arrays[p + "agent_t"] = np.array([s.cloud.t_sense for s in f.agents], np.float64)
        for name in _GT:
            arrays[p + "gt_" + name] = getattr(f.gt, name)
        arrays[p + "msg_ids"] = np.array([m.agent_id for m in msgs], np.int64)
        arrays[p + "msg_kinds"] = np.array([int(m.kind) for m in msgs], np.int8)
        arrays[p + "msg_t"] = np.array([m.t_sense for m in msgs], np.float64)
        arrays[p + "msg_poses"] = np.stack([m.pose for m in msgs]).reshape(-1, 4, 4)
        arrays[p + "msg_sizes"] = np.array([len(m.payload) for m in msgs], np.int64)
        arrays[p + "msg_bytes"] = np.frombuffer(b"".join(m.payload for m in msgs), np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    write_npz(tmp, arrays)
    tmp.replace(path)


def load(path: Path, key: str) -> list[EncodedFrame] | None:
    """The entry at ``path`` if it exists, parses and was written under ``key``."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            return [_frame(data, i) for i in range(int(data["frames"]))]
    except (OSError, EOFError, ValueError, KeyError, IndexError, zipfile.BadZipFile, ContractError):
        return None  # a damaged or foreign file is a cache miss, recomputed


def _frame(data, i: int) -> EncodedFrame:
    p = f"f{i}_"
    empty = (np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32))
    scans = tuple(
        AgentScan(AgentPose(int(a), AgentKind(int(k)), pose), PointCloud(*empty, float(t)))
        for a, k, pose, t in zip(
            data[p + "agent_ids"],
            data[p + "agent_kinds"],
            data[p + "agent_poses"],
            data[p + "agent_t"],
            strict=True,
        )
    )
    gt = GroundTruth(**{name: data[p + "gt_" + name] for name in _GT})
    frame = Frame(int(data[p + "index"]), float(data[p + "t"]), scans, gt, int(data[p + "phase"]))
    blob = data[p + "msg_bytes"].tobytes()
    ends = np.cumsum(data[p + "msg_sizes"])
    starts = ends - data[p + "msg_sizes"]
    msgs = tuple(
        FeatureMessage(int(a), AgentKind(int(k)), float(t), pose, blob[s:e])
        for a, k, t, pose, s, e in zip(
            data[p + "msg_ids"],
            data[p + "msg_kinds"],
            data[p + "msg_t"],
            data[p + "msg_poses"],
            starts,
            ends,
            strict=True,
        )
    )
    return EncodedFrame(frame, msgs)
