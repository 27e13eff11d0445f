"""Named configurations of the head-pose experiments.

``spec-first-try`` is the starting point of SPEC.md B; ``calibrated`` is what
``engagerl calibrate`` selected (see its docstring for the command and the score).
"""

from __future__ import annotations

import math

from engagerl.errors import UsageError
from engagerl.experiments.settings import HeadposeExperiment

SPEC_FIRST_TRY = HeadposeExperiment(
    name="spec-first-try",
    description="SPEC.md B's first try: the agent settings of later code by one of the authors "
                "for non-stationary tasks, w = sqrt(10), continuous sampling, one action "
                "(pointing), 200 trials with the perturbation after trial 100.",
    agent={"gamma": 0.7, "alpha_c": 0.1, "alpha_a": 0.5, "alpha_q": 0.4, "tau1": 10.0,
           "tau2": 5.0, "mu": 0.1, "gain": 20.0},
    person={"width": math.sqrt(10.0), "hp_width": math.sqrt(10.0), "hp_k": 1.0,
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=100,
    window=100,
)

# Selected by:
#   engagerl calibrate --seed 4000
# with the defaults of that command (--samples 200 --agents 8 --runs 50 --generations 40
# --children 16 --elite 6 --refine-runs 150 --validate 8 --validate-runs 400), starting from
# spec-first-try. Score of the selected candidate in the calibration's validation stage (400
# runs, seed 4002): 26/40 table means inside the paper's IQR (Table I 9/10, II 10/10, III 1/10,
# IV 6/10), normalised distance 0.708; of the head-pose claims C5, C6 and C8 hold, C4 and C7 fail.
# The same command with --seed 1000 ended in another basin (grid sampling, w = 0.82): 15/40 with
# C5-C8 holding. Values below are the candidate's, unrounded (best.json of that run).
CALIBRATED = HeadposeExperiment(
    name="calibrated",
    description="SPEC.md B's choices with the open settings fitted to Tables I-IV and claims "
                "C4-C8 by `engagerl calibrate --seed 4000`. Note tau2 = 1: the long-term reward "
                "average then equals the short-term one, m1 stays 0, and the agent explores with "
                "the constant sigma = 1 (beta = 2): the fit found the tables best matched without "
                "active exploration.",
    fitted=("person.width", "person.hp_width", "person.hp_k", "person.hp_noise_correction",
            "person.hp_msd_reference", "person.sampling", "agent.gamma", "agent.alpha_c",
            "agent.alpha_a", "agent.tau1", "agent.tau2", "agent.mu", "agent.gain",
            "protocol.onset", "protocol.window"),
    provenance="`engagerl calibrate --seed 4000` (defaults otherwise: 200 x 8 random candidates "
               "at 50 runs, 40 generations of 6 lineages at 150 runs, the 8 best validated at 400 "
               "runs); the selected candidate scored 26/40 means inside the paper's IQR and held "
               "claims C5, C6, C8 (of C4-C8) in that validation (seed 4002).",
    agent={"gamma": 0.7701022059677257, "alpha_c": 0.8562593996187864,
           "alpha_a": 1.3982452962232075, "alpha_q": 0.4, "tau1": 2.775124127249621,
           "tau2": 1.0, "mu": 0.019242430682086812, "gain": 171.13551043070203},
    person={"width": 2.3846118970199446, "hp_width": 2.3849900480396715,
            "hp_k": 2.4573076374133804, "hp_noise_correction": False, "hp_msd_reference": "mean",
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=100,
    window=60,
)

# The lineage of `engagerl calibrate --seed 1000` (same defaults) whose best candidate held all
# five head-pose claims C4-C8 in the validation stage (400 runs, seed 1002), with 10/40 table
# means inside the paper's IQR (only Table II): the person tolerates a 5-unit error (w = 3.6),
# so perturbations barely lower engagement. Kept to show the trade-off between the tables and
# the claims; the run's overall best (23/40, C5 and C6) is close to `calibrated`.
CALIBRATED_CLAIMS = HeadposeExperiment(
    name="calibrated-claims",
    description="The candidate of `engagerl calibrate --seed 1000` that held every head-pose "
                "claim (C4-C8) but placed only 10/40 table means inside the paper's IQR: a "
                "tolerant person (w = 3.6) whose engagement perturbations barely lower. As in "
                "`calibrated`, tau2 = 1 leaves sigma = 1 throughout.",
    fitted=CALIBRATED.fitted,
    provenance="`engagerl calibrate --seed 1000` (defaults otherwise); of the 8 candidates "
               "validated at 400 runs (seed 1002), the one that held C4-C8, with 10/40 means "
               "inside the paper's IQR (the run's best by points: 23/40 with C5, C6).",
    agent={"gamma": 0.7078507717388764, "alpha_c": 0.06352589694395831,
           "alpha_a": 1.5925835434962168, "alpha_q": 0.4, "tau1": 12.760097480509902,
           "tau2": 1.0, "mu": 0.0005722214594472026, "gain": 1.0436045209511178},
    person={"width": 3.6259572036076517, "hp_width": 4.178115306593979,
            "hp_k": 0.6164526983574796, "hp_noise_correction": False, "hp_msd_reference": "mean",
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=200,
    window=30,
)

CONFIGS: dict[str, HeadposeExperiment] = {
    c.name: c for c in (CALIBRATED, CALIBRATED_CLAIMS, SPEC_FIRST_TRY)}
DEFAULT_CONFIG = "calibrated"


def get_config(name: str) -> HeadposeExperiment:
    try:
        return CONFIGS[name]
    except KeyError:
        raise UsageError(f"unknown experiment configuration {name!r}; valid: "
                         f"{', '.join(CONFIGS)}") from None
