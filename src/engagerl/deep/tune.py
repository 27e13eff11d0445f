"""The deep agents' tuning budget: a small grid per agent on the TCDS task, on tuning seeds.

    python -m engagerl.deep.tune --out deep-tuning            # the budget behind preset tuned
    python -m engagerl.deep.tune --agents pdqn --runs 1 --steps 1000 --out /tmp/t   # smoke

Each setting of :data:`GRIDS` runs ``--runs`` online runs of ``--steps`` decisions on the
TCDS task (:func:`engagerl.deep.run_online`, seed :data:`~engagerl.deep.presets.TUNING_SEED`,
which the comparison's evaluation seeds do not use) and is scored by its mean engagement over
all the decisions. ``DIR/tuning.csv`` gets one row per finished setting (rewritten atomically
after each, so an interrupted tuning loses at most the setting in progress, and the same
command resumes it); ``DIR/best.json`` names the best setting of each agent, the values the
``tuned`` preset ships (:data:`engagerl.deep.presets.PRESETS`), and the versions of Python,
the platform and :data:`STACK` it ran with (the scores move with them).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from engagerl.deep.presets import DEEP_AGENTS, TUNING_SEED
from engagerl.errors import UsageError

GRIDS: dict[str, list[dict[str, Any]]] = {
    # learning rate x rollout length (learning rates extended upwards while the best sat at
    # the top of the grid)
    "ppo": [{"learning_rate": lr, "n_steps": n, "batch_size": min(n, 64)}
            for lr in (3e-4, 1e-3, 3e-3, 1e-2, 3e-2) for n in (32, 128)],
    # learning rate only: SAC is the slowest agent per decision
    "sac": [{"learning_rate": lr} for lr in (3e-4, 1e-3, 3e-3, 1e-2, 3e-2)],
    # (Q, actor) learning rates x the exploration kept after the decay
    "pdqn": [{"learning_rate_q": q, "learning_rate_actor": x, "epsilon_end": eps}
             for q, x in ((1e-3, 1e-4), (1e-3, 1e-3), (3e-3, 3e-4)) for eps in (0.05, 0.2)],
}
"""The settings tried per agent (other hyperparameters: the dataclass defaults)."""

STACK = ("engagerl", "numpy", "torch", "stable-baselines3", "gymnasium")
"""Distributions whose versions a tuning records: a deep agent's learning, and so the best
setting's score, changes with them (PPO's recorded 1.424 gave 1.088 on another stack)."""


def stack_versions() -> dict[str, str]:
    """The Python, the platform and the versions of :data:`STACK` this process runs with
    ("not installed" for an absent one), as ``best.json`` records them."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in STACK:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


COLUMNS = ("agent", "setting", "runs", "steps", "seed", "mean_engagement", "sd_runs",
           "seconds")


def setting_key(agent: str, setting: dict[str, Any]) -> str:
    return agent + " " + json.dumps(setting, sort_keys=True)


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if rows and set(rows[0]) != set(COLUMNS):
        raise UsageError(f"{path} is not a tuning table of this version (columns "
                         f"{', '.join(rows[0])}); choose another --out")
    return rows


def write_rows(path: Path, rows: list[dict[str, str]]) -> None:
    from engagerl.io import atomic_open

    with atomic_open(path) as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        w.writerows(rows)


def best_settings(rows: list[dict[str, str]]) -> dict[str, dict[str, Any]]:
    """The best setting of each agent by mean engagement (ties: the first in the grid)."""
    out: dict[str, dict[str, Any]] = {}
    for agent in DEEP_AGENTS:
        mine = [r for r in rows if r["agent"] == agent]
        if mine:
            best = max(mine, key=lambda r: float(r["mean_engagement"]))
            out[agent] = {"setting": json.loads(best["setting"]),
                          "mean_engagement": float(best["mean_engagement"])}
    return out


