"""Regression pins: the reproduction's numbers at a fixed seed, so that a wrong number fails.

The purpose-sized reproduction below is the real one without its figures: configuration
``calibrated``, seed 0, 50 runs per condition, 10 runs per model for Fig. 1 (what
``engagerl reproduce --seed 0`` computes; about 2 s once the kernel is compiled).

How the tolerances were derived. Every run draws only from its own counter-based random
streams, so a correct change of the code (a refactor, another batch size or thread count)
reproduces these numbers bit for bit; the tolerance does not have to absorb sampling noise.
Each pinned mean carries the standard deviation over runs it was measured with, and may move by
half its standard error, ``0.5 std / sqrt(n)`` (n = 50 runs, 10 for Fig. 1): a shift that 50
runs could not tell from chance, far below what moves a cell in or out of the paper's IQR.
A changed rule, constant or metric moves the trajectories of every run and shifts most cells
by several standard errors (``benchmarks/mutation_check.py`` applies such changes and reports
which test catches each). The claims and the per-table counts of means inside the paper's IQR
are pinned exactly: they are what the report states.

The pinned values were produced by this same computation at the commit that added the file
(``evaluate_seed(get_config("calibrated"), 0, runs=50, tcds_runs=10)``); if a deliberate
change of the model moves them, re-measure them and say so in the commit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engagerl.experiments.configs import get_config
from engagerl.experiments.seeds import evaluate_seed

RUNS, TCDS_RUNS, SEED = 50, 10, 0
HALF_SE = 0.5

# (mean, std over runs) of each cell of Tables I-IV, durations 1..10.
PINNED = {
    "engagement_mad": (
        (0.340825, 0.386941), (0.519629, 0.429919), (0.645536, 0.589111), (0.802343, 0.695623),
        (0.920438, 0.629138), (0.903911, 0.571408), (0.996355, 0.595255), (1.10216, 0.627974),
        (1.36022, 0.807424), (1.37446, 0.796504),
    ),
    "param_mad": (
        (1.05062, 0.374956), (1.19766, 0.436705), (1.27781, 0.453818), (1.40921, 0.588297),
        (1.48399, 0.55071), (1.49554, 0.533864), (1.53929, 0.455376), (1.58541, 0.479203),
        (1.74845, 0.558206), (1.77363, 0.537473),
    ),
    "max_deviation": (
        (1.28138, 1.10373), (1.94899, 1.22477), (2.29926, 1.37627), (2.77926, 1.43781),
        (3.12179, 1.28935), (3.19456, 1.247), (3.37473, 1.14143), (3.71286, 1.19189),
        (4.23833, 1.26119), (4.26134, 1.21301),
    ),
    "trials_to_90": (
        (0.16, 1.13137), (5.42, 12.4197), (12.14, 17.758), (18.26, 19.2966),
        (23.58, 20.2979), (23.14, 16.9381), (25.06, 20.4873), (29.66, 23.3191),
        (31.36, 23.2544), (31.34, 24.4987),
    ),
}
# Fig. 1 (TCDS task): per-run mean engagement, (mean, std) over the 10 runs.
PINNED_TCDS = {"meta": (7.93332, 1.39788), "fixed": (4.69871, 0.521002),
               "kalman-ql": (5.6425, 0.58616)}
# Fig. 6: (engagement MAD, parameter MAD), each (mean, std), per noise level sigma_n.
PINNED_NOISE = {
    0.0: ((0.245563, 0.270258), (0.982881, 0.322633)),
    1.0: ((0.253326, 0.230673), (0.97966, 0.283026)),
    2.0: ((0.418311, 0.519188), (1.08545, 0.373663)),
    3.0: ((0.757779, 1.43625), (1.32552, 0.860507)),
    4.0: ((1.66183, 1.90065), (2.30539, 3.09475)),
    5.0: ((2.38123, 1.88805), (2.69454, 3.58277)),
}
PINNED_HITS = {"engagement_mad": 9, "param_mad": 10, "max_deviation": 7, "trials_to_90": 1}
PINNED_MEDIANS = {"engagement_mad": 1, "param_mad": 8, "max_deviation": 4, "trials_to_90": 2}
PINNED_CLAIMS = {"C1": True, "C2": True, "C3": False, "C4": False, "C5": True, "C6": True,
                 "C7": True, "C8": True, "C9": True, "C9h": True}


@pytest.fixture(scope="module")
def seed0():
    return evaluate_seed(get_config("calibrated"), SEED, runs=RUNS, tcds_runs=TCDS_RUNS)


def _close(got: float, pinned: tuple[float, float], n: int) -> bool:
    mean, std = pinned
    return abs(got - mean) <= HALF_SE * std / math.sqrt(n) + 1e-6 * abs(mean)


def test_table_means_pinned(seed0):
    out, _ = seed0
    bad = []
    for key, cells in PINNED.items():
        for d, (c, pin) in enumerate(zip(out.cells[key], cells, strict=True), start=1):
            if not _close(c.mean, pin, RUNS):
                bad.append(f"{key} D={d}: {c.mean:.6g} (pinned {pin[0]:.6g} +- "
                           f"{HALF_SE * pin[1] / math.sqrt(RUNS):.3g})")
    assert not bad, "; ".join(bad)


def test_table_stds_pinned(seed0):
    # the spread over runs too: within half the std's own standard error, which at n = 50 is
    # std / sqrt(2 (n - 1)) = 10 % of the std
    out, _ = seed0
    for key, cells in PINNED.items():
        got = np.array([c.std for c in out.cells[key]])
        pin = np.array([s for _, s in cells])
        np.testing.assert_allclose(got, pin, rtol=0.05, atol=1e-9, err_msg=key)


def test_score_and_claims_pinned(seed0):
    out, _ = seed0
    assert out.score.per_table() == PINNED_HITS
    assert out.dist.medians_in_iqr == PINNED_MEDIANS
    assert {c.id: c.passed for c in out.claims} == PINNED_CLAIMS


def test_fig1_and_fig6_pinned(seed0):
    _, pr = seed0
    for m, pin in PINNED_TCDS.items():
        got = float(pr.tcds.traces[m]["engagement"].mean())
        assert _close(got, pin, TCDS_RUNS), (m, got, pin)
    for s, (pin_e, pin_p) in PINNED_NOISE.items():
        r = pr.sweep[s]
        assert _close(float(r.metrics["engagement_mad"].mean()), pin_e, RUNS), s
        assert _close(float(r.metrics["param_mad"].mean()), pin_p, RUNS), s
