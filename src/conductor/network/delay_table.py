"""Delay tables: (N, payload) → mean, p95 and packet reception ratio, stored as data.

A table is a CSV file with ``#`` comment lines (its provenance) and the columns
``n, payload_bytes, mean_ms, p95_ms, prr`` on a grid of N values × payload sizes.
Lookups interpolate linearly in N and in log(payload), extrapolating linearly in N
past the grid and clamping the payload to it. Delays are sampled from the lognormal
with that mean and p95 (right-skewed, always positive).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from conductor.core.errors import ConfigError

Z95 = 1.6448536269514722
COLUMNS = ("n", "payload_bytes", "mean_ms", "p95_ms", "prr")


@dataclass(frozen=True)
class DelayPoint:
    mean_ms: float
    p95_ms: float
    prr: float


@dataclass(frozen=True)
class DelayTable:
    """Grid: ``n`` (I,), ``payload`` (J,) bytes; ``mean``/``p95``/``prr`` (I, J)."""

    n: np.ndarray
    payload: np.ndarray
    mean: np.ndarray
    p95: np.ndarray
    prr: np.ndarray
    provenance: str = ""
    source: str = ""

    def lookup(self, n: float, payload_bytes: float) -> DelayPoint:
        if not np.isfinite(n) or n < 1:
            raise ConfigError(f"the number of active links must be >= 1, got {n}")
        if not np.isfinite(payload_bytes) or payload_bytes < 0:
            raise ConfigError(f"payload must be >= 0 bytes, got {payload_bytes}")
        lp = np.log(np.clip(max(payload_bytes, 1.0), self.payload[0], self.payload[-1]))
        logs = np.log(self.payload)

        def along_payload(values: np.ndarray) -> np.ndarray:  # (I,) at this payload
            if len(logs) == 1:
                return values[:, 0]
            return np.array([np.interp(lp, logs, row) for row in values])

        def along_n(col: np.ndarray) -> float:
            if len(self.n) == 1:
                return float(col[0])
            if n <= self.n[0]:
                return float(col[0])
            if n >= self.n[-1]:  # linear extrapolation from the last segment
                slope = (col[-1] - col[-2]) / (self.n[-1] - self.n[-2])
                return float(col[-1] + slope * (n - self.n[-1]))
            return float(np.interp(n, self.n, col))

        mean = along_n(along_payload(self.mean))
        p95 = max(along_n(along_payload(self.p95)), mean * 1.0001)
        prr = float(np.clip(along_n(along_payload(self.prr)), 0.0, 1.0))
        return DelayPoint(mean, p95, prr)

    def sample(
        self, n: float, payload_bytes: float, rng: np.random.Generator, size: int | None = None
    ) -> np.ndarray:
        """Delays in ms (lognormal matched to the table's mean and p95)."""
        point = self.lookup(n, payload_bytes)
        return lognormal_from_mean_p95(point.mean_ms, point.p95_ms, rng, size)


def lognormal_params(mean: float, p95: float) -> tuple[float, float]:
    """(mu, sigma) of the lognormal whose mean and 95th percentile are given."""
    ratio = np.log(p95 / mean)
    disc = Z95**2 - 2.0 * ratio
    if ratio <= 0 or disc < 0:
        raise ConfigError(
            f"no lognormal has mean {mean} and p95 {p95} (need mean < p95 < 3.87 mean)"
        )
    sigma = Z95 - np.sqrt(disc)
    return float(np.log(mean) - sigma**2 / 2), float(sigma)


def lognormal_from_mean_p95(
    mean: float, p95: float, rng: np.random.Generator, size: int | None = None
) -> np.ndarray:
    mu, sigma = lognormal_params(mean, p95)
    return np.asarray(rng.lognormal(mu, sigma, size))


def load_table(path: str | Path) -> DelayTable:
    """Read and validate a delay-table CSV; any defect is a one-line ConfigError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read delay table {path}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"delay table {path} is not UTF-8 text ({exc.reason})") from exc
    return parse_table(text, str(path))


def parse_table(text: str, source: str = "<table>") -> DelayTable:
    comments = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    body = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    rows = list(csv.reader(body))
    if not rows or tuple(c.strip() for c in rows[0]) != COLUMNS:
        raise ConfigError(f"{source}: header must be {','.join(COLUMNS)}")
    records = []
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != len(COLUMNS):
            raise ConfigError(f"{source}: row {k} has {len(row)} fields, expected {len(COLUMNS)}")
        try:
            values = tuple(float(v) for v in row)
        except ValueError:
            raise ConfigError(f"{source}: row {k} is not numeric: {','.join(row)}") from None
        r_n, r_payload, r_mean, r_p95, r_prr = values
        if not (r_n >= 1 and r_payload >= 1 and 0 < r_mean < r_p95 and 0 <= r_prr <= 1):
            raise ConfigError(
                f"{source}: row {k} needs n >= 1, payload >= 1, 0 < mean < p95, 0 <= prr <= 1"
            )
        records.append(values)
    if not records:
        raise ConfigError(f"{source}: no rows")
    ns = np.unique([r[0] for r in records])
    payloads = np.unique([r[1] for r in records])
    grid = {(r[0], r[1]): r for r in records}
    if len(grid) != len(records) or len(grid) != len(ns) * len(payloads):
        raise ConfigError(f"{source}: rows must form a full n x payload grid without duplicates")
    shape = (len(ns), len(payloads))
    mean = np.zeros(shape)
    p95 = np.zeros(shape)
    prr = np.zeros(shape)
    for i, n in enumerate(ns):
        for j, p in enumerate(payloads):
            _, _, mean[i, j], p95[i, j], prr[i, j] = grid[(n, p)]
            lognormal_params(mean[i, j], p95[i, j])  # validates the pair
    return DelayTable(ns, payloads, mean, p95, prr, "\n".join(comments), source)


def packaged_table(name: str) -> DelayTable:
    """One of the tables shipped in ``conductor/network/data``."""
    ref = resources.files("conductor.network") / "data" / f"{name}.csv"
    return parse_table(ref.read_text(), f"conductor/network/data/{name}.csv")


def format_table(table: DelayTable) -> str:
    lines = ["n,payload_bytes,mean_ms,p95_ms,prr"]
    for i, n in enumerate(table.n):
        for j, p in enumerate(table.payload):
            lines.append(
                f"{n:g},{p:g},{table.mean[i, j]:.2f},{table.p95[i, j]:.2f},{table.prr[i, j]:.3f}"
            )
    header = "".join(f"# {c}\n" for c in table.provenance.splitlines())
    return header + "\n".join(lines) + "\n"
