"""``--threads`` holds torch's and numpy's BLAS pools, here and in pool workers."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from conductor.core.errors import ConfigError
from conductor.core.threads import ENV_VARS, compute_threads, set_compute_threads
from conductor.core.workers import process_pool


@pytest.fixture
def restore_threads(monkeypatch):
    for name in ENV_VARS:  # set_compute_threads writes them; monkeypatch restores them
        monkeypatch.setenv(name, os.environ.get(name, ""))
    torch_before = torch.get_num_threads()
    blas_before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    yield
    torch.set_num_threads(torch_before)
    if blas_before:
        threadpool_limits(limits=max(blas_before), user_api="blas")


def test_set_compute_threads_holds_torch_and_blas(restore_threads):
    assert np.ones((4, 4)) @ np.ones((4, 4)) is not None  # numpy's BLAS is loaded
    set_compute_threads(1)
    assert compute_threads() == {"torch": 1, "blas": 1}
    set_compute_threads(2)
    assert compute_threads() == {"torch": 2, "blas": 2}


def test_set_compute_threads_rejects_an_empty_budget(restore_threads):
    with pytest.raises(ConfigError, match="threads"):
        set_compute_threads(0)


def test_pool_workers_run_under_the_budget():
    # a spawned worker starts with numpy's default (one BLAS thread per core)
    with process_pool(1, 1) as pool:
        assert pool.submit(compute_threads).result() == {"torch": 1, "blas": 1}


def _threads_after_loading_scipy() -> dict[str, int]:
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS, after the budget)

    return compute_threads()


def test_a_blas_loaded_after_the_budget_keeps_it():
    with process_pool(1, 1) as pool:
        assert pool.submit(_threads_after_loading_scipy).result() == {"torch": 1, "blas": 1}
