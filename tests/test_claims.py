"""Every claim criterion C1-C9h on constructed traces: one that passes, one that fails.

The traces are built by hand (constant or piecewise-constant curves), so the outcome of each
criterion can be read off the construction; each failing case breaks exactly one part of the
criterion, the part named in its comment.
"""

from __future__ import annotations

import numpy as np
import pytest

from engagerl.experiments import claims
from engagerl.experiments.configs import get_config
from engagerl.experiments.protocols import (
    TRACE_KEYS,
    ImpulseResult,
    StepResult,
    TcdsResult,
    TraceStats,
    impulse_schedule,
    step_schedule,
)
from engagerl.task import TaskConfig

RUNS = 4
L, BLOCKS = 300, 3
TASK = TaskConfig(block_length=L, blocks=BLOCKS)
EXP = get_config("calibrated").with_changes(onset=50, window=60)


def _trace(n: int, **values: float) -> dict[str, np.ndarray]:
    tr = {k: np.full((RUNS, n + 1), 1.0) for k in TRACE_KEYS}
    for k, v in values.items():
        tr[k][:] = v
    return tr


def _tcds(**curves: np.ndarray) -> TcdsResult:
    """Fig. 1 runs whose engagement curve per model is given (one value per step 0..T)."""
    traces = {}
    for m in ("meta", "fixed", "kalman-ql"):
        tr = _trace(TASK.steps, beta=2.0, sigma=1.0)
        tr["engagement"][:] = curves.get(m, np.full(TASK.steps + 1, 5.0))
        traces[m] = tr
    return TcdsResult(TASK, traces, {m: TraceStats.of(t) for m, t in traces.items()})


def _blocks(*means: float) -> np.ndarray:
    """A curve at a constant level in each block (column 0 is the initial value)."""
    return np.r_[means[0], np.repeat(np.array(means, dtype=float), L)]


# -- C1 ---------------------------------------------------------------------------------
def test_c1_meta_highest():
    ok = _tcds(meta=_blocks(8, 8, 8), fixed=_blocks(5, 5, 5), **{"kalman-ql": _blocks(6, 6, 6)})
    assert claims.c1_meta_best(ok).passed
    bad = _tcds(meta=_blocks(8, 8, 8), **{"kalman-ql": _blocks(9, 9, 9)})  # kalman-ql higher
    assert not claims.c1_meta_best(bad).passed


# -- C2 ---------------------------------------------------------------------------------
def test_c2_fixed_never_above_6():
    assert claims.c2_fixed_below_6(_tcds(fixed=_blocks(3, 6, 5))).passed  # 6 itself allowed
    assert not claims.c2_fixed_below_6(_tcds(fixed=_blocks(3, 6.5, 5))).passed  # one block > 6


# -- C3 ---------------------------------------------------------------------------------
def test_c3_kalman_fast_then_declining():
    assert claims.c3_kalman_decline(_tcds(**{"kalman-ql": _blocks(7, 6, 5)})).passed
    # alternating blocks (the published code at the stored parameters): no decline
    assert not claims.c3_kalman_decline(_tcds(**{"kalman-ql": _blocks(5, 1.35, 6.4)})).passed
    # declining, but the first block's mean is reached only after 250 steps: not "fast"
    slow = _blocks(7, 6, 5)
    slow[1:251] = 6.0
    slow[251: L + 1] = 8.0  # first-block mean 6.33, first reached at step 251
    assert not claims.c3_kalman_decline(_tcds(**{"kalman-ql": slow})).passed


# -- C4 ---------------------------------------------------------------------------------
def _step(dip: float, back_after: int, period: int = 100, count: int = 4) -> StepResult:
    """Fig. 3 runs: engagement 9.5, after each change ``dip`` for ``back_after`` trials."""
    mu = step_schedule(period, count, 5.0, 10.0)
    tr = _trace(period * count, engagement=9.5, beta=2.0, sigma=1.0)
    for s in range(period, period * count, period):
        tr["engagement"][:, s + 1: s + 1 + back_after] = dip
    return StepResult(mu, tr)


def test_c4_step_change():
    assert claims.c4_step_change(_step(8.0, 12), None, 100).passed
    assert not claims.c4_step_change(_step(6.5, 12), None, 100).passed  # dips below 7
    assert not claims.c4_step_change(_step(8.0, 30), None, 100).passed  # back after 31 > 20


# -- C5-C7 ------------------------------------------------------------------------------
def _impulse(d: int, *, e_rest: float = 9.8, dip: float = 9.5, dip_len: int = 0,
             mad: float = 0.5, pmad: float = 1.0, t90: float = 1.0, censored: int = 0,
             param_end: float = 5.0) -> ImpulseResult:
    mu = impulse_schedule(EXP.trials, EXP.onset, d, 5.0, 10.0)
    tr = _trace(EXP.trials, engagement=e_rest, param=5.0, beta=2.0, sigma=1.0)
    lo = EXP.onset + 1
    tr["engagement"][:, lo: lo + d + dip_len] = dip
    tr["param"][:, EXP.trials - 20:] = param_end
    cens = np.zeros(RUNS, dtype=bool)
    cens[:censored] = True
    metrics = {"engagement_mad": np.full(RUNS, mad), "param_mad": np.full(RUNS, pmad),
               "max_deviation": np.full(RUNS, 10.0 - dip), "trials_to_90": np.full(RUNS, t90),
               "censored": cens}
    return ImpulseResult(d, 1.0, mu, metrics, tr)


