"""Closed-loop task results kept on disk between runs, so a long matrix resumes.

A task (one scenario cell and seed, every method on it) is minutes of simulation;
the full closed-loop section is hours. With a cache folder, each finished task's
run summaries are written as one JSON entry, and a later run of the same task reads
them instead of simulating again: a matrix or a ``reproduce`` stopped part-way
(Ctrl-C, a session's end) continues where it stopped.

An entry's key covers everything that decides its runs: the package version, a hash
of every source and weights file of the package (any change of code or weights is a
miss), and the task itself (its scenario, cell, seed, methods, Oracle delay, planner,
world, encoder dtype as this CPU resolves it, sampling, lattice, refinement and
confidence cut). An entry whose
key differs, that is too large, or that does not parse as the expected shape is a
miss (recomputed and overwritten), never an error, and reading one never runs code.
Entries are written whole (a temporary file renamed into place), so a run stopped
mid-write leaves no torn entry.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from conductor import __version__

if TYPE_CHECKING:
    from conductor.closedloop.matrix import Task

FORMAT_VERSION = 1
MAX_ENTRY_BYTES = 1 << 20  # a task's summaries are a few KB
_HASHED = (".py", ".pt", ".json", ".proto")


@lru_cache(maxsize=1)
def package_hash() -> str:
    """sha1 over every source and weights file of the installed package."""
    root = Path(__file__).resolve().parents[1]
    files = sorted(
        p for p in root.rglob("*") if p.suffix in _HASHED and "__pycache__" not in p.parts
    )
    digest = hashlib.sha1()
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def entry_key(task: Task) -> str:
    """The full key of the task's entry ("auto" dtypes as this CPU resolves them, so a
    cache copied to another machine is not read where it would differ)."""
    from conductor.perception.model import resolve_encoder_dtype

    dtype = resolve_encoder_dtype(task.encoder_dtype)
    parts = (FORMAT_VERSION, __version__, package_hash(), dtype, repr(task))
    return hashlib.sha1("|".join(map(str, parts)).encode()).hexdigest()


def entry_path(cache_dir: Path, task: Task, key: str | None = None) -> Path:
    """Readable by cell and seed; the hash tells tasks of one cell and seed apart
    (``key``: the task's ``entry_key``, when the caller has it)."""
    name = f"{task.scenario}-{task.visibility}-{task.load}-{task.seed}"
    return Path(cache_dir) / f"{name}-{(key or entry_key(task))[:16]}.json"


def load(cache_dir: Path, task: Task) -> list[dict[str, Any]] | None:
    """The task's cached run summaries, or None (absent, stale or unreadable)."""
    key = entry_key(task)
    path = entry_path(cache_dir, task, key)
    try:
        if not path.is_file() or path.stat().st_size > MAX_ENTRY_BYTES:
            return None
        blob = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(blob, dict) or blob.get("key") != key:
        return None
    runs = blob.get("runs")
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        return None
    if [r.get("method") for r in runs] != list(task.methods):
        return None
    return runs


def save(cache_dir: Path, task: Task, runs: list[dict[str, Any]]) -> None:
    """Write the task's run summaries as its entry (atomically)."""
    key = entry_key(task)
    path = entry_path(cache_dir, task, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"key": key, "task": repr(task), "runs": runs}, default=_plain)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _plain(value: Any) -> Any:
    """numpy scalars as Python numbers (JSON keeps inf as Infinity)."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")
