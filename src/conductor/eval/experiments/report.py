"""Write a reproduction report: Markdown with each result next to the paper's, CSV, PNG, JSON."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from conductor.eval.experiments.figures import plot
from conductor.eval.experiments.result import ExperimentResult


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def columns(rows: list[dict[str, Any]]) -> list[str]:
    """Every key of ``rows``, in the order first seen (rows of different kinds differ)."""
    return list(dict.fromkeys(k for r in rows for k in r))


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = columns(rows)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


def _table(rows: list[dict[str, Any]], most: int) -> list[str]:
    """A Markdown table of the first ``most`` of ``rows`` (every key a column)."""
    keys = columns(rows)
    lines = ["| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
    for r in rows[:most]:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")) for k in keys) + " |")
    if len(rows) > most:
        lines.append(f"| … {len(rows) - most} more rows in the CSV |")
    return [*lines, ""]


def write_report(results: dict[str, ExperimentResult], out: Path, meta: dict[str, Any]) -> Path:
    """``out``/report.md plus <name>.csv and <name>.png per result and results.json."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Conductor reproduction report",
        "",
        *(f"- {k}: {_fmt(v)}" for k, v in meta.items()),
        "",
    ]
    for res in results.values():
        write_csv(res.rows, out / f"{res.name}.csv")
        picture = plot(res, out / f"{res.name}.png")
        lines += [f"## {res.title}", ""]
        lines += ["| figure | this run | paper |", "| --- | ---: | ---: |"]
        for key, value in res.summary.items():
            lines.append(f"| {key} | {_fmt(value)} | {_fmt(res.paper.get(key, float('nan')))} |")
        lines.append("")
        if res.rows:
            lines += _table(res.rows, 40)
        for title, rows in res.tables.items():
            lines += [f"### {title}", "", *_table(rows, len(rows))]
        lines += [f"- {n}" for n in res.notes]
        lines.append(f"- data: [{res.name}.csv]({res.name}.csv)")
        if picture is not None:
            lines += ["", f"![{res.name}]({picture.name})"]
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    blob = {
        "meta": meta,
        "results": {
            n: {
                "title": r.title,
                "summary": r.summary,
                "paper": r.paper,
                "rows": r.rows,
                "notes": r.notes,
                "tables": r.tables,
            }
            for n, r in results.items()
        },
    }
    (out / "results.json").write_text(json.dumps(_json_safe(blob), indent=1) + "\n")
    return path
