"""Metrics of the perturbation experiments (seed paper, Section III.B, Tables I-IV).

Every function takes arrays whose last axis is time (one row per run) and returns one value per
run; :func:`summarize` turns per-run values into the paper's table cells.

Definitions (trials numbered 1..T; ``e[t]`` is the engagement after trial t, ``theta[t]`` the
parameter executed at trial t; a perturbation of D trials starts at trial ``onset + 1``, so trials
onset+1 .. onset+D are perturbed; the metric window holds trials onset+1 .. onset+W):

* engagement MAD   ``mean_t |e[t] - e_max|`` over the window (Table I; e_max = 10);
* parameter MAD    ``mean_t |theta[t] - mu_0|`` over the window, mu_0 the unperturbed optimum
  (Table II; the paper measures it "from its optimal value (5)", also during the impulse);
* max deviation    ``max_t (e_max - e[t])`` over the window (Table III);
* trials to 90 %   the number of trials after the perturbation's last trial until e reaches
  ``0.9 e_max``: 0 when e is already at or above it after that trial, j when trial onset+D+j is
  the first at or above it (Table IV). A run that does not recover inside the window is
  *censored*: it counts as the trials left in the window, and :func:`trials_to_recover` reports
  it in its second output.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

E_MAX = 10.0
RECOVERY_FRACTION = 0.9
PERCENTILE_METHOD: Literal["hazen"] = "hazen"
"""Percentile convention: MATLAB's ``prctile`` (the i-th sorted value is the 100 (i - 0.5) / n
percentile, linear in between), which the paper's MATLAB tables most likely used."""


def engagement_mad(e: np.ndarray, e_max: float = E_MAX) -> np.ndarray:
    """Mean absolute deviation of engagement from its maximum (Table I)."""
    return np.mean(np.abs(np.asarray(e, dtype=np.float64) - e_max), axis=-1)


def param_mad(theta: np.ndarray, optimum: float) -> np.ndarray:
    """Mean absolute deviation of the executed parameter from the optimum (Table II)."""
    return np.mean(np.abs(np.asarray(theta, dtype=np.float64) - optimum), axis=-1)


def max_deviation(e: np.ndarray, e_max: float = E_MAX) -> np.ndarray:
    """Largest drop of engagement below its maximum (Table III)."""
    return np.max(e_max - np.asarray(e, dtype=np.float64), axis=-1)


