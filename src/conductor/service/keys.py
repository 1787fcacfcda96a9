"""Per-contributor keys: HMAC-SHA256 secrets or Ed25519 key pairs, one small file each.

``conductor keys --dir DIR --agents 0,1000-1099 [--scheme hmac-sha256|ed25519]`` writes
``DIR/agent-<id>.key`` (JSON: agent id, scheme and the 32-byte secret in hex, created
with mode 0600 and never overwritten unless asked). A contributor reads only its own
file. The two schemes differ in what the edge must hold:

* ``hmac-sha256`` (the default): one shared secret per agent. The edge reads the same
  ``.key`` files, so whoever can read the edge's folder can sign as any contributor.
* ``ed25519``: the ``.key`` file holds the agent's private key and ``agent-<id>.pub``
  (mode 0644) its public key. The edge reads only the ``.pub`` files — it never
  needs a private key, so a copy of its folder signs nothing. Needs the
  ``cryptography`` package (in the ``service`` extra).

A key's id (8 bytes of a domain-separated SHA-256 of the secret, or of the public key)
goes in every message header, so the edge finds the key without trying them all and
tells a spoofed agent id (a valid key of *another* agent) from a forgery (no valid key).

Every file is read with a size cap and strict validation; every failure is a
:class:`KeyFileError` that names the file.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

from conductor.core.errors import ConductorError

KEY_BYTES = 32
KEY_ID_BYTES = 8
MAX_KEY_FILE_BYTES = 4096
MAX_AGENT_ID = 2**32 - 1
MAX_KEYS = 65536
Scheme = Literal["hmac-sha256", "ed25519"]
SCHEMES: tuple[Scheme, ...] = ("hmac-sha256", "ed25519")
TAG_BYTES: dict[str, int] = {"hmac-sha256": 32, "ed25519": 64}


class KeyFileError(ConductorError):
    """A key file or key folder is missing, unreadable or malformed."""


def key_id(secret: bytes, scheme: Scheme = "hmac-sha256") -> bytes:
    """The header's key id: of the HMAC secret, or of the Ed25519 *public* key."""
    domain = b"conductor/key-id/v1" if scheme == "hmac-sha256" else b"conductor/ed25519-id/v1"
    return hashlib.sha256(domain + secret).digest()[:KEY_ID_BYTES]


def _ed25519() -> Any:
    try:
        from cryptography.hazmat.primitives.asymmetric import ed25519
    except ImportError:  # pragma: no cover - the service extra installs it
        raise KeyFileError(
            "Ed25519 keys need the 'cryptography' package (pip install 'conductor[service]')"
        ) from None
    return ed25519


def _check(agent_id: int, material: bytes, scheme: str) -> None:
    if not (isinstance(agent_id, int) and 0 <= agent_id <= MAX_AGENT_ID):
        raise KeyFileError(f"agent id must be an integer in [0, {MAX_AGENT_ID}]")
    if scheme not in SCHEMES:
        raise KeyFileError(f"scheme must be one of {', '.join(SCHEMES)}, got {scheme!r}")
    if not (isinstance(material, bytes) and len(material) == KEY_BYTES):
        raise KeyFileError(f"a key is {KEY_BYTES} bytes")


@dataclass(frozen=True)
class VerifyKey:
    """What the edge checks one agent's tags with: the HMAC secret, or the Ed25519
    public key."""

    agent_id: int
    material: bytes = field(repr=False)
    scheme: Scheme = "hmac-sha256"

    def __post_init__(self) -> None:
        _check(self.agent_id, self.material, self.scheme)
        if self.scheme == "ed25519":
            try:
                self._public  # noqa: B018 - a malformed point fails here, not per frame
            except ValueError as exc:
                raise KeyFileError(f"not an Ed25519 public key ({exc})") from None

    @cached_property
    def key_id(self) -> bytes:
        return key_id(self.material, self.scheme)

    @property
    def tag_bytes(self) -> int:
        return TAG_BYTES[self.scheme]

    @cached_property
    def _public(self) -> Any:
        return _ed25519().Ed25519PublicKey.from_public_bytes(self.material)

    def verify(self, data: bytes | memoryview, tag: bytes | memoryview) -> bool:
        if len(tag) != self.tag_bytes:
            return False
        if self.scheme == "hmac-sha256":
            expected = hmac.new(self.material, data, hashlib.sha256).digest()
            return hmac.compare_digest(expected, bytes(tag))
        from cryptography.exceptions import InvalidSignature

        try:
            self._public.verify(bytes(tag), bytes(data))
        except InvalidSignature:
            return False
        return True


