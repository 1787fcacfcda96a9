"""Optional confidentiality: ZeroMQ CURVE (CurveZMQ, Curve25519 + XSalsa20-Poly1305)
on the uplink and the downlink.

``conductor keys --dir DIR --curve`` writes the edge's long-term key pair,
``DIR/edge.curve`` (public and secret, mode 0600; only ``serve`` reads it) and
``DIR/edge.curve.pub`` (public only: what contributors and recipients are given). With
``--curve DIR`` the edge's sockets are CURVE servers and every client connects with a
fresh key pair of its own and the edge's public key: the traffic is encrypted and a
client that does not know the edge's public key cannot talk to it. Who a contributor
is stays the envelope's business (HMAC, ``envelope``); CURVE adds secrecy, not identity.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from conductor.service.keys import MAX_KEY_FILE_BYTES, KeyFileError

SERVER_FILE = "edge.curve"
PUBLIC_FILE = "edge.curve.pub"


def write_server_keys(folder: str | Path, overwrite: bool = False) -> tuple[Path, Path]:
    import zmq

    if not zmq.has("curve"):
        raise KeyFileError("this libzmq has no CURVE support")
    public, secret = zmq.curve_keypair()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in (
        (SERVER_FILE, {"public": public.decode(), "secret": secret.decode()}),
        (PUBLIC_FILE, {"public": public.decode()}),
    ):
        path = folder / name
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            fd = os.open(path, flags, 0o600 if name == SERVER_FILE else 0o644)
        except FileExistsError:
            raise KeyFileError(f"{path} exists (pass --overwrite to replace it)") from None
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh)
        paths.append(path)
    return paths[0], paths[1]


def _read(path: Path, fields: tuple[str, ...]) -> list[bytes]:
    try:
        if path.stat().st_size > MAX_KEY_FILE_BYTES:
            raise KeyFileError(f"{path}: larger than {MAX_KEY_FILE_BYTES} bytes")
        data = json.loads(path.read_text())
        out = [data[f].encode("ascii") for f in fields]
    except KeyFileError:
        raise
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeyFileError(f"{path}: not a CURVE key file ({exc})") from None
    if any(len(k) != 40 for k in out):
        raise KeyFileError(f"{path}: a CURVE key is 40 Z85 characters")
    return out


def secure_server(sock, folder: str | Path) -> None:
    """Make ``sock`` (the edge's PULL or PUB) a CURVE server."""
    public, secret = _read(Path(folder) / SERVER_FILE, ("public", "secret"))
    sock.curve_server = True
    sock.curve_publickey = public
    sock.curve_secretkey = secret


def secure_client(sock, folder: str | Path) -> None:
    """Make ``sock`` a CURVE client of the edge whose public key is in ``folder``."""
    import zmq

    (server,) = _read(Path(folder) / PUBLIC_FILE, ("public",))
    public, secret = zmq.curve_keypair()
    sock.curve_serverkey = server
    sock.curve_publickey = public
    sock.curve_secretkey = secret
