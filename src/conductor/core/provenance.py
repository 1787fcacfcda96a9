"""Where and when a measurement ran: the fields every benchmark's JSON starts with."""

from __future__ import annotations

import os
import platform
from datetime import date


def provenance() -> dict[str, object]:
    """Date, machine, CPU count and torch threads of this process."""
    import torch

    return {
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
