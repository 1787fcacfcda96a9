"""One budget for every compute thread pool a process runs.

``--threads N`` means N threads for everything this process computes with, not only
torch's intra-op pool. numpy's OpenBLAS starts one thread per core and keeps its
helpers spinning for a while after each small matrix product (the LiDAR caster's and
the pillar code's many small ``@``), so a process told to use one thread took about
two cores: a closed-loop run spent 215 s of CPU in 124 s of wall clock. Two such
workers on a two-core machine steal each other's core; held to one BLAS thread each,
a two-worker matrix ran 1.97x faster with the same results (``docs/benchmarks.md``,
"Thread budget").
"""

from __future__ import annotations

import os

from conductor.core.errors import ConfigError

# read by each BLAS / OpenMP library when it loads: a library loaded after the call
# (scipy's own OpenBLAS, with its first ``scipy.linalg`` use) and child processes
ENV_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def set_compute_threads(threads: int) -> None:
    """Hold torch's intra-op pool and every BLAS pool, loaded now or later, to
    ``threads`` each."""
    if threads < 1:
        raise ConfigError(f"threads must be >= 1, not {threads}")
    import torch
    from threadpoolctl import threadpool_limits

    for name in ENV_VARS:
        os.environ[name] = str(threads)
    torch.set_num_threads(threads)
    # the libraries already loaded; applied on construction and kept (no ``with``)
    threadpool_limits(limits=threads, user_api="blas")


def compute_threads() -> dict[str, int]:
    """This process's torch threads and the most threads any loaded BLAS pool may use
    (0 when no BLAS library is loaded)."""
    import torch
    from threadpoolctl import threadpool_info

    blas = [p["num_threads"] for p in threadpool_info() if p.get("user_api") == "blas"]
    return {"torch": torch.get_num_threads(), "blas": max(blas, default=0)}
