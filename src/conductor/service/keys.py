"""Per-contributor keys: one HMAC-SHA256 secret per agent, one small file each.

``conductor keys --dir DIR --agents 0,1000-1099`` writes ``DIR/agent-<id>.key``
(JSON: agent id and a 32-byte secret in hex, created with mode 0600 and never
overwritten unless asked). A contributor reads only its own file; the edge reads the
folder into a :class:`Keyring`. A key's id (8 bytes of a domain-separated SHA-256) goes
in every message header, so the edge finds the key without trying them all and tells a
spoofed agent id (a valid key of *another* agent) from a forgery (no valid key).

Every file is read with a size cap and strict validation; every failure is a
:class:`KeyFileError` that names the file.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

from conductor.core.errors import ConductorError

KEY_BYTES = 32
KEY_ID_BYTES = 8
MAX_KEY_FILE_BYTES = 4096
MAX_AGENT_ID = 2**32 - 1
MAX_KEYS = 65536


class KeyFileError(ConductorError):
    """A key file or key folder is missing, unreadable or malformed."""


def key_id(secret: bytes) -> bytes:
    return hashlib.sha256(b"conductor/key-id/v1" + secret).digest()[:KEY_ID_BYTES]


@dataclass(frozen=True)
class AgentKey:
    agent_id: int
    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.agent_id, int) and 0 <= self.agent_id <= MAX_AGENT_ID):
            raise KeyFileError(f"agent id must be an integer in [0, {MAX_AGENT_ID}]")
        if not (isinstance(self.secret, bytes) and len(self.secret) == KEY_BYTES):
            raise KeyFileError(f"a key is {KEY_BYTES} bytes")

    @property
    def key_id(self) -> bytes:
        return key_id(self.secret)

    @classmethod
    def generate(cls, agent_id: int) -> AgentKey:
        return cls(agent_id, secrets.token_bytes(KEY_BYTES))


def key_path(folder: str | Path, agent_id: int) -> Path:
    return Path(folder) / f"agent-{agent_id}.key"


def write_key(folder: str | Path, key: AgentKey, overwrite: bool = False) -> Path:
    """Write one key file (mode 0600); KeyFileError if it exists and not ``overwrite``."""
    path = key_path(folder, key.agent_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path} exists (pass --overwrite to replace it)") from None
    with os.fdopen(fd, "w") as fh:
        json.dump({"agent_id": key.agent_id, "key": key.secret.hex()}, fh)
    return path


def generate(folder: str | Path, agent_ids: list[int], overwrite: bool = False) -> list[Path]:
    if len(set(agent_ids)) != len(agent_ids):
        raise KeyFileError("agent ids repeat")
    return [write_key(folder, AgentKey.generate(a), overwrite) for a in agent_ids]


def load_key(path: str | Path) -> AgentKey:
    path = Path(path)
    try:
        if path.stat().st_size > MAX_KEY_FILE_BYTES:
            raise KeyFileError(f"{path}: larger than {MAX_KEY_FILE_BYTES} bytes")
        data = json.loads(path.read_text())
        agent, secret = data["agent_id"], bytes.fromhex(data["key"])
    except KeyFileError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise KeyFileError(f"{path}: not a key file ({exc})") from None
    if isinstance(agent, bool) or not isinstance(agent, int):
        raise KeyFileError(f"{path}: agent_id must be an integer")
    try:
        return AgentKey(agent, secret)
    except KeyFileError as exc:
        raise KeyFileError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Keyring:
    """Every contributor's key, by agent id and by key id."""

    keys: tuple[AgentKey, ...]

    def __post_init__(self) -> None:
        by_agent = {k.agent_id: k for k in self.keys}
        by_id = {k.key_id: k for k in self.keys}
        if len(by_agent) != len(self.keys) or len(by_id) != len(self.keys):
            raise KeyFileError("two keys for one agent, or one key for two agents")
        object.__setattr__(self, "_by_agent", by_agent)
        object.__setattr__(self, "_by_id", by_id)

    def __len__(self) -> int:
        return len(self.keys)

    def by_key_id(self, kid: bytes) -> AgentKey | None:
        return self._by_id.get(bytes(kid))  # type: ignore[attr-defined]

    def of(self, agent_id: int) -> AgentKey | None:
        return self._by_agent.get(agent_id)  # type: ignore[attr-defined]

    @classmethod
    def from_folder(cls, folder: str | Path) -> Keyring:
        folder = Path(folder)
        if not folder.is_dir():
            raise KeyFileError(f"key folder {folder} does not exist")
        paths = sorted(folder.glob("agent-*.key"))
        if not paths:
            raise KeyFileError(f"no agent-*.key files in {folder} (create them: conductor keys)")
        if len(paths) > MAX_KEYS:
            raise KeyFileError(f"{len(paths)} key files exceed the limit of {MAX_KEYS}")
        return cls(tuple(load_key(p) for p in paths))
