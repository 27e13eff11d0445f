"""Exactness against the logged runs of the original code (docs/model.md#sources; data README)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import load_log
from engagerl.engine import drive, replay_log

LEARNER_COLS = ("q", "act", "pa")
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
        assert _max_err(tr, exp41, col) < 1e-9, col
    # sigma of row t is the width of the decision logged in row t (the last row has none).
    assert _max_err(tr, exp41, "sigma", slice(0, -1)) < 1e-9


def test_experiment41_task(exp41):
    e, r = drive(exp41["prev_action"], exp41["prev_param"])
    assert np.max(np.abs(e - exp41["engagement"])) < 1e-12
    assert np.max(np.abs(r - exp41["reward"])) < 1e-12
    # the logged run's stored performance (runs.json: mean reward, mean engagement)
    assert e.mean() == pytest.approx(8.020755679691213, abs=1e-12)
    assert r.mean() == pytest.approx(0.1826450608374543, abs=1e-12)


@pytest.mark.parametrize("name,sigma", [("experiment31", 20.0), ("experiment32", 10.0)])
def test_fixed_model_replays(name, sigma):
    log = load_log(name)
    tr = replay_log("fixed", {**FIXED_PARAMS, "sigma": sigma}, log["prev_action"],
                    log["prev_param"], log["reward"])
    for col in [*_cols(LEARNER_COLS), "V", "delta"]:
        assert _max_err(tr, log, col) < 1e-9, col
    assert _max_err(tr, log, "sigma", slice(0, -1)) == 0.0


def test_experiment27ter_kalman_replay():
    log = load_log("experiment27ter")
    params = dict(beta=8, gamma=0.95, bonus=4, eta=1e-4, kappa=0.01, var_obs=0.05)
    tr = replay_log("kalman-ql", params, log["prev_action"], log["prev_param"], log["reward"])
    for col in _cols(("kalman_v", "kalman_cov")):
        assert _max_err(tr, log, col) < 1e-9, col
    # its softmax is over v + b diag(P): also reproduced
    for col in _cols(("pa",)):
        assert _max_err(tr, log, col) < 1e-9, col


def test_replay_loglikelihood_matches_probabilities(exp41):
    tr = replay_log("meta", EXP41_PARAMS, exp41["prev_action"], exp41["prev_param"],
                    exp41["reward"])
    a_next = exp41["prev_action"][1:].astype(int) - 1
    pa = np.stack([tr[f"pa{j}"] for j in range(1, 7)], axis=1)[:-1]
    expected = np.log(np.maximum(pa[np.arange(a_next.size), a_next], 1e-100))
    np.testing.assert_allclose(tr["ll_action"][:-1], expected, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(tr["ll_param"][:-1]))
