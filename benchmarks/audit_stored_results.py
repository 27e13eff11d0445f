"""Audit the original's stored results (bestModels100.csv, bestModels.csv) against this engine.

    python benchmarks/audit_stored_results.py [--runs 100] [--pool 2000] [--groups 20000]
                                              [--top 20] [--seed 0] [--all-rows]

Prints three tables (about a minute on one core with the defaults, two with --all-rows):

1. Per model, preset ``tcds-best``: the stored mean engagement, mean reward and ``ll_action``
   of bestModels100.csv against the mean of ``--runs`` simulated runs, each with
   z = (simulated - stored) / hypot(sd_sim, sd_stored) * sqrt(runs). ``ll_action`` is the
   original's statistic: per run, sum over the T + 1 decisions of log max(P(optimal action),
   1e-100) (``BBrobotDecides.m``, ``BBrunTask.m``), computed by replaying each simulated run's
   own decisions (:func:`engagerl.replay.ll_optimal_action`).
2. The copy check: for each model, whether bestModels100.csv's statistics and parameter vector
   equal those of bestModels.csv (grid-search winners of the original, each evaluated on 10 runs:
   ``nbSample = 10`` in ``BBparallelOpti.m``, best row by mean engagement in
   ``BBplotResultsOptim.m``).
3. The selection experiment: ``--pool`` runs at one parameter set, ``--groups`` random groups of
   10 of them (without replacement), and the ``--top`` groups with the highest mean engagement:
   the mean over those groups of each group's mean ± sd, against the stored row and the pool's
   unselected statistics. Cases, each against bestModels100.csv's row: fixed at bestModels.csv
   row 1's parameters and at its own (preset), sigma2q at its preset; ``--all-rows`` adds every
   row of bestModels.csv against itself. Last columns: the single best group's mean engagement,
   the fraction of all groups whose mean engagement reaches the stored value, and the stored
   value's z as a ``--runs``-run mean of the pool, (stored - pool mean) / (pool sd / sqrt(runs)).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from engagerl.engine import simulate
from engagerl.models import MODELS, params_from_row, parse_results, preset_params
from engagerl.replay import ll_optimal_action

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "tcds2018"
STATS = ("mean_reward", "std_reward", "mean_engagement", "std_engagement", "ll_action_mean",
         "ll_action_std", "ll_param_mean", "ll_param_std")
GROUP = 10  # runs per evaluation in the original's grid search (nbSample)


def run_set(model: str, params: dict[str, float], runs: int, seed: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-run mean engagement, mean reward and ll_action, in batches of 500 runs."""
    e, r, ll = [], [], []
    for start in range(0, runs, 500):
        n = min(500, runs - start)
        res = simulate(model, params, runs=n, seed=seed, trace=True,
                       run_ids=np.arange(start, start + n))
        assert res.trace is not None
        e.append(res.mean_engagement)
        r.append(res.mean_reward)
        ll.append(ll_optimal_action(model, params, res.trace))
    return np.concatenate(e), np.concatenate(r), np.concatenate(ll)


def z(sim: np.ndarray, ref_mean: float, ref_sd: float) -> float:
    return float((sim.mean() - ref_mean) / (np.hypot(sim.std(ddof=1), ref_sd) / np.sqrt(sim.size)))


def table_models(new: dict[str, dict[str, float]], runs: int, seed: int) -> None:
    print(f"1. bestModels100.csv against {runs} simulated runs (seed {seed}), preset tcds-best")
    print(f"{'model':<19}{'engagement stored':>18}{'simulated':>15}{'z':>6}"
          f"{'reward stored':>15}{'simulated':>11}{'z':>6}"
          f"{'ll_action stored':>18}{'simulated':>17}{'z':>6}")
    for m in MODELS:
        ref = new[m]
        e, r, ll = run_set(m, preset_params(m, "tcds-best"), runs, seed)
        print(f"{m:<19}"
              f"{ref['mean_engagement']:>10.3f} ± {ref['std_engagement']:<5.3f}"
              f"{e.mean():>8.3f} ± {e.std(ddof=1):<5.3f}"
              f"{z(e, ref['mean_engagement'], ref['std_engagement']):>+6.1f}"
              f"{ref['mean_reward']:>15.4f}{r.mean():>11.4f}"
              f"{z(r, ref['mean_reward'], ref['std_reward']):>+6.1f}"
              f"{ref['ll_action_mean']:>10.0f} ± {ref['ll_action_std']:<5.0f}"
              f"{ll.mean():>9.0f} ± {ll.std(ddof=1):<5.0f}"
              f"{z(ll, ref['ll_action_mean'], ref['ll_action_std']):>+6.1f}")


