"""Scores over several seeds: how much of a reproduction's score is its seed.

The calibration fits the open settings to the 40 cells of Tables I-IV, so a reproduction at any
seed is scored on the calibration's own targets; only its random streams are new. What a seed
changes is the sampling of 50 runs per condition. :func:`score_seeds` runs every protocol at each
seed (no figures) and reports, per seed, the cells whose mean lies inside the paper's IQR (per
table), the medians inside it, the overlap of our IQR with the paper's, the ratio of our standard
deviation to the paper's, and the claims that pass; :func:`expected_spread` resamples the runs
pooled over all seeds (the configuration's large-sample distribution) into 50-run reproductions,
which gives the spread of the score that the sampling alone explains.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from engagerl.errors import UsageError
from engagerl.experiments import claims as claims_mod
from engagerl.experiments.paper import TABLES, PaperTable
from engagerl.experiments.protocols import (
    ImpulseResult,
    StepResult,
    TcdsResult,
    run_impulses,
    run_noise_sweep,
    run_steps,
    run_tcds,
)
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.experiments.tables import METRIC_KEYS, TableScore, score_means
from engagerl.metrics import PERCENTILE_METHOD
from engagerl.task import TaskConfig

MAX_SEEDS = 1000


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` -> 0..9, ``"0,3,7"`` -> [0, 3, 7], ``"0-4,10"`` -> 0..4 and 10."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        a, sep, b = part.partition("-")
        try:  # (only the numbers: a UsageError is a ValueError too)
            lo, hi = (int(a), int(b)) if sep and a else (int(part), int(part))
        except ValueError:
            raise UsageError(f"--seeds {text!r}: expected seeds like 0-9 or 0,3,7 "
                             "(non-negative integers)") from None
        if hi < lo:
            raise UsageError(f"--seeds {text!r}: range {part} runs backwards")
        if len(out) + hi - lo + 1 > MAX_SEEDS:  # before the list is made
            raise UsageError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds")
        out.extend(range(lo, hi + 1))
    if not out or min(out) < 0:
        raise UsageError(f"--seeds {text!r}: expected seeds like 0-9 or 0,3,7 "
                         "(non-negative integers)")
    if len(set(out)) != len(out):
        raise UsageError(f"--seeds {text!r} names a seed twice")
    if len(out) > MAX_SEEDS:
        raise UsageError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds")
    return out


@dataclass
class ProtocolRuns:
    """The runs behind every artefact at one seed."""

    tcds: TcdsResult
    fig2: StepResult
    step: StepResult
    impulses: dict[int, ImpulseResult]
    sweep: dict[float, ImpulseResult]


def run_protocols(exp: HeadposeExperiment, *, seed: int, runs: int, tcds_runs: int
                  ) -> ProtocolRuns:
    """Every protocol of the paper (Fig. 1, Figs. 2-3, Tables I-IV and Fig. 5, Fig. 6)."""
    return ProtocolRuns(
        tcds=run_tcds(runs=tcds_runs, seed=seed, task=TaskConfig()),
        fig2=run_steps(exp, runs=1, seed=seed, count=2, protocol="fig2"),
        step=run_steps(exp, runs=runs, seed=seed),
        impulses=run_impulses(exp, exp.durations, runs=runs, seed=seed),
        sweep=run_noise_sweep(exp, exp.noise_levels, runs=runs, seed=seed),
    )


def check_claims(exp: HeadposeExperiment, pr: ProtocolRuns) -> list[claims_mod.ClaimCheck]:
    return claims_mod.check_all(pr.tcds, pr.fig2, pr.step, pr.impulses, pr.sweep, exp)


@dataclass(frozen=True)
class CellStats:
    """mean, std (n - 1), q25, median, q75 of one metric at one duration (MATLAB quartiles)."""

    mean: float
    std: float
    q25: float
    median: float
    q75: float

    @classmethod
    def of(cls, x: np.ndarray) -> CellStats:
        x = np.asarray(x, dtype=np.float64)
        q25, q50, q75 = np.percentile(x, [25.0, 50.0, 75.0], method=PERCENTILE_METHOD)
        return cls(float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0,
                   float(q25), float(q50), float(q75))


def cell_stats(impulses: Mapping[int, ImpulseResult]) -> dict[str, list[CellStats]]:
    """Per table, one :class:`CellStats` per duration (sorted)."""
    return {k: [CellStats.of(impulses[d].metrics[k]) for d in sorted(impulses)]
            for k in METRIC_KEYS}


def iqr_overlap(lo: float, hi: float, p_lo: float, p_hi: float) -> float:
    """Overlap of two interquartile ranges: length of the intersection over that of the union.

    A degenerate range (q25 = q75, e.g. Table IV at D = 1 in the paper) counts 1 when its point
    lies inside the other range and 0 otherwise.
    """
    if hi - lo <= 0.0 or p_hi - p_lo <= 0.0:
        if hi - lo <= 0.0 and p_hi - p_lo <= 0.0:
            return 1.0 if lo == p_lo else 0.0
        point, a, b = (lo, p_lo, p_hi) if hi - lo <= 0.0 else (p_lo, lo, hi)
        return 1.0 if a <= point <= b else 0.0
    inter = max(0.0, min(hi, p_hi) - max(lo, p_lo))
    return inter / (max(hi, p_hi) - min(lo, p_lo))


@dataclass(frozen=True)
class DistributionScore:
    """How our distributions, not only our means, compare with the paper's, per table."""

    medians_in_iqr: dict[str, int]
    overlap: dict[str, tuple[float, ...]]
    """per cell, :func:`iqr_overlap` of our IQR with the paper's"""
    std_ratio: dict[str, tuple[float, ...]]
    """per cell, our std / the paper's"""

    def mean_overlap(self, key: str) -> float:
        return float(np.mean(self.overlap[key]))

    def std_ratio_median(self, key: str) -> float:
        return float(np.median(self.std_ratio[key]))

    @property
    def medians_total(self) -> int:
        return sum(self.medians_in_iqr.values())