def _growing(**override) -> dict[int, ImpulseResult]:
    return {d: _impulse(d, mad=0.3 + 0.1 * d, pmad=1.0 + 0.05 * d, t90=float(d),
                        **override) for d in range(1, 11)}


def test_c5_one_trial_impulse():
    assert claims.c5_one_trial({1: _impulse(1, dip=9.2, dip_len=3)}, EXP).passed
    bad = claims.c5_one_trial({1: _impulse(1, dip=8.9, dip_len=3)}, EXP)  # mean curve 8.9
    assert not bad.passed and bad.shortfall == pytest.approx(0.1 / 0.5)


def test_c6_grow_with_duration():
    assert claims.c6_grow_with_duration(_growing()).passed
    flat = _growing()
    for d, r in flat.items():  # recovery time falls with D: rho = -1
        r.metrics["trials_to_90"][:] = 11.0 - d
    assert not claims.c6_grow_with_duration(flat).passed
    const = _growing()
    for r in const.values():  # an engagement MAD that does not move: no correlation at all
        r.metrics["engagement_mad"][:] = 0.4
    c = claims.c6_grow_with_duration(const)
    assert "engagement MAD rho -1.00" in c.measured and not c.passed


def test_c7_returns_to_the_optimum():
    step = _step(8.0, 12)
    assert claims.c7_returns(_growing(), step, EXP).passed
    # 2 of 4 runs censored in one condition: 50 % recovered < 95 %
    cens = _growing()
    cens[7] = _impulse(7, censored=2)
    assert not claims.c7_returns(cens, step, EXP).passed
    # engagement at the window's end 8.8 < 9
    assert not claims.c7_returns(_growing(e_rest=8.8), step, EXP).passed
    # parameter still 3 away from 5 at the end
    assert not claims.c7_returns(_growing(param_end=8.0), step, EXP).passed
    # a step period that ends below 9
    late = _step(8.0, 12)
    late.trace["engagement"][:, 195:201] = 7.0
    assert not claims.c7_returns(_growing(), late, EXP).passed


# -- C8 ---------------------------------------------------------------------------------
def _sweep(mads: list[float], pmads: list[float]) -> dict[float, ImpulseResult]:
    levels = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
    return {s: _impulse(1, mad=m, pmad=p) for s, m, p in zip(levels, mads, pmads, strict=True)}


def test_c8_noise_robust_up_to_2():
    # slope 0.05 / degree up to 2, 0.3 / degree beyond: robust (0.05 <= 0.5 x 0.3)
    ok = _sweep([0.3, 0.35, 0.4, 0.7, 1.0, 1.3], [1.0, 1.1, 1.2, 1.5, 1.9, 2.3])
    assert claims.c8_noise(ok).passed
    # linear growth, no knee: slope 0.2 both sides
    lin = _sweep([0.3, 0.5, 0.7, 0.9, 1.1, 1.3], [1.0, 1.1, 1.2, 1.5, 1.9, 2.3])
    assert not claims.c8_noise(lin).passed
    # the parameter MAD falls with the noise: rho -1
    fall = _sweep([0.3, 0.35, 0.4, 0.7, 1.0, 1.3], [2.3, 1.9, 1.5, 1.2, 1.1, 1.0])
    assert not claims.c8_noise(fall).passed


# -- C9, C9h ----------------------------------------------------------------------------
def _tcds_meta(beta_after: float, sigma_after: float) -> TcdsResult:
    res = _tcds(meta=_blocks(8, 8, 8))
    tr = res.traces["meta"]
    for b in range(1, BLOCKS):
        tr["beta"][:, b * L + 1: b * L + 101] = beta_after
        tr["sigma"][:, b * L + 1: b * L + 101] = sigma_after
    res.stats["meta"] = TraceStats.of(tr)
    return res


def test_c9_beta_falls_sigma_rises_at_block_changes():
    assert claims.c9_meta_exploration(_tcds_meta(1.5, 3.0)).passed
    assert not claims.c9_meta_exploration(_tcds_meta(2.5, 3.0)).passed  # beta rises
    assert not claims.c9_meta_exploration(_tcds_meta(1.5, 1.0)).passed  # sigma unchanged


def test_c9h_needs_a_ten_percent_sigma_rise():
    step = _step(8.0, 12)
    for s in (100, 200, 300):
        step.trace["beta"][:, s + 1: s + 21] = 1.9
        step.trace["sigma"][:, s + 1: s + 21] = 1.12  # 12 % above 1
    assert claims.c9h_meta_exploration_headpose(step, 100).passed
    weak = _step(8.0, 12)
    for s in (100, 200, 300):
        weak.trace["beta"][:, s + 1: s + 21] = 1.9
        weak.trace["sigma"][:, s + 1: s + 21] = 1.05  # 5 %: not a rise by the criterion
    assert not claims.c9h_meta_exploration_headpose(weak, 100).passed