def table_copies(new: dict[str, dict[str, float]], old: dict[str, dict[str, float]]) -> None:
    print("\n2. bestModels100.csv rows against bestModels.csv rows")
    print(f"{'model':<19}{'statistics equal':>17}{'parameters equal':>18}   parameters differing")
    pnames = [f"p{i}" for i in range(1, 11)]
    for m in MODELS:
        same_stats = sum(new[m][k] == old[m][k] for k in STATS)
        diff = [f"{k} {old[m][k]:g} -> {new[m][k]:g}" for k in pnames if new[m][k] != old[m][k]]
        print(f"{m:<19}{f'{same_stats}/{len(STATS)}':>17}{'yes' if not diff else 'no':>18}"
              f"   {', '.join(diff) or '-'}")


def cell(x: np.ndarray, groups: np.ndarray, fmt: str) -> str:
    """Mean over `groups` (rows of run indices) of each group's mean, ± the mean of their sds."""
    return (f"{format(x[groups].mean(axis=1).mean(), fmt)} ± "
            f"{format(x[groups].std(axis=1, ddof=1).mean(), fmt)}")


def table_selection(cases: list[tuple[str, str, dict[str, float], dict[str, float]]],
                    runs: int, pool: int, groups: int, top: int, seed: int) -> None:
    print(f"\n3. Selection: {pool} runs per set (seed {seed}), {groups} random groups of {GROUP};"
          f" mean over the {top} groups with the highest mean engagement")
    print(f"{'case':<44}{'':<9}{'engagement':>14}{'reward':>18}{'ll_action':>17}"
          f"{'best group':>11}{'P(grp>=st)':>11}{f'z({runs}-run)':>12}")
    rng = np.random.default_rng(seed + 1)
    for label, model, params, ref in cases:
        e, r, ll = run_set(model, params, pool, seed)
        idx = np.array([rng.choice(pool, GROUP, replace=False) for _ in range(groups)])
        means = e[idx].mean(axis=1)
        best = idx[np.argsort(means)[::-1][:top]]

        frac = float(np.mean(means >= ref["mean_engagement"]))
        z_stored = (ref["mean_engagement"] - e.mean()) / (e.std(ddof=1) / np.sqrt(runs))
        print(f"{label:<44}{f'top {top}':<9}{cell(e, best, '.3f'):>14}{cell(r, best, '.4f'):>18}"
              f"{cell(ll, best, '.0f'):>17}{means.max():>11.3f}{frac:>11.4f}{z_stored:>+12.1f}")
        for name, stats in (
                ("all runs", (e.mean(), e.std(ddof=1), r.mean(), r.std(ddof=1), ll.mean(),
                              ll.std(ddof=1))),
                ("stored", tuple(ref[k] for k in ("mean_engagement", "std_engagement",
                                                   "mean_reward", "std_reward",
                                                   "ll_action_mean", "ll_action_std")))):
            print(f"{'':<44}{name:<9}{f'{stats[0]:.3f} ± {stats[1]:.3f}':>14}"
                  f"{f'{stats[2]:.4f} ± {stats[3]:.4f}':>18}"
                  f"{f'{stats[4]:.0f} ± {stats[5]:.0f}':>17}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=100,
                   help="runs per model in table 1, and the n of the z in table 3 (default 100)")
    p.add_argument("--pool", type=int, default=2000,
                   help="runs per parameter set in the selection experiment (default 2000)")
    p.add_argument("--groups", type=int, default=20000,
                   help="random 10-run groups drawn from each pool (default 20000)")
    p.add_argument("--top", type=int, default=20, help="best groups averaged (default 20)")
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument("--all-rows", action="store_true",
                   help="also run the selection experiment for every row of bestModels.csv")
    a = p.parse_args()
    if a.runs < 2 or a.pool < GROUP or a.groups < 1 or not 1 <= a.top <= a.groups:
        p.error("need --runs >= 2, --pool >= 10, --groups >= 1, 1 <= --top <= --groups")
    t0 = time.perf_counter()
    new = parse_results((DATA / "bestModels100.csv").read_text())
    old = parse_results((DATA / "bestModels.csv").read_text())
    table_models(new, a.runs, a.seed)
    table_copies(new, old)
    cases = [
        ("fixed, bestModels.csv row 1 (β 49.4, σ 15)", "fixed",
         params_from_row("fixed", old["fixed"]), new["fixed"]),
        ("fixed, preset (β 35, σ 19)", "fixed", preset_params("fixed", "tcds-best"),
         new["fixed"]),
        ("sigma2q, preset", "sigma2q", preset_params("sigma2q", "tcds-best"), new["sigma2q"]),
    ]
    if a.all_rows:
        cases += [(f"{m}, bestModels.csv row {i}", m, params_from_row(m, old[m]), old[m])
                  for i, m in enumerate(MODELS, start=1)]
    table_selection(cases, a.runs, a.pool, a.groups, a.top, a.seed)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
