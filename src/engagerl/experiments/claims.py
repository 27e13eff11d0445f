"""The seed paper's claims (C1-C9; C9h is C9 on the head-pose agent), checked on the runs.

Each check states its criterion in ``criterion`` and the figure it measured in ``measured``.
The criteria turn the paper's words into numbers; where the words are vague ("about 15 trials",
"robust up to 2") the criterion says which reading was taken.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from engagerl.experiments.paper import CLAIMS
from engagerl.experiments.protocols import ImpulseResult, StepResult, TcdsResult
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.metrics import block_means, first_at_or_above, spearman

STEP_FLOOR = 7.0
RECOVERY_LEVEL = 9.0
ABOUT_15_TRIALS = 20  # "about 15 trials": at most 20
FAST_ADAPTATION = 200  # kalman-ql "adapts fast": within the first 200 steps of a block
RISE_RHO = 0.8  # "grows with": Spearman rank correlation at least 0.8
FINAL_TRIALS = 10  # "returns to the optimum": read on the window's last 10 trials
RECOVERED_FRACTION = 0.95
PARAM_BACK = 2.5  # ... and the parameter within half the perturbation's size of mu_0
KNEE = 2.0  # robust up to sigma_n = 2
KNEE_RATIO = 0.5  # slope below the knee at most half the slope above it
META_WINDOW = 100  # C9: steps before / after each block change
META_WINDOW_HP = 20  # C9h: trials before / after each step change of Fig. 3
SIGMA_RISE = 1.1  # C9h: sigma "rises": its mean after the change at least 10 % above before


@dataclass(frozen=True)
class ClaimCheck:
    id: str
    claim: str
    criterion: str
    measured: str
    passed: bool
    shortfall: float = 0.0
    """how far the measurement is from passing (0 when it passes; used by the calibration)"""


def _check(cid: str, criterion: str, measured: str, passed: bool, shortfall: float = 0.0
           ) -> ClaimCheck:
    return ClaimCheck(cid, CLAIMS[cid], criterion, measured, bool(passed),
                      0.0 if passed else max(float(shortfall), 1e-6))


def _short(x: float) -> float:
    return max(0.0, x) if math.isfinite(x) else 10.0


def c1_meta_best(tcds: TcdsResult) -> ClaimCheck:
    means = {m: float(tr["engagement"].mean()) for m, tr in tcds.traces.items()}
    best = max(means, key=lambda m: means[m])
    text = ", ".join(f"{m} {v:.2f}" for m, v in means.items())
    return _check("C1", "meta has the highest mean engagement (all steps, all runs)",
                  f"mean engagement: {text}", best == "meta")


def c2_fixed_below_6(tcds: TcdsResult) -> ClaimCheck:
    bm = block_means(tcds.stats["fixed"].mean["engagement"], tcds.task.block_length)
    text = ", ".join(f"{x:.2f}" for x in bm)
    return _check("C2", "every block's mean engagement of fixed (mean over runs) is <= 6",
                  f"block means: {text} (max {bm.max():.2f})", bool(np.all(bm <= 6.0)))


def c3_kalman_decline(tcds: TcdsResult) -> ClaimCheck:
    curve = tcds.stats["kalman-ql"].mean["engagement"]
    L = tcds.task.block_length
    bm = block_means(curve, L)
    slope = float(np.polyfit(np.arange(bm.size), bm, 1)[0]) if bm.size > 1 else 0.0
    first = curve[1: L + 1]
    reach = first_at_or_above(first, float(first.mean()))
    fast = reach is not None and reach + 1 <= min(FAST_ADAPTATION, L)
    text = ", ".join(f"{x:.2f}" for x in bm)
    return _check(
        "C3", f"kalman-ql's mean curve reaches its first-block mean within {FAST_ADAPTATION} "
              "steps, and its block means fall (least-squares slope < 0, last < first)",
        f"first-block mean reached after {reach + 1 if reach is not None else 'never'} steps; "
        f"block means {text}; slope {slope:+.3f} per block",
        fast and slope < 0 and bm[-1] < bm[0])


def _back_at(seg: np.ndarray, level: float) -> float:
    """Trials after a change until a segment is at ``level`` again after its lowest point
    (0 if it never goes below; inf if it does not come back)."""
    if float(seg.min()) >= level:
        return 0.0
    k0 = int(np.argmin(seg))
    k = first_at_or_above(seg[k0:], level)
    return float(k0 + k + 1) if k is not None else math.inf


def c4_step_change(step: StepResult, fig2: StepResult | None, period: int) -> ClaimCheck:
    curve = step.stats.mean["engagement"]
    n = curve.shape[0] - 1
    worst_min, worst_rec = math.inf, 0.0
    for s in range(period, n, period):
        seg = curve[s + 1: min(s + period, n) + 1]
        worst_min = min(worst_min, float(seg.min()))
        worst_rec = max(worst_rec, _back_at(seg, RECOVERY_LEVEL))
    single = ""
    if fig2 is not None:
        one = fig2.first_run["engagement"][period + 1:]
        single = (f" (Fig. 2's run: min {one.min():.2f}, back at 9 after "
                  f"{_back_at(one, RECOVERY_LEVEL):g} trials)")
    return _check(
        "C4", f"on the mean curve of Fig. 3, after every step change: min >= {STEP_FLOOR:g} and "
              f"back at >= {RECOVERY_LEVEL:g} within {ABOUT_15_TRIALS} trials",
        f"lowest mean engagement after a change {worst_min:.2f}; slowest return to 9: "
        f"{worst_rec:g} trials{single}",
        worst_min >= STEP_FLOOR and worst_rec <= ABOUT_15_TRIALS,
        _short(STEP_FLOOR - worst_min) + _short((worst_rec - ABOUT_15_TRIALS) / 10.0))


def c5_one_trial(impulses: Mapping[int, ImpulseResult], exp: HeadposeExperiment) -> ClaimCheck:
    r = impulses[1]
    curve = r.stats.mean["engagement"][exp.onset + 1: exp.trials + 1]
    frac = float(np.mean(r.engagement[:, exp.onset + 1: exp.trials + 1].min(axis=1) > 9.0))
    return _check("C5", "after a 1-trial impulse the mean engagement curve stays above 9",
                  f"lowest mean engagement {curve.min():.2f} (runs that never go below 9: "
                  f"{100 * frac:.0f} %)", bool(curve.min() > 9.0),
                  _short(9.0 - float(curve.min())) / 0.5)


def c6_grow_with_duration(impulses: Mapping[int, ImpulseResult]) -> ClaimCheck:
    ds = np.array(sorted(impulses), dtype=float)
    parts, ok, short = [], True, 0.0
    for key, label in (("engagement_mad", "engagement MAD"), ("param_mad", "parameter MAD"),
                       ("trials_to_90", "trials to 90 %")):
        m = np.array([impulses[int(d)].metrics[key].mean() for d in ds])
        rho = spearman(ds, m)
        rho = rho if math.isfinite(rho) else -1.0
        ok = ok and rho >= RISE_RHO and m[-1] > m[0]
        short += _short(RISE_RHO - rho) + (0.1 if m[-1] <= m[0] else 0.0)
        parts.append(f"{label} rho {rho:+.2f} ({m[0]:.2f} -> {m[-1]:.2f})")
    return _check("C6", f"Spearman rho(duration, mean) >= {RISE_RHO} and the longest impulse "
                        "worse than the shortest, for both MADs and the recovery time",
                  "; ".join(parts), ok, short)


def c7_returns(impulses: Mapping[int, ImpulseResult], step: StepResult,
               exp: HeadposeExperiment) -> ClaimCheck:
    worst_frac, worst_e, worst_p = 1.0, math.inf, 0.0
    lo, hi = exp.trials - FINAL_TRIALS + 1, exp.trials
    for r in impulses.values():
        worst_frac = min(worst_frac, 1.0 - float(np.mean(r.metrics["censored"])))
        worst_e = min(worst_e, float(r.stats.mean["engagement"][lo: hi + 1].mean()))
        worst_p = max(worst_p, float(np.abs(r.stats.mean["param"][lo - 1: hi]
                                            - exp.mu_base).mean()))
    # The step protocol: the last trials of each period.
    curve = step.stats.mean["engagement"]
    for end in range(exp.step_period, curve.shape[0], exp.step_period):
        worst_e = min(worst_e, float(curve[end - FINAL_TRIALS + 1: end + 1].mean()))
    return _check(
        "C7", f"every impulse: >= {100 * RECOVERED_FRACTION:.0f} % of runs back at 9 inside the "
              f"window, and over its last {FINAL_TRIALS} trials mean engagement >= 9 and "
              f"|mean theta - 5| <= {PARAM_BACK}; every step period ends with mean "
              "engagement >= 9",
        f"worst: {100 * worst_frac:.0f} % of runs recovered; final mean engagement "
        f"{worst_e:.2f}; final |mean theta - 5| {worst_p:.2f}",
        worst_frac >= RECOVERED_FRACTION and worst_e >= 9.0 and worst_p <= PARAM_BACK,
        10.0 * _short(RECOVERED_FRACTION - worst_frac) + _short(9.0 - worst_e)
        + _short(worst_p - PARAM_BACK))


def c8_noise(sweep: Mapping[float, ImpulseResult]) -> ClaimCheck:
    xs = np.array(sorted(sweep))
    parts, grow, short = [], True, 0.0
    curves = {}
    for key, label in (("engagement_mad", "engagement MAD"), ("param_mad", "parameter MAD")):
        m = np.array([sweep[float(s)].metrics[key].mean() for s in xs])
        curves[key] = m
        rho = spearman(xs, m)
        rho = rho if math.isfinite(rho) else -1.0
        grow = grow and rho >= RISE_RHO
        short += _short(RISE_RHO - rho)
        parts.append(f"{label} rho {rho:+.2f} ({m[0]:.2f} at {xs[0]:g} -> {m[-1]:.2f} at "
                     f"{xs[-1]:g})")
    m = curves["engagement_mad"]
    below = xs <= KNEE
    robust = False
    if below.sum() >= 2 and (~below).sum() >= 1:
        k = int(np.flatnonzero(below)[-1])
        slope_lo = (m[k] - m[0]) / (xs[k] - xs[0])
        slope_hi = (m[-1] - m[k]) / (xs[-1] - xs[k])
        robust = slope_lo <= KNEE_RATIO * slope_hi
        short += _short(slope_lo - KNEE_RATIO * slope_hi) / max(abs(slope_hi), 0.05)
        parts.append(f"engagement-MAD slope {slope_lo:.3f}/degree up to {xs[k]:g}, "
                     f"{slope_hi:.3f}/degree beyond")
    return _check("C8", f"Spearman rho(sigma_n, mean) >= {RISE_RHO} for both MADs, and the "
                        f"engagement MAD's mean slope up to sigma_n = {KNEE:g} at most "
                        f"{KNEE_RATIO:g} x its slope beyond",
                  "; ".join(parts), grow and robust, short if below.sum() >= 2 else 1.0)


def _around_change(st: Mapping[str, np.ndarray], s: int, W: int
                   ) -> tuple[float, float, float, float, float]:
    """Around a change after step s of mean curves ``st``: (lowest engagement over the W steps
    after minus the mean over the W up to s, mean beta before, after, mean sigma before, after).
    """
    n = st["beta"].shape[0] - 1
    before, after = slice(s - W + 1, s + 1), slice(s + 1, min(s + W, n) + 1)
    de = float(st["engagement"][after].min() - st["engagement"][before].mean())
    return (de, float(st["beta"][before].mean()), float(st["beta"][after].mean()),
            float(st["sigma"][before].mean()), float(st["sigma"][after].mean()))


def c9_meta_exploration(tcds: TcdsResult) -> ClaimCheck:
    st = tcds.stats["meta"].mean
    L, W = tcds.task.block_length, min(META_WINDOW, tcds.task.block_length)
    ok, rows = True, []
    for b in range(1, tcds.task.blocks):
        s = b * L
        de, b0, b1, s0, s1 = _around_change(st, s, W)
        ok = ok and b1 < b0 and s1 > s0
        rows.append(f"step {s}: e {de:+.2f}, beta {b0:.2f}->{b1:.2f}, sigma {s0:.2f}->{s1:.2f}")
    return _check("C9", f"at every block change of Fig. 1 (engagement drops), meta's mean beta "
                        f"over the next {W} steps is lower and its mean sigma higher than over "
                        f"the {W} steps before",
                  "; ".join(rows), ok)


def c9h_meta_exploration_headpose(step: StepResult, period: int) -> ClaimCheck:
    """C9 read on the head-pose agent: the step changes of Fig. 3 (mu* 5 -> 10 -> 5 ...)."""
    st = step.stats.mean
    n = st["beta"].shape[0] - 1
    W = min(META_WINDOW_HP, period)
    ok, rows, short = True, [], 0.0
    for s in range(period, n, period):
        de, b0, b1, s0, s1 = _around_change(st, s, W)
        ok = ok and b1 < b0 and s1 >= SIGMA_RISE * s0
        short += (_short((b1 - b0) / max(abs(b0), 1e-3) + 0.01)
                  + _short((SIGMA_RISE * s0 - s1) / max(s0, 0.1)))
        rows.append(f"trial {s}: e {de:+.2f}, beta {b0:.3f}->{b1:.3f}, "
                    f"sigma {s0:.3f}->{s1:.3f}")
    return _check("C9h", f"at every step change of Fig. 3 (engagement drops), the head-pose "
                         f"agent's mean beta over the next {W} trials is lower than over the {W} "
                         f"before and its mean sigma at least {SIGMA_RISE:g} x higher",
                  "; ".join(rows), ok, short)


def headpose_claims(step: StepResult, impulses: Mapping[int, ImpulseResult],
                    sweep: Mapping[float, ImpulseResult], exp: HeadposeExperiment,
                    fig2: StepResult | None = None) -> list[ClaimCheck]:
    """C4-C8 and C9h: the claims about the head-pose experiments (those a calibration moves)."""
    return [
        c4_step_change(step, fig2, exp.step_period),
        c5_one_trial(impulses, exp),
        c6_grow_with_duration(impulses),
        c7_returns(impulses, step, exp),
        c8_noise(sweep),
        c9h_meta_exploration_headpose(step, exp.step_period),
    ]


def check_all(tcds: TcdsResult, fig2: StepResult, step: StepResult,
              impulses: Mapping[int, ImpulseResult], sweep: Mapping[float, ImpulseResult],
              exp: HeadposeExperiment) -> list[ClaimCheck]:
    hp = headpose_claims(step, impulses, sweep, exp, fig2)
    return [
        c1_meta_best(tcds),
        c2_fixed_below_6(tcds),
        c3_kalman_decline(tcds),
        *hp[:-1],
        c9_meta_exploration(tcds),
        hp[-1],
    ]
