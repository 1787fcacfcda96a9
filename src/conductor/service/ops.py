"""Operations plumbing shared by the service's processes: endpoints on loopback,
structured JSON logs, graceful stop on SIGINT/SIGTERM, bounded run time."""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Any
from urllib.parse import urlparse

from conductor.core.errors import ConfigError

LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")
DEFAULT_UPLINK = "tcp://127.0.0.1:47100"
DEFAULT_DOWNLINK = "tcp://127.0.0.1:47101"


def check_endpoint(endpoint: str, allow_remote: bool = False) -> str:
    """A ZeroMQ ``tcp://host:port`` (or ``ipc://path``) endpoint; any host but the
    loopback needs ``allow_remote`` (the service never binds a wildcard address)."""
    if endpoint.startswith("ipc://") and len(endpoint) > len("ipc://"):
        return endpoint
    url = urlparse(endpoint)
    try:
        port = url.port
    except ValueError:
        port = None
    if url.scheme != "tcp" or not url.hostname or port is None or not 0 < port < 65536:
        raise ConfigError(f"endpoint {endpoint!r} is not tcp://HOST:PORT or ipc://PATH")
    host = url.hostname
    if host in ("0.0.0.0", "*", "::") or host.startswith("*"):
        raise ConfigError(f"endpoint {endpoint!r}: the service never binds a wildcard address")
    if host not in LOOPBACK and not allow_remote:
        raise ConfigError(f"endpoint {endpoint!r} is not on the loopback (pass --allow-remote)")
    return endpoint


@dataclass
class JsonLog:
    """One JSON object per line: ``{"ts": wall time, "component": ..., "event": ...}``."""

    component: str
    stream: IO[str] | None = field(default_factory=lambda: sys.stderr)
    level: str = "info"  # "info" or "quiet" (only warnings and the summary)

    def __call__(self, event: str, warn: bool = False, **fields: Any) -> None:
        if self.stream is None or (self.level == "quiet" and not warn and event != "summary"):
            return
        record = {"ts": round(time.time(), 6), "component": self.component, "event": event}
        record.update({k: jsonable(v) for k, v in fields.items()})
        self.stream.write(json.dumps(record, allow_nan=False, default=str) + "\n")
        self.stream.flush()


def jsonable(v: Any) -> Any:
    """``v`` with NaN/inf as None, numpy scalars as Python ones, tuples as lists."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if hasattr(v, "item"):
        return jsonable(v.item())
    return v


def client_socket(kind: int, endpoint: str, curve=None, **options: int):
    """A connected ZeroMQ socket of ``kind`` (LINGER 0, ``options`` by name, e.g.
    ``SNDHWM=8``), a CurveZMQ client of the edge when ``curve`` names its key folder."""
    import zmq

    sock: zmq.Socket = zmq.Context.instance().socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    for name, value in options.items():
        sock.setsockopt(getattr(zmq, name), value)
    if kind == zmq.SUB:
        sock.setsockopt(zmq.SUBSCRIBE, b"")
    if curve is not None:
        from conductor.service.curve import secure_client

        secure_client(sock, curve)
    sock.connect(endpoint)
    return sock


class StopFlag:
    """Set by SIGINT/SIGTERM (when installed from the main thread), by ``set()``, or
    when the run's time is up: every loop of the service checks it."""

    def __init__(self, seconds: float | None = None, install: bool = True) -> None:
        self._event = threading.Event()
        self.seconds = seconds
        self.deadline = time.monotonic() + seconds if seconds is not None else math.inf
        self.signal: str | None = None
        if install and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signal = signal.Signals(signum).name
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def start_clock(self) -> None:
        """Count the run's ``seconds`` from now (after a slow start-up: models, maps)."""
        if self.seconds is not None:
            self.deadline = time.monotonic() + self.seconds

    def __bool__(self) -> bool:
        return self._event.is_set() or time.monotonic() >= self.deadline

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` (less if stopped or the deadline comes); True if stopped."""
        left = min(seconds, self.deadline - time.monotonic())
        if left > 0:
            self._event.wait(left)
        return bool(self)


def percentiles(values: list[float] | Any, qs=(50, 95, 99)) -> dict[str, float]:
    import numpy as np

    a = np.asarray(list(values) if not hasattr(values, "__array__") else values, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {f"p{q}": math.nan for q in qs} | {"max": math.nan, "mean": math.nan}
    out = {f"p{q}": float(np.percentile(a, q)) for q in qs}
    return out | {"max": float(a.max()), "mean": float(a.mean())}