def _paper(key: str) -> PaperTable:
    return next(t for t in TABLES if t.key == key)


def distribution_score(cells: Mapping[str, Sequence[CellStats]], durations: Sequence[int]
                       ) -> DistributionScore:
    med: dict[str, int] = {}
    ov: dict[str, tuple[float, ...]] = {}
    sr: dict[str, tuple[float, ...]] = {}
    for key in METRIC_KEYS:
        pt = _paper(key)
        m, o, s = 0, [], []
        for d, c in zip(durations, cells[key], strict=True):
            if not 1 <= d <= len(pt.rows):
                continue
            q25, q75 = pt.cell(d, "q25"), pt.cell(d, "q75")
            m += q25 <= c.median <= q75
            o.append(iqr_overlap(c.q25, c.q75, q25, q75))
            s.append(c.std / pt.cell(d, "std"))
        med[key], ov[key], sr[key] = m, tuple(o), tuple(s)
    return DistributionScore(med, ov, sr)


@dataclass(frozen=True)
class SeedOutcome:
    seed: int
    cells: dict[str, list[CellStats]]
    score: TableScore
    dist: DistributionScore
    claims: tuple[claims_mod.ClaimCheck, ...]

    @property
    def claims_passed(self) -> int:
        return sum(c.passed for c in self.claims)


def evaluate_seed(exp: HeadposeExperiment, seed: int, *, runs: int, tcds_runs: int
                  ) -> tuple[SeedOutcome, ProtocolRuns]:
    pr = run_protocols(exp, seed=seed, runs=runs, tcds_runs=tcds_runs)
    durations = sorted(pr.impulses)
    cells = cell_stats(pr.impulses)
    score = score_means({k: [c.mean for c in v] for k, v in cells.items()}, durations)
    return (SeedOutcome(seed, cells, score, distribution_score(cells, durations),
                        tuple(check_claims(exp, pr))), pr)


def run_matrix(impulses: Mapping[int, ImpulseResult]) -> np.ndarray:
    """Per run, its 40 metric values: runs x (tables x durations), tables in METRIC_KEYS order."""
    ds = sorted(impulses)
    return np.stack([impulses[d].metrics[k] for k in METRIC_KEYS for d in ds], axis=1)


@dataclass(frozen=True)
class SpreadResult:
    """The score of 50-run reproductions drawn from the pooled runs (the sampling alone)."""

    pooled_runs: int
    draws: int
    runs: int
    pooled_hits: int
    pooled_per_table: dict[str, int]
    hits: np.ndarray
    """total means inside the IQR of each resampled reproduction"""
    per_table: dict[str, np.ndarray]