@dataclass(frozen=True)
class AgentKey:
    """What one contributor signs with: the HMAC secret, or the Ed25519 private key
    (its 32-byte seed)."""

    agent_id: int
    secret: bytes = field(repr=False)
    scheme: Scheme = "hmac-sha256"

    def __post_init__(self) -> None:
        _check(self.agent_id, self.secret, self.scheme)

    @cached_property
    def _private(self) -> Any:
        return _ed25519().Ed25519PrivateKey.from_private_bytes(self.secret)

    def verifier(self) -> VerifyKey:
        """The key the edge holds for this agent (derived once: ``seal`` asks for its
        key id on every frame)."""
        return self._verifier

    @cached_property
    def _verifier(self) -> VerifyKey:
        if self.scheme == "hmac-sha256":
            return VerifyKey(self.agent_id, self.secret, self.scheme)
        return VerifyKey(self.agent_id, self._private.public_key().public_bytes_raw(), "ed25519")

    @property
    def key_id(self) -> bytes:
        return self._verifier.key_id

    @property
    def tag_bytes(self) -> int:
        return TAG_BYTES[self.scheme]

    def sign(self, data: bytes) -> bytes:
        if self.scheme == "hmac-sha256":
            return hmac.new(self.secret, data, hashlib.sha256).digest()
        return bytes(self._private.sign(data))

    @classmethod
    def generate(cls, agent_id: int, scheme: Scheme = "hmac-sha256") -> AgentKey:
        return cls(agent_id, secrets.token_bytes(KEY_BYTES), scheme)


def key_path(folder: str | Path, agent_id: int) -> Path:
    return Path(folder) / f"agent-{agent_id}.key"


def public_path(folder: str | Path, agent_id: int) -> Path:
    return Path(folder) / f"agent-{agent_id}.pub"


def _write_json(path: Path, doc: dict, mode: int, overwrite: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, mode)
    except FileExistsError:
        raise KeyFileError(f"{path} exists (pass --overwrite to replace it)") from None
    with os.fdopen(fd, "w") as fh:
        json.dump(doc, fh)


