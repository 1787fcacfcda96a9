"""A process pool of spawned torch workers that does not outlive its parent.

``ProcessPoolExecutor`` leaves its workers running when the parent is stopped: the
default SIGTERM handler ends the parent without any clean-up, and a worker in the
middle of a task (a closed-loop run takes minutes) only notices at its next task.
:func:`process_pool` closes both holes:

- in the parent, SIGTERM raises :class:`SystemExit` (143) while the pool is open, so a
  ``kill`` or a CI timeout unwinds like Ctrl-C; on any exception leaving the block the
  pending tasks are cancelled and the pool's workers terminated before it re-raises;
- in each worker, SIGINT is ignored (the parent handles Ctrl-C for the whole group),
  and a watchdog thread exits the worker within ``WATCH_PERIOD_S`` of its parent's
  death, even a SIGKILL the parent could not act on.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

from conductor.core.errors import ConfigError
from conductor.core.threads import set_compute_threads

WATCH_PERIOD_S = 1.0
TERMINATED_EXIT = 128 + signal.SIGTERM


def init_worker(threads: int, parent_pid: int | None = None) -> None:
    """Set up one worker: ``threads`` compute threads (torch's and numpy's BLAS pools),
    and (in a pool) the parent watchdog."""
    set_compute_threads(threads)
    if parent_pid is None:  # this process runs the tasks itself
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watchdog = threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="parent-watchdog", daemon=True
    )
    watchdog.start()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(WATCH_PERIOD_S)
        if os.getppid() != parent_pid:  # re-parented: the parent is gone
            os._exit(TERMINATED_EXIT)


def _terminated(signum: int, frame: Any) -> None:
    raise SystemExit(TERMINATED_EXIT)


@contextmanager
def process_pool(workers: int, threads: int) -> Iterator[ProcessPoolExecutor]:
    """``workers`` spawned processes with ``threads`` compute threads each (see module)."""
    if workers < 1 or threads < 1:
        raise ConfigError("workers and threads must be >= 1")
    before = set(multiprocessing.active_children())
    ctx = multiprocessing.get_context("spawn")  # torch and fork do not mix
    pool = ProcessPoolExecutor(
        workers, ctx, initializer=init_worker, initargs=(threads, os.getpid())
    )
    on_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if on_main else None
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for child in set(multiprocessing.active_children()) - before:
            child.terminate()
        for child in set(multiprocessing.active_children()) - before:
            child.join(timeout=5.0)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, previous)
