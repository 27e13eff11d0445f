"""Exactness against the logged runs of the original code (docs/model.md#sources; data README)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import load_log
from engagerl.engine import drive, replay_log

LEARNER_COLS = ("q", "act", "pa")
# measured: q, act, V, delta, r_short, r_mid, meta exact (0); pa <= 1.2e-16; sigma 1.8e-15
TOL_41 = 2e-14
TOL_41_SIGMA = 2e-13
# measured: fixed-model logs <= 1.2e-16 (sigma exact)
TOL_FIXED = 2e-14
# measured: KTD-Q values 1.9e-13, covariances 7e-15, softmax 5.7e-14
TOL_KTD_V, TOL_KTD_COV, TOL_KTD_PA = 2e-11, 1e-12, 6e-12
EXP41_PARAMS = dict(gamma=0.95, alpha_c=0.5, alpha_a=0.2, alpha_q=0.4, tau1=10, tau2=10,
                    mu=0.4, gain=20, eta=1e-4, kappa=0.01, var_obs=0.05)
FIXED_PARAMS = dict(beta=4, gamma=0.95, alpha_c=0.5, alpha_a=0.2, alpha_q=0.4)


def _max_err(trace: dict[str, np.ndarray], log: dict[str, np.ndarray], col: str,
             rows: slice = slice(None)) -> float:
    return float(np.max(np.abs(trace[col][rows] - log[col][rows])))


def _cols(prefixes: tuple[str, ...]) -> list[str]:
    return [f"{p}{j}" for p in prefixes for j in range(1, 7)]


def test_experiment41_meta_replay(exp41):
    tr = replay_log("meta", EXP41_PARAMS, exp41["prev_action"], exp41["prev_param"],
                    exp41["reward"])
    for col in [*_cols(LEARNER_COLS), "V", "delta", "r_short", "r_mid", "meta"]:
        assert _max_err(tr, exp41, col) < TOL_41, col
    # sigma of row t is the width of the decision logged in row t (the last row has none).
    assert _max_err(tr, exp41, "sigma", slice(0, -1)) < TOL_41_SIGMA


def test_experiment41_task(exp41):
    e, r = drive(exp41["prev_action"], exp41["prev_param"])
    # measured: exact (0) for both
    assert np.max(np.abs(e - exp41["engagement"])) == 0.0
    assert np.max(np.abs(r - exp41["reward"])) == 0.0
    # the logged run's stored performance (runs.json: mean reward, mean engagement);
    # measured 1.8e-15 and 7.1e-15 (the stored figures went through another summation)
    assert e.mean() == pytest.approx(8.020755679691213, abs=2e-13)
    assert r.mean() == pytest.approx(0.1826450608374543, abs=1e-12)


@pytest.mark.parametrize("name,sigma", [("experiment31", 20.0), ("experiment32", 10.0)])
def test_fixed_model_replays(name, sigma):
    log = load_log(name)
    tr = replay_log("fixed", {**FIXED_PARAMS, "sigma": sigma}, log["prev_action"],
                    log["prev_param"], log["reward"])
    for col in [*_cols(LEARNER_COLS), "V", "delta"]:
        assert _max_err(tr, log, col) < TOL_FIXED, col
    assert _max_err(tr, log, "sigma", slice(0, -1)) == 0.0


def test_experiment27ter_kalman_replay():
    log = load_log("experiment27ter")
    params = dict(beta=8, gamma=0.95, bonus=4, eta=1e-4, kappa=0.01, var_obs=0.05)
    tr = replay_log("kalman-ql", params, log["prev_action"], log["prev_param"], log["reward"])
    for col in _cols(("kalman_v",)):
        assert _max_err(tr, log, col) < TOL_KTD_V, col
    for col in _cols(("kalman_cov",)):
        assert _max_err(tr, log, col) < TOL_KTD_COV, col
    # its softmax is over v + b diag(P): also reproduced
    for col in _cols(("pa",)):
        assert _max_err(tr, log, col) < TOL_KTD_PA, col


def test_replay_loglikelihood_matches_probabilities(exp41):
    tr = replay_log("meta", EXP41_PARAMS, exp41["prev_action"], exp41["prev_param"],
                    exp41["reward"])
    a_next = exp41["prev_action"][1:].astype(int) - 1
    pa = np.stack([tr[f"pa{j}"] for j in range(1, 7)], axis=1)[:-1]
    expected = np.log(np.maximum(pa[np.arange(a_next.size), a_next], 1e-100))
    np.testing.assert_allclose(tr["ll_action"][:-1], expected, rtol=0, atol=2e-14)  # 1.1e-16
    assert np.all(np.isfinite(tr["ll_param"][:-1]))