def expected_spread(matrix: np.ndarray, durations: Sequence[int], *, runs: int,
                    draws: int = 2000, seed: int = 0) -> SpreadResult:
    """Resample ``runs`` whole runs (all 40 cells together, as the common random numbers of
    one reproduction tie them) from ``matrix`` (pooled runs x 40), ``draws`` times, and score
    each resample's means."""
    rng = np.random.default_rng(seed)
    n = matrix.shape[0]
    nd = len(durations)

    def score_of(mean_row: np.ndarray) -> TableScore:
        means = {k: mean_row[i * nd:(i + 1) * nd].tolist() for i, k in enumerate(METRIC_KEYS)}
        return score_means(means, durations)

    pooled = score_of(matrix.mean(axis=0))
    hits = np.empty(draws, dtype=np.int64)
    per = {k: np.empty(draws, dtype=np.int64) for k in METRIC_KEYS}
    for b in range(draws):
        s = score_of(matrix[rng.integers(0, n, size=runs)].mean(axis=0))
        hits[b] = s.hits
        for k, v in s.per_table().items():
            per[k][b] = v
    return SpreadResult(n, draws, runs, pooled.hits, pooled.per_table(), hits, per)


def min_median_max(values: Sequence[float]) -> tuple[float, float, float]:
    x = np.asarray(values, dtype=np.float64)
    return float(x.min()), float(np.median(x)), float(x.max())


def fmt_mmm(values: Sequence[float], digits: int = 0) -> str:
    lo, med, hi = min_median_max(values)
    f = f"{{:.{digits}f}}"
    med_s = f.format(med) if digits or float(med).is_integer() else f"{med:.1f}"
    return f"{f.format(lo)} / {med_s} / {f.format(hi)}"


def quantiles(values: np.ndarray, qs: Sequence[float] = (5.0, 50.0, 95.0)) -> list[float]:
    return [float(x) for x in np.percentile(values, list(qs))]




# ---------------------------------------------------------------------------------------
# Several seeds: the distribution of the score, beside what the sampling alone explains.
TABLE_LABELS = {"engagement_mad": "I", "param_mad": "II", "max_deviation": "III",
                "trials_to_90": "IV"}


