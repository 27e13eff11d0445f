"""Tables I-IV: measured summaries, their CSV files, and the score against the paper's cells."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engagerl.experiments.paper import TABLE_FILES, TABLES, PaperTable
from engagerl.experiments.protocols import ImpulseResult
from engagerl.io import write_csv_atomic
from engagerl.metrics import Summary, summarize

METRIC_KEYS: tuple[str, ...] = tuple(t.key for t in TABLES)
CSV_COLUMNS = ("duration", "mean", "std", "q25", "q75", "ci_low", "ci_high", "median", "n",
               "censored",
               "paper_mean", "paper_std", "paper_q25", "paper_q75", "mean_in_paper_iqr")


@dataclass(frozen=True)
class TableRow:
    duration: int
    summary: Summary
    censored: int
    """runs that had not recovered to 90 % by the window's end (Table IV only)"""


def paper_table(key: str) -> PaperTable:
    for t in TABLES:
        if t.key == key:
            return t
    raise KeyError(key)


def in_iqr(value: float, table: PaperTable, duration: int) -> bool:
    """Whether a measured mean lies inside the paper's interquartile range (inclusive)."""
    return table.cell(duration, "q25") <= value <= table.cell(duration, "q75")


def measured_tables(impulses: Mapping[int, ImpulseResult], *, seed: int = 0,
                    n_resamples: int = 2000) -> dict[str, list[TableRow]]:
    """The four tables from per-run metrics (one row per duration)."""
    out: dict[str, list[TableRow]] = {k: [] for k in METRIC_KEYS}
    for d in sorted(impulses):
        met = impulses[d].metrics
        for j, key in enumerate(METRIC_KEYS):
            censored = int(np.sum(met["censored"])) if key == "trials_to_90" else 0
            s = summarize(met[key], n_resamples=n_resamples, seed=seed + 97 * d + j)
            out[key].append(TableRow(d, s, censored))
    return out


def write_tables(tables: Mapping[str, Sequence[TableRow]], directory: Path) -> list[Path]:
    """One CSV per table (``duration,mean,std,q25,q75`` first, then the CI and the paper)."""
    paths = []
    for key, rows in tables.items():
        pt = paper_table(key)
        cols: dict[str, list[object]] = {c: [] for c in CSV_COLUMNS}
        for row in rows:
            s = row.summary
            d = row.duration
            has_paper = 1 <= d <= len(pt.rows)
            values: tuple[object, ...] = (
                d, s.mean, s.std, s.q25, s.q75, s.ci_low, s.ci_high, s.median, s.n, row.censored,
                *(pt.cell(d, st) if has_paper else math.nan
                  for st in ("mean", "std", "q25", "q75")),
                int(in_iqr(s.mean, pt, d)) if has_paper else "",
            )
            for c, v in zip(CSV_COLUMNS, values, strict=True):
                cols[c].append(v)
        path = directory / TABLE_FILES[key]
        write_csv_atomic(path, cols)
        paths.append(path)
    return paths


@dataclass(frozen=True)
class TableScore:
    """How close measured table means come to the paper's.

    ``hits``: means inside the paper's interquartile range. ``distance``: root-mean-square of
    (mean - paper mean) / paper std over the cells. ``loss``: the sum over cells of the distance
    outside the interquartile range, in units of its half-width (at least a tenth of the paper's
    std), 0 for a cell inside: the objective the calibration minimises (a hinge, so that many
    cells inside count for more than a few far outside).
    """

    hits: int
    cells: int
    distance: float
    loss: float
    inside: dict[str, tuple[bool, ...]]

    def per_table(self) -> dict[str, int]:
        return {k: int(sum(v)) for k, v in self.inside.items()}


def score_means(means: Mapping[str, Sequence[float]], durations: Sequence[int]) -> TableScore:
    """Score measured means (``means[key][i]`` for ``durations[i]``) against Tables I-IV."""
    hits = cells = 0
    sq = loss = 0.0
    inside: dict[str, tuple[bool, ...]] = {}
    for key in METRIC_KEYS:
        pt = paper_table(key)
        flags = []
        for d, x in zip(durations, means[key], strict=True):
            if not 1 <= d <= len(pt.rows):
                continue
            q25, q75 = pt.cell(d, "q25"), pt.cell(d, "q75")
            mid, half = 0.5 * (q25 + q75), 0.5 * (q75 - q25)
            scale = max(half, 0.1 * pt.cell(d, "std"))
            ok = in_iqr(float(x), pt, d)
            flags.append(ok)
            hits += ok
            cells += 1
            sq += ((float(x) - pt.cell(d, "mean")) / pt.cell(d, "std")) ** 2
            loss += max(0.0, (abs(float(x) - mid) - half) / scale)
        inside[key] = tuple(flags)
    return TableScore(hits, cells, math.sqrt(sq / max(cells, 1)), loss, inside)


def table_means(tables: Mapping[str, Sequence[TableRow]]) -> dict[str, list[float]]:
    return {k: [r.summary.mean for r in rows] for k, rows in tables.items()}
