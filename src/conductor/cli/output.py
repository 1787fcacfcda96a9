"""What every command shares: consoles, progress bars, ``--json`` files, seed lists."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from conductor.core.errors import ConductorError

# Wide enough for every table when output goes to a file or a pipe (no terminal width).
console = Console(width=None if sys.stdout.isatty() else 160)
err_console = Console(stderr=True)


class CliError(ConductorError):
    """A bad command-line value."""


def progress() -> Progress:
    """A transient progress bar on stderr."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )


@dataclass
class ProgressLines:
    """Progress as plain lines, for a run whose stderr is a file (the bar draws nothing
    there): a line when a phase ends, and otherwise at most one per ``every_s``."""

    every_s: float = 60.0
    clock: Callable[[], float] = time.monotonic
    _start: float | None = None
    _last: float = float("-inf")

    def line(self, label: str, done: int, total: int) -> str | None:
        now = self.clock()
        if self._start is None:
            self._start = now
        if done < total and now - self._last < self.every_s:
            return None
        self._last = now
        return f"{label}: {done}/{total} ({(now - self._start) / 60:.1f} min)"


def write_json(path: Path, payload: dict[str, Any]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2) + "\n")
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror}") from exc


def int_list(text: str, option: str = "--seeds") -> tuple[int, ...]:
    """Comma-separated integers of ``option``; a one-line error naming the option."""
    try:
        values = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise CliError(f"{option} must be integers separated by commas, got {text!r}") from None
    if not values:
        raise CliError(f"{option} is empty")
    if any(not 0 <= v < 2**32 for v in values):
        raise CliError(f"{option} values must lie in [0, 2**32), got {text!r}")
    return values


def figure_table(title: str, columns: list[str], rows: list[list[str]]) -> Table:
    """A table whose first column is left-aligned and the others right-aligned."""
    table = Table(title=title)
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    return table


RUN_LABELS = {
    "updates": "updates",
    "skipped_cycles": "cycles with nothing to publish (no RSU message and no CAV to fuse)",
    "cycles_without_rsu": "cycles published without the RSU's message (its CAVs fused)",
    "unsupported_boxes": "uplinked boxes left out: their sender's PSM does not support them",
    "n_agents_mean": "cooperating agents N, mean",
    "k_cav_mean": "K*_cav, mean",
    "edge_mean_ms": "edge compute, mean ms",
    "edge_p95_ms": "edge compute, p95 ms",
    "edge_over_deadline_pct": "edge > D, % of updates",
    "aoi_mean_ms": "AoI, mean ms",
    "aoi_p95_ms": "AoI, p95 ms",
    "skew_mean_ms": "age the fused CAVs add (sense skew), mean ms",
    "compliance_pct": "AoI <= 300 ms, %",
    "own_bound_compliance_pct": "AoI <= tightest recipient's bound, %",
    "deadline_mean_ms": "compute target D, mean ms",
    "recall": "recall @1.5 m",
    "rsu_occluded_recall": "RSU-occluded recall @1.5 m",
    "det_rsu_occluded_recall": "RSU-occluded recall, detections",
    "tracks_mean": "tracks M, mean",
    "fresh_mean": "fresh predictions, mean",
    "payload_mean_bytes": "world model, mean bytes",
    "m_hat_err_p50": "|M̂ − M| p50 (planned)",
    "m_hat_err_p95": "|M̂ − M| p95 (planned)",
    "m_hat_paper_err_p50": "|M̂ − M| p50, paper ρ̄K",
    "m_hat_paper_err_p95": "|M̂ − M| p95, paper ρ̄K",
    "m_hat_union_err_p50": "|M̂ − M| p50, union",
    "m_hat_union_err_p95": "|M̂ − M| p95, union",
}


def print_runs(title: str, summaries: dict[str, dict]) -> None:
    """Policies side by side, one row per run figure."""
    rows = [
        [label, *(f"{s.get(key, float('nan')):.2f}" for s in summaries.values())]
        for key, label in RUN_LABELS.items()
    ]
    console.print(figure_table(title, ["figure", *summaries], rows))
