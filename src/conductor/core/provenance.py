"""Where and when a measurement ran: the fields every benchmark's JSON starts with."""

from __future__ import annotations

import json
import os
import platform
from datetime import date
from pathlib import Path

from conductor.core.threads import compute_threads


def provenance() -> dict[str, object]:
    """Date, machine, CPU count, torch threads and BLAS threads of this process."""
    threads = compute_threads()
    return {
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": os.cpu_count(),
        "torch_threads": threads["torch"],
        "blas_threads": threads["blas"],
    }


def write_figures(path: str | Path | None, figures: dict[str, object]) -> dict[str, object]:
    """A benchmark's figures with its provenance first; written as JSON when ``path``
    is given. Returns what was (or would have been) written."""
    out = {**provenance(), **figures}
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as fh:
            json.dump(out, fh, indent=2)
    return out