def tune(agents: Sequence[str], *, runs: int, steps: int, seed: int, out: Path,
         progress: bool = True) -> dict[str, dict[str, Any]]:
    from engagerl.deep import run_online

    table = out / "tuning.csv"
    rows = read_rows(table)
    done = {(r["agent"], r["setting"], r["runs"], r["steps"], r["seed"]) for r in rows}
    todo = [(a, s) for a in agents for s in GRIDS[a]
            if (a, json.dumps(s, sort_keys=True), str(runs), str(steps), str(seed)) not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="deep tuning", unit="setting")
    try:
        for agent, setting in todo:
            t0 = time.perf_counter()
            e = run_online(agent, {}, steps=steps, runs=runs, seed=seed,
                           budget={"preset": "default", "params": setting})
            per_run = e.mean(axis=1)
            rows.append({"agent": agent, "setting": json.dumps(setting, sort_keys=True),
                         "runs": str(runs), "steps": str(steps), "seed": str(seed),
                         "mean_engagement": repr(float(per_run.mean())),
                         "sd_runs": repr(float(per_run.std(ddof=1)) if runs > 1 else 0.0),
                         "seconds": f"{time.perf_counter() - t0:.1f}"})
            write_rows(table, rows)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    # The best of the current grid, at these runs, steps and seed (a table may also hold rows
    # of other budgets, or of settings since dropped from the grid).
    grid = {(a, json.dumps(s, sort_keys=True)) for a in GRIDS for s in GRIDS[a]}
    best = best_settings([r for r in rows if r["runs"] == str(runs)
                          and r["steps"] == str(steps) and r["seed"] == str(seed)
                          and (r["agent"], r["setting"]) in grid])
    from engagerl.io import atomic_open

    with atomic_open(out / "best.json") as fh:
        json.dump({"command": " ".join(["python -m engagerl.deep.tune", *sys.argv[1:]]),
                   "runs": runs, "steps": steps, "seed": seed, "versions": stack_versions(),
                   "best": best}, fh, indent=2)
        fh.write("\n")
    return best


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m engagerl.deep.tune",
        description="Tune the deep agents on the TCDS task (a small grid per agent, online "
                    "runs on tuning seeds); writes DIR/tuning.csv and DIR/best.json. "
                    "Re-running the same command resumes.")
    p.add_argument("--agents", default=",".join(DEEP_AGENTS),
                   help=f"comma-separated agents (default {','.join(DEEP_AGENTS)})")
    p.add_argument("--runs", type=int, default=2, help="online runs per setting (2)")
    p.add_argument("--steps", type=int, default=5000,
                   help="decisions per run (5000: the whole TCDS task)")
    p.add_argument("--seed", type=int, default=TUNING_SEED,
                   help=f"tuning seed (default {TUNING_SEED}, not an evaluation seed)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        agents = [a for a in args.agents.split(",") if a]
        bad = [a for a in agents if a not in DEEP_AGENTS]
        if bad or not agents:
            raise UsageError(f"unknown deep agent(s) {', '.join(bad) or '(none)'}; valid: "
                             f"{', '.join(DEEP_AGENTS)}")
        if args.runs < 1 or not 1 <= args.steps <= 5000:
            raise UsageError("--runs must be >= 1 and --steps lie in 1..5000")
        from engagerl.io import check_output_dir

        out = check_output_dir(args.out)
        read_rows(out / "tuning.csv")  # refuse a foreign table before any work
        out.mkdir(parents=True, exist_ok=True)
        best = tune(agents, runs=args.runs, steps=args.steps, seed=args.seed, out=out,
                    progress=not args.no_progress)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for agent, b in best.items():
        print(f"{agent:5s} best {json.dumps(b['setting'], sort_keys=True)}  "
              f"mean engagement {b['mean_engagement']:.3f}")
    print(f"wrote {out / 'tuning.csv'} and {out / 'best.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["GRIDS", "STACK", "best_settings", "main", "stack_versions", "tune"]
