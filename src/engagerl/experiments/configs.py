"""Named configurations of the head-pose experiments.

``spec-first-try`` is the first reading of docs/model.md#open-choices; ``calibrated`` is what
``engagerl calibrate`` selected (the comments give the command, its seed and its score);
``calibrated-meta-off`` is the former fit, whose tau2 = 1 switched the meta-learning off.
"""

from __future__ import annotations

import math

from engagerl.errors import UsageError
from engagerl.experiments.settings import HeadposeExperiment

SPEC_FIRST_TRY = HeadposeExperiment(
    name="spec-first-try",
    description="The first try: the agent settings of later code by one of the authors "
                "for non-stationary tasks, w = sqrt(10), continuous sampling, one action "
                "(pointing), 200 trials with the perturbation after trial 100.",
    agent={"gamma": 0.7, "alpha_c": 0.1, "alpha_a": 0.5, "alpha_q": 0.4, "tau1": 10.0,
           "tau2": 5.0, "mu": 0.1, "gain": 20.0},
    person={"width": math.sqrt(10.0), "hp_width": math.sqrt(10.0), "hp_k": 1.0,
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=100,
    window=100,
)

# Selected by (one core, NUMBA_NUM_THREADS=1, 19 min 45 s wall on the project's 2-core machine):
#   engagerl calibrate --seed 7000 --samples 600 --agents 8 --runs 50 --generations 60 \
#       --children 32 --elite 8 --refine-runs 150 --validate 12 --validate-runs 400
# starting from spec-first-try, in the search space of calibration.SEARCH_SPACE, which keeps the
# meta-learning active (tau2 / tau1 in [2, 100]; mu and gain through meta_drive = mu tau2 and
# sigma_drive, each over a range that moves beta and sigma) and searches the sigma rule
# (meta_sigma: the TCDS code's accumulated m1, or the seed paper's Eq. 8 as printed, the trend).
# Score of the selected candidate in the calibration's validation stage (400 runs, seed 7002):
# 30/40 table means inside the paper's IQR (Table I 10/10, II 10/10, III 9/10, IV 1/10),
# normalised distance 1.448; head-pose claims C5, C6, C7, C8 and C9h hold, C4 fails.
# The search coordinates of that run's best.json: tau_ratio 13.0672705143574, meta_drive
# 0.6256135025423469, sigma_drive 6.497712154523837; the values below are the parameters they
# resolve to (calibration.agent_params), unrounded.
CALIBRATED = HeadposeExperiment(
    name="calibrated",
    description="The first try's choices with the open settings fitted to Tables I-IV and claims "
                "C4-C8, C9h by `engagerl calibrate --seed 7000` (budget in configs.py), with the "
                "meta-learning kept active (tau2 / tau1 = 13.1) and sigma read from the trend "
                "of the reward averages as in the seed paper's Eq. 8 (meta_sigma = 'eq8').",
    fitted=("person.width", "person.hp_width", "person.hp_k", "person.hp_noise_correction",
            "person.hp_msd_reference", "person.sampling", "meta_sigma", "agent.gamma",
            "agent.alpha_c", "agent.alpha_a", "agent.tau1", "agent.tau2", "agent.mu",
            "agent.gain", "protocol.onset", "protocol.window"),
    provenance="`engagerl calibrate --seed 7000 --samples 600 --agents 8 --runs 50 "
               "--generations 60 --children 32 --elite 8 --refine-runs 150 --validate 12 "
               "--validate-runs 400` (19.7 min on one core; 6741 candidates); the selected "
               "candidate scored 30/40 means inside the paper's IQR and held claims C5, C6, C7, "
               "C8 and C9h (of C4-C8, C9h) in that validation (400 runs, seed 7002).",
    meta_sigma="eq8",
    agent={"gamma": 0.5, "alpha_c": 0.7703139572416998, "alpha_a": 0.448064317614641,
           "alpha_q": 0.4, "tau1": 1.9471851027656872, "tau2": 25.44439447936605,
           "mu": 0.024587478513182295, "gain": 264.2691543600196},
    person={"width": 1.7914638507162084, "hp_width": 2.6545118857704364,
            "hp_k": 1.1624201852235458, "hp_noise_correction": True, "hp_msd_reference": "mean",
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=300,
    window=100,
)

# The previous fit, kept for comparison and labelled: `engagerl calibrate --seed 4000` with
# that revision's defaults (--samples 200 --agents 8 --runs 50 --generations 40 --children 16
# --elite 6 --refine-runs 150 --validate 8 --validate-runs 400) in the former search space,
# where tau2 could fall to 1. It chose tau2 = 1: the long-term reward average then equals the
# short-term one, m1 stays 0, beta = 2 and sigma = 1 throughout: meta-learning off. Its
# validation (400 runs, seed 4002): 26/40 table means inside the IQR, claims C5, C6, C8. That
# command no longer reproduces it (the search space changed); the values are that run's.
CALIBRATED_META_OFF = HeadposeExperiment(
    name="calibrated-meta-off",
    description="The former fit (`engagerl calibrate --seed 4000`, former search space), "
                "kept for comparison: tau2 = 1 switches the meta-learning off (m1 stays 0, "
                "beta = 2, sigma = 1 throughout), so this is not the paper's algorithm at work.",
    fitted=("person.width", "person.hp_width", "person.hp_k", "person.hp_noise_correction",
            "person.hp_msd_reference", "person.sampling", "agent.gamma", "agent.alpha_c",
            "agent.alpha_a", "agent.tau1", "agent.tau2", "agent.mu", "agent.gain",
            "protocol.onset", "protocol.window"),
    provenance="`engagerl calibrate --seed 4000` of the former revision (search space with "
               "tau2 in [1, 50]; 200 x 8 random candidates at 50 runs, 40 generations of 6 "
               "lineages at 150 runs, 8 validated at 400 runs): 26/40 means inside the paper's "
               "IQR, claims C5, C6, C8 in that validation (seed 4002). Meta-learning off.",
    agent={"gamma": 0.7701022059677257, "alpha_c": 0.8562593996187864,
           "alpha_a": 1.3982452962232075, "alpha_q": 0.4, "tau1": 2.775124127249621,
           "tau2": 1.0, "mu": 0.019242430682086812, "gain": 171.13551043070203},
    person={"width": 2.3846118970199446, "hp_width": 2.3849900480396715,
            "hp_k": 2.4573076374133804, "hp_noise_correction": False, "hp_msd_reference": "mean",
            "sampling": "continuous", "n_actions": 1, "sigma_n": 1.0, "hp_n_obs": 5},
    onset=100,
    window=60,
)

CONFIGS: dict[str, HeadposeExperiment] = {
    c.name: c for c in (CALIBRATED, CALIBRATED_META_OFF, SPEC_FIRST_TRY)}
DEFAULT_CONFIG = "calibrated"


def get_config(name: str) -> HeadposeExperiment:
    try:
        return CONFIGS[name]
    except KeyError:
        raise UsageError(f"unknown experiment configuration {name!r}; valid: "
                         f"{', '.join(CONFIGS)}") from None