@dataclass(frozen=True)
class SeedsSummary:
    outcomes: tuple[SeedOutcome, ...]
    spread: SpreadResult

    @property
    def seeds(self) -> list[int]:
        return [o.seed for o in self.outcomes]

    def hits(self) -> list[int]:
        return [o.score.hits for o in self.outcomes]

    def claims(self) -> list[int]:
        return [o.claims_passed for o in self.outcomes]

    def medians(self) -> list[int]:
        return [o.dist.medians_total for o in self.outcomes]

    def headline(self) -> str:
        lo, q50, hi = quantiles(self.spread.hits)
        return (f"over {len(self.outcomes)} seeds: means inside the paper's IQR "
                f"(min / median / max) {fmt_mmm(self.hits())} of 40 "
                f"({self.spread.runs}-run sampling alone: "
                f"5-95 % {lo:g}-{hi:g}, median {q50:g}); claims {fmt_mmm(self.claims())} "
                f"of {len(self.outcomes[0].claims)}; medians inside the IQR "
                f"{fmt_mmm(self.medians())} of 40")

    def csv_columns(self) -> dict[str, list[object]]:
        cols: dict[str, list[object]] = {"seed": [], "hits": []}
        for label in TABLE_LABELS.values():
            cols[f"table_{label}"] = []
        cols["medians_in_iqr"] = []
        cols["claims_passed"] = []
        for c in self.outcomes[0].claims:
            cols[c.id] = []
        for label in TABLE_LABELS.values():
            cols[f"iqr_overlap_{label}"] = []
            cols[f"std_ratio_{label}"] = []
        for o in self.outcomes:
            cols["seed"].append(o.seed)
            cols["hits"].append(o.score.hits)
            for key, label in TABLE_LABELS.items():
                cols[f"table_{label}"].append(o.score.per_table()[key])
                cols[f"iqr_overlap_{label}"].append(round(o.dist.mean_overlap(key), 4))
                cols[f"std_ratio_{label}"].append(round(o.dist.std_ratio_median(key), 4))
            cols["medians_in_iqr"].append(o.dist.medians_total)
            cols["claims_passed"].append(o.claims_passed)
            for c in o.claims:
                cols[c.id].append(int(c.passed))
        return cols

    def render(self, runs: int) -> list[str]:
        n = len(self.outcomes)
        sp = self.spread
        q = quantiles(sp.hits)
        per_table_pooled = ", ".join(f"{TABLE_LABELS[k]} {v}" for k, v in
                                     sp.pooled_per_table.items())
        lines = [
            "## Scores over seeds", "",
            "The calibration chose its settings to put these 40 cell means inside the paper's "
            "interquartile ranges and to make these claims hold: every seed is scored on the "
            "calibration's own targets, and only its random streams are new. What the spread "
            f"below measures is the sampling of {runs} runs per condition. Seeds "
            f"{', '.join(map(str, self.seeds))} ({n} in all).", "",
            f"Expected from the sampling alone: {sp.draws} reproductions of {sp.runs} runs each, "
            f"resampled (whole runs, all 40 cells together) from the {sp.pooled_runs} runs "
            f"pooled over these seeds, the configuration's large-sample distribution; its means "
            f"put {sp.pooled_hits}/40 inside the IQR ({per_table_pooled}).", "",
            "| score | min / median / max over seeds | sampling alone: 5 % / median / 95 % |",
            "|---|---|---|",
            f"| means inside the paper's IQR (of 40) | {fmt_mmm(self.hits())} | "
            f"{q[0]:g} / {q[1]:g} / {q[2]:g} |",
        ]
        for key, label in TABLE_LABELS.items():
            vals = [o.score.per_table()[key] for o in self.outcomes]
            qk = quantiles(sp.per_table[key])
            lines.append(f"| Table {label} (of 10) | {fmt_mmm(vals)} | "
                         f"{qk[0]:g} / {qk[1]:g} / {qk[2]:g} |")
        lines += [
            f"| medians inside the paper's IQR (of 40) | {fmt_mmm(self.medians())} | |",
            f"| claims that pass (of {len(self.outcomes[0].claims)}) | "
            f"{fmt_mmm(self.claims())} | |", "",
            "Each claim: " + ", ".join(
                f"{c.id} {sum(o.claims[i].passed for o in self.outcomes)}/{n}"
                for i, c in enumerate(self.outcomes[0].claims)) + " seeds.", "",
            "Distributions, median over seeds (IQR overlap: length of the intersection of our "
            "interquartile range with the paper's over that of their union, mean over the "
            "cells; std ratio: median over the cells of our std / the paper's):", "",
            "| table | IQR overlap | std ratio ours / paper |", "|---|---|---|",
        ]
        for key, label in TABLE_LABELS.items():
            ov = float(np.median([o.dist.mean_overlap(key) for o in self.outcomes]))
            sr = float(np.median([o.dist.std_ratio_median(key) for o in self.outcomes]))
            lines.append(f"| {label} | {ov:.2f} | {sr:.2f} |")
        lines += ["", "| seed | means in IQR | I | II | III | IV | medians in IQR | claims | "
                      "failing |", "|---|---|---|---|---|---|---|---|---|"]
        for o in self.outcomes:
            per = o.score.per_table()
            failing = ", ".join(c.id for c in o.claims if not c.passed) or "none"
            lines.append(f"| {o.seed} | {o.score.hits} | "
                         + " | ".join(str(per[k]) for k in TABLE_LABELS)
                         + f" | {o.dist.medians_total} | {o.claims_passed} | {failing} |")
        lines.append("")
        return lines


def score_seeds(exp: HeadposeExperiment, seeds: Sequence[int], *, runs: int, tcds_runs: int,
                first: tuple[SeedOutcome, ProtocolRuns] | None = None,
                progress: Callable[[str], None] | None = None, draws: int = 2000
                ) -> SeedsSummary:
    """Score every seed (``first``: the outcome of ``seeds[0]``, already computed)."""
    outcomes: list[SeedOutcome] = []
    matrices: list[np.ndarray] = []
    durations: list[int] = []
    for i, s in enumerate(seeds):
        if i == 0 and first is not None:
            out, pr = first
        else:
            out, pr = evaluate_seed(exp, s, runs=runs, tcds_runs=tcds_runs)
        outcomes.append(out)
        matrices.append(run_matrix(pr.impulses))
        durations = sorted(pr.impulses)
        if progress is not None:
            progress(f"seed {s}")
    spread = expected_spread(np.vstack(matrices), durations, runs=runs, draws=draws,
                             seed=int(seeds[0]))
    return SeedsSummary(tuple(outcomes), spread)
