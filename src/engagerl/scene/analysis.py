"""What the physical head changes: KS tests, the head's transfer of gaze spread, paired runs.

``python -m engagerl.scene.analysis`` prints three tables (about 2 minutes on one core):

1. **KS.** For a fixed parameter error ``|theta - mu*|``, the tracker's yaw deviations from the
   pointed cube divided by the abstract channel's standard deviation
   ``sqrt((hp_k |theta - mu*|)^2 + sigma_n^2)`` against a standard normal (one-sample KS), and
   each trial's mean squared deviation against draws of the abstract channel itself
   (:func:`engagerl.kernels.headpose.sample_msd2`, two-sample KS); ideal and physical head.
2. **Transfer.** The RMS deviation the tracker reports against the one the person's gaze
   targets had, and the implied H_hat, for several parameter errors: where the head's lag
   starts to hide the person's disengagement.
3. **Paired runs.** Tables I-IV metrics of the same runs (same seeds: same person, same agent)
   with the physical and the ideal head, durations 1, 5 and 10: the mean paired difference and
   its standard error, which isolates the head's dynamics from run-to-run variation.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from engagerl.experiments.configs import get_config
from engagerl.experiments.paper import TABLES
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.scene.session import scene_impulses
from engagerl.scene.sim import Interaction, SceneSettings

WARMUP = 5


def _head(physical: SceneSettings, ideal: bool) -> SceneSettings:
    return replace(physical, ideal_head=ideal)


def deviations(exp: HeadposeExperiment, settings: SceneSettings, error: float, trials: int,
               seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-trial (tracker deviations, gaze-target deviations) at a fixed parameter error.

    The first ``WARMUP`` trials are left out: in them the head turns from the robot to the cube.
    """
    task = exp.task(np.full(trials + WARMUP, exp.mu_base))
    inter = Interaction(task, settings, seed=seed)
    yaw = np.empty((trials, task.hp_n_obs))
    gaze = np.empty_like(yaw)
    cube = float(inter.task.cube_yaws[0])
    for t in range(-WARMUP, trials):
        rec = inter.trial(exp.optimal_action, exp.mu_base + error)
        if t >= 0:
            yaw[t] = rec.yaw - cube
            gaze[t] = rec.gaze - cube
    s = math.hypot(task.hp_k * error, task.sigma_n)
    return yaw, gaze, s


def ks_table(exp: HeadposeExperiment, errors: Sequence[float], trials: int, seed: int,
             physical: SceneSettings) -> str:
    from scipy import stats

    from engagerl.kernels.headpose import sample_msd2
    from engagerl.kernels.rng import new_state

    task = exp.task([exp.mu_base])
    lines = ["| head | abs(theta - mu*) | KS D (yaw / s vs N(0,1)) | p | "
             "KS D (MSD^2 vs abstract) | p |", "|---|---|---|---|---|---|"]
    for ideal in (True, False):
        for err in errors:
            yaw, _, s = deviations(exp, _head(physical, ideal), err, trials, seed)
            one = stats.kstest(yaw.ravel() / s, "norm")
            rng = new_state(seed, 1)
            ref = np.array([sample_msd2(rng, task.hp_k * err, task.sigma_n, task.hp_n_obs)
                            for _ in range(10 * trials)])
            two = stats.ks_2samp((yaw ** 2).mean(axis=1), ref)
            lines.append(f"| {'ideal' if ideal else 'physical'} | {err:g} | "
                         f"{one.statistic:.3f} | {one.pvalue:.3g} | {two.statistic:.3f} | "
                         f"{two.pvalue:.3g} |")
    return "\n".join(lines)


def transfer_table(exp: HeadposeExperiment, errors: Sequence[float], trials: int, seed: int,
                   physical: SceneSettings) -> str:
    from engagerl.headpose.estimator import EngagementEstimator

    task = exp.task([exp.mu_base])
    est = EngagementEstimator.from_task(task)
    lines = ["| abs(theta - mu*) | gaze RMS (deg) | tracked RMS, ideal | tracked RMS, physical "
             "| H_hat ideal | H_hat physical |", "|---|---|---|---|---|---|"]
    for err in errors:
        row = [f"{err:g}"]
        hh = []
        for ideal in (True, False):
            yaw, gaze, _ = deviations(exp, _head(physical, ideal), err, trials, seed)
            if ideal:
                row.append(f"{math.sqrt(np.mean(gaze ** 2)):.2f}")
            row.append(f"{math.sqrt(np.mean(yaw ** 2)):.2f}")
            hh.append(np.mean([est.implied_h(y, 0.0) for y in yaw]))
        row += [f"{h:+.3f}" for h in hh]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def paired_table(exp: HeadposeExperiment, durations: Sequence[int], runs: int, seed: int,
                 physical: SceneSettings) -> str:
    phys = scene_impulses(exp, durations, runs=runs, seed=seed, settings=physical)
    ideal = scene_impulses(exp, durations, runs=runs, seed=seed,
                           settings=_head(physical, True))
    lines = ["| table | D | physical | ideal | paired difference (SE) |",
             "|---|---|---|---|---|"]
    for t in TABLES:
        for d in durations:
            a, b = phys[d].metrics[t.key], ideal[d].metrics[t.key]
            diff = a - b
            se = diff.std(ddof=1) / math.sqrt(diff.size)
            lines.append(f"| {t.number} | {d} | {a.mean():.3f} | {b.mean():.3f} | "
                         f"{diff.mean():+.3f} ({se:.3f}) |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="calibrated")
    ap.add_argument("--trials", type=int, default=400, help="trials per KS/transfer cell (400)")
    ap.add_argument("--runs", type=int, default=10, help="paired runs per duration (10)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--head-peak-speed", type=float, default=SceneSettings().head_peak_speed,
                    help="the physical head's peak speed, deg/s (default 300)")
    ap.add_argument("--no-paired", action="store_true", help="skip the paired runs (table 3)")
    args = ap.parse_args(argv)
    exp = get_config(args.config)
    physical = SceneSettings(head_peak_speed=args.head_peak_speed)
    print(f"config {exp.name}, seed {args.seed}, physical head peak speed "
          f"{physical.head_peak_speed:g} deg/s\n")
    print(ks_table(exp, (2.0, 10.0, 30.0), args.trials, args.seed, physical), "\n")
    print(transfer_table(exp, (0.0, 2.0, 5.0, 10.0, 20.0, 40.0), args.trials, args.seed,
                         physical), "\n")
    if not args.no_paired:
        print(paired_table(exp, (1, 5, 10), args.runs, args.seed, physical))


if __name__ == "__main__":
    main()