def trials_to_recover(e_after: np.ndarray, threshold: float = RECOVERY_FRACTION * E_MAX
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Trials until engagement is back at ``threshold`` (Table IV), and which runs never were.

    ``e_after[..., 0]`` is the engagement after the perturbation's last trial, ``e_after[..., j]``
    after the j-th trial that follows. Returns (trials, censored): trials is the first j with
    ``e_after[..., j] >= threshold``; a run that never gets there counts as ``e_after.shape[-1]``
    and is flagged in ``censored``.
    """
    x = np.asarray(e_after, dtype=np.float64)
    if x.shape[-1] == 0:
        raise ValueError("trials_to_recover needs at least the value after the perturbation")
    ok = x >= threshold
    reached = ok.any(axis=-1)
    first = np.argmax(ok, axis=-1)
    trials = np.where(reached, first, x.shape[-1]).astype(np.float64)
    return trials, np.logical_not(reached)


@dataclass(frozen=True)
class PerturbationWindow:
    """Where a perturbation sits in a trace and which trials the metrics look at."""

    onset: int
    """trials before the perturbation (the first perturbed trial is onset + 1)"""
    duration: int
    """perturbed trials"""
    window: int
    """trials in the metric window, from the first perturbed trial"""

    def __post_init__(self) -> None:
        if self.onset < 0 or self.duration < 0 or self.window < max(1, self.duration):
            raise ValueError(f"bad perturbation window {self}: need onset >= 0, duration >= 0 "
                             "and window >= max(1, duration)")

    @property
    def end(self) -> int:
        """The perturbation's last trial (== onset for a zero-length perturbation)."""
        return self.onset + self.duration

    @property
    def last(self) -> int:
        return self.onset + self.window


def perturbation_metrics(engagement: np.ndarray, param: np.ndarray, win: PerturbationWindow,
                         optimum: float, e_max: float = E_MAX) -> dict[str, np.ndarray]:
    """The four per-run metrics of Tables I-IV from engine traces (runs x (T + 1)).

    Trace alignment (:func:`engagerl.engine.simulate`): ``engagement[:, t]`` is e after trial t
    (column 0 the initial value) and ``param[:, t]`` is the parameter executed at trial t + 1.
    """
    e = np.asarray(engagement, dtype=np.float64)
    th = np.asarray(param, dtype=np.float64)
    if e.shape[-1] < win.last + 1 or th.shape[-1] < win.last:
        raise ValueError(f"the traces have {e.shape[-1] - 1} trials; the window needs {win.last}")
    e_win = e[..., win.onset + 1: win.last + 1]
    th_win = th[..., win.onset: win.last]
    trials, censored = trials_to_recover(e[..., win.end: win.last + 1],
                                         RECOVERY_FRACTION * e_max)
    return {
        "engagement_mad": engagement_mad(e_win, e_max),
        "param_mad": param_mad(th_win, optimum),
        "max_deviation": max_deviation(e_win, e_max),
        "trials_to_90": trials,
        "censored": censored,
    }


@dataclass(frozen=True)
class Summary:
    """A table cell of the paper, plus a bootstrap confidence interval of the mean."""

    n: int
    mean: float
    std: float
    q25: float
    q75: float
    ci_low: float
    ci_high: float
    median: float = math.nan

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def bootstrap_mean_ci(values: np.ndarray, *, confidence: float = 0.95, n_resamples: int = 2000,
                      seed: int = 0) -> tuple[float, float]:
    """Bootstrap confidence interval of the mean (:func:`scipy.stats.bootstrap`, BCa).

    Constant data have a zero-width interval (BCa is undefined there); where BCa cannot be
    computed (nearly constant data) the percentile interval is used instead.
    """
    from scipy import stats

    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1 or np.all(x == x[0]):
        return float(x[0]), float(x[0])
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((x,), np.mean, confidence_level=confidence,
                                  n_resamples=n_resamples, method=method,
                                  rng=np.random.default_rng(seed), vectorized=True)
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(lo) and math.isfinite(hi):
            return lo, hi
    return math.nan, math.nan


def summarize(values: np.ndarray, *, confidence: float = 0.95, n_resamples: int = 2000,
              seed: int = 0) -> Summary:
    """Mean, std (n - 1), quartiles (MATLAB convention) and a bootstrap CI of the mean."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("summarize needs at least one value")
    lo, hi = bootstrap_mean_ci(x, confidence=confidence, n_resamples=n_resamples, seed=seed)
    q25, q50, q75 = np.percentile(x, [25.0, 50.0, 75.0], method=PERCENTILE_METHOD)
    return Summary(n=int(x.size), mean=float(x.mean()),
                   std=float(x.std(ddof=1)) if x.size > 1 else 0.0,
                   q25=float(q25), q75=float(q75), ci_low=lo, ci_high=hi, median=float(q50))


def block_means(x: np.ndarray, block_length: int, skip_first: bool = True) -> np.ndarray:
    """Mean of a trace over each block of ``block_length`` steps (the last axis).

    With ``skip_first`` the initial value (column 0 of an engine trace) is left out, so block b
    holds steps b * L + 1 .. (b + 1) * L.
    """
    a = np.asarray(x, dtype=np.float64)
    if skip_first:
        a = a[..., 1:]
    n = a.shape[-1] // block_length
    if n == 0:
        raise ValueError(f"a trace of {a.shape[-1]} steps holds no block of {block_length}")
    a = a[..., : n * block_length]
    return a.reshape(*a.shape[:-1], n, block_length).mean(axis=-1)


def first_at_or_above(x: np.ndarray, level: float) -> int | None:
    """Index of the first element of a 1-D series at or above ``level`` (None if none)."""
    hits = np.flatnonzero(np.asarray(x) >= level)
    return int(hits[0]) if hits.size else None


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (SciPy); NaN when either series is constant."""
    from scipy import stats

    xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if np.all(xa == xa[0]) or np.all(ya == ya[0]):
        return math.nan
    return float(stats.spearmanr(xa, ya).statistic)
