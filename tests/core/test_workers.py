"""The worker pool does not outlive its parent: stopped, killed, or left by an error."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conductor.core.errors import ConfigError
from conductor.core.workers import TERMINATED_EXIT, WATCH_PERIOD_S, process_pool

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")

# a parent that prints its pool's worker pid, then waits on a long task
PARENT = textwrap.dedent(
    """
    import os, time
    from conductor.core.workers import process_pool

    with process_pool(1, 1) as pool:
        print(pool.submit(os.getpid).result(), flush=True)
        pool.submit(time.sleep, 120)
        time.sleep(120)
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has stopped running


def _gone_within(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return not _alive(pid)


def _parent_with_worker() -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    assert proc.stdout is not None
    worker = int(proc.stdout.readline())
    assert _alive(worker)
    return proc, worker


def test_sigterm_to_the_parent_stops_its_workers_and_exits_143():
    proc, worker = _parent_with_worker()
    try:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == TERMINATED_EXIT
        assert _gone_within(worker, 5.0)
    finally:
        proc.kill()


def test_workers_exit_when_their_parent_is_killed_outright():
    proc, worker = _parent_with_worker()
    try:
        proc.kill()  # SIGKILL: the parent can do nothing; the worker's watchdog acts
        proc.wait(timeout=30)
        assert _gone_within(worker, 5 * WATCH_PERIOD_S + 5.0)
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)


def test_an_error_in_the_block_terminates_the_workers_and_propagates():
    with pytest.raises(RuntimeError, match="boom"):
        with process_pool(1, 1) as pool:
            worker = pool.submit(os.getpid).result()
            busy = pool.submit(time.sleep, 120)
            raise RuntimeError("boom")
    assert not _alive(worker)
    assert busy.done()


def test_rejects_empty_pools():
    with pytest.raises(ConfigError):
        with process_pool(0, 1):
            pass