def write_key(folder: str | Path, key: AgentKey, overwrite: bool = False) -> Path:
    """Write one key file (mode 0600), and for Ed25519 its public key (0644);
    KeyFileError if one exists and not ``overwrite``."""
    path = key_path(folder, key.agent_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    pub = public_path(folder, key.agent_id)
    if not overwrite and key.scheme == "ed25519" and pub.exists():
        raise KeyFileError(f"{pub} exists (pass --overwrite to replace it)")
    doc = {"agent_id": key.agent_id, "scheme": key.scheme, "key": key.secret.hex()}
    _write_json(path, doc, 0o600, overwrite)
    if key.scheme == "ed25519":
        public = key.verifier().material.hex()
        doc = {"agent_id": key.agent_id, "scheme": key.scheme, "public": public}
        _write_json(pub, doc, 0o644, overwrite)
    return path


def generate(
    folder: str | Path,
    agent_ids: list[int],
    overwrite: bool = False,
    scheme: Scheme = "hmac-sha256",
) -> list[Path]:
    if len(set(agent_ids)) != len(agent_ids):
        raise KeyFileError("agent ids repeat")
    return [write_key(folder, AgentKey.generate(a, scheme), overwrite) for a in agent_ids]


def _read(path: Path, field_name: str) -> tuple[int, bytes, str]:
    try:
        if path.stat().st_size > MAX_KEY_FILE_BYTES:
            raise KeyFileError(f"{path}: larger than {MAX_KEY_FILE_BYTES} bytes")
        data = json.loads(path.read_text())
        agent, material = data["agent_id"], bytes.fromhex(data[field_name])
        scheme = data.get("scheme", "hmac-sha256")
    except KeyFileError:
        raise
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeyFileError(f"{path}: not a key file ({exc})") from None
    if isinstance(agent, bool) or not isinstance(agent, int):
        raise KeyFileError(f"{path}: agent_id must be an integer")
    return agent, material, scheme


def load_key(path: str | Path) -> AgentKey:
    """A contributor's own key file."""
    path = Path(path)
    agent, secret, scheme = _read(path, "key")
    try:
        return AgentKey(agent, secret, scheme)  # type: ignore[arg-type]
    except KeyFileError as exc:
        raise KeyFileError(f"{path}: {exc}") from None


def load_public(path: str | Path) -> VerifyKey:
    """An Ed25519 public key file (``agent-<id>.pub``)."""
    path = Path(path)
    agent, public, scheme = _read(path, "public")
    if scheme != "ed25519":
        raise KeyFileError(f"{path}: a public key file is for scheme ed25519, not {scheme!r}")
    try:
        return VerifyKey(agent, public, "ed25519")
    except KeyFileError as exc:
        raise KeyFileError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Keyring:
    """Every contributor's verification key, by agent id and by key id (an
    :class:`AgentKey` given here is kept as its :meth:`~AgentKey.verifier`)."""

    keys: tuple[VerifyKey, ...]

    def __post_init__(self) -> None:
        keys = tuple(k.verifier() if isinstance(k, AgentKey) else k for k in self.keys)
        object.__setattr__(self, "keys", keys)
        by_agent = {k.agent_id: k for k in keys}
        by_id = {k.key_id: k for k in keys}
        if len(by_agent) != len(keys) or len(by_id) != len(keys):
            raise KeyFileError("two keys for one agent, or one key for two agents")
        object.__setattr__(self, "_by_agent", by_agent)
        object.__setattr__(self, "_by_id", by_id)

    def __len__(self) -> int:
        return len(self.keys)

    def by_key_id(self, kid: bytes) -> VerifyKey | None:
        return self._by_id.get(bytes(kid))  # type: ignore[attr-defined]

    def of(self, agent_id: int) -> VerifyKey | None:
        return self._by_agent.get(agent_id)  # type: ignore[attr-defined]

    @classmethod
    def from_folder(cls, folder: str | Path) -> Keyring:
        """The HMAC ``agent-*.key`` files and the Ed25519 ``agent-*.pub`` files of a
        folder; an Ed25519 private key file is read for its scheme only, its secret not
        kept (the edge needs none)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise KeyFileError(f"key folder {folder} does not exist")
        private = sorted(folder.glob("agent-*.key"))
        public = sorted(folder.glob("agent-*.pub"))
        if not private and not public:
            raise KeyFileError(
                f"no agent-*.key or agent-*.pub files in {folder} (create them: conductor keys)"
            )
        if len(private) + len(public) > MAX_KEYS:
            raise KeyFileError(f"more than {MAX_KEYS} key files in {folder}")
        keys = [_hmac_verifier(p) for p in private]
        return cls(tuple([k for k in keys if k is not None] + [load_public(p) for p in public]))


def _hmac_verifier(path: Path) -> VerifyKey | None:
    """The edge's key from an HMAC key file; None for an Ed25519 private key file,
    whose secret the edge does not keep (it reads the agent's ``.pub``)."""
    agent, secret, scheme = _read(path, "key")
    if scheme == "ed25519":
        return None
    try:
        return VerifyKey(agent, secret, scheme)  # type: ignore[arg-type]
    except KeyFileError as exc:
        raise KeyFileError(f"{path}: {exc}") from None
