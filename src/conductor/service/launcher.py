"""Start a whole locale as processes: the edge, its recipients, one process per contributor.

Used by ``conductor live`` and ``conductor contribute --all`` and by the service
benchmark. Every child is a ``conductor`` command of its own (``python -m
conductor.cli``), gets its summary written to ``--json`` in the run folder and is
stopped with SIGTERM (SIGKILL after a grace period): every loop is bounded in time.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from conductor.core.errors import ConductorError


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "conductor.cli", *args]


@dataclass
class Child:
    name: str
    argv: list[str]
    json_path: Path
    log_path: Path
    proc: subprocess.Popen | None = None
    nice: int = 0  # added niceness (the contributors stand for other machines)

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        nice = self.nice
        self.proc = subprocess.Popen(
            [*self.argv, "--json", str(self.json_path)],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=(lambda: os.nice(nice)) if nice else None,
        )  # fmt: skip
        log.close()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.alive:
            self.proc.send_signal(sig)  # type: ignore[union-attr]

    def kill(self) -> None:
        if self.alive:
            self.proc.kill()  # type: ignore[union-attr]
            self.proc.wait(5)  # type: ignore[union-attr]

    def wait(self, timeout: float) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(5)

    def summary(self) -> dict | None:
        try:
            return json.loads(self.json_path.read_text())
        except (OSError, ValueError):
            return None


@dataclass
class Locale:
    """The processes of one service run, all on loopback ports chosen here."""

    folder: Path
    uplink: str = ""
    downlink: str = ""
    children: list[Child] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.uplink = self.uplink or f"tcp://127.0.0.1:{free_port()}"
        self.downlink = self.downlink or f"tcp://127.0.0.1:{free_port()}"

    def add(self, name: str, *args: str, nice: int = 0) -> Child:
        child = Child(
            name, command(*args), self.folder / f"{name}.json", self.folder / f"{name}.log",
            nice=nice,
        )  # fmt: skip
        self.children.append(child)
        return child

    def serve(self, *args: str) -> Child:
        return self.add(
            "edge", "serve", "--uplink", self.uplink, "--downlink", self.downlink, *args
        )

    def listen(self, name: str = "listener", *args: str, nice: int = 0) -> Child:
        return self.add(name, "listen", "--downlink", self.downlink, *args, nice=nice)

    def contribute(self, agent: int, *args: str, name: str | None = None, nice: int = 0) -> Child:
        return self.add(
            name or f"agent-{agent}", "contribute", "--agent", str(agent),
            "--uplink", self.uplink, "--downlink", self.downlink, *args, nice=nice,
        )  # fmt: skip

    def stop_all(self, grace_s: float = 20.0) -> None:
        for c in self.children:
            c.stop()
        deadline = time.monotonic() + grace_s
        for c in self.children:
            c.wait(max(0.1, deadline - time.monotonic()))


def wait_for(path: Path, what: str, timeout_s: float, child: Child | None = None) -> None:
    """Wait until ``path`` exists (a child's ready file); ConductorError on timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return
        if child is not None and not child.alive:
            raise ConductorError(f"{what} exited before it was ready (see {child.log_path})")
        time.sleep(0.1)
    raise ConductorError(f"{what} not ready after {timeout_s:g} s")


def epoch_now(period_s: float = 0.1) -> float:
    """The current sense-grid tick, a shared epoch for the contributors."""
    return math.floor(time.time() / period_s) * period_s


def terminate_on_signal(locale: Locale) -> None:
    """Forward SIGINT/SIGTERM to the children (the launcher then collects summaries)."""

    def handler(signum, _frame):
        for c in locale.children:
            c.stop()
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True
