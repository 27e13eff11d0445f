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

from collections.abc import Mapping, Sequence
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
        try:
            if sep and a:
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise UsageError(f"--seeds {text!r}: range {part} runs backwards")
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise UsageError(f"--seeds {text!r}: expected seeds like 0-9 or 0,3,7 "
                             "(non-negative integers)") from None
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

    def std_ratio_gmean(self, key: str) -> float:
        return float(np.exp(np.mean(np.log(np.maximum(self.std_ratio[key], 1e-12)))))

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


__all__ = ["CellStats", "DistributionScore", "ProtocolRuns", "SeedOutcome", "SpreadResult",
           "cell_stats", "check_claims", "distribution_score", "evaluate_seed",
           "expected_spread", "fmt_mmm", "iqr_overlap", "parse_seeds", "run_matrix",
           "run_protocols"]
