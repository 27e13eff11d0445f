"""Fair tuning: the same random-search budget for every kernel agent (docs/baselines.md).

Stage 1 is the shipped sweep file ``<model>-tuned`` (10000 random settings x 2 runs of the TCDS
task, seed 1201, every parameter the model uses). Stage 2 re-runs the ``top`` best settings of
stage 1 ``runs`` times with another seed (1202) and keeps the best, so the winner is not the
luckiest of 10000 two-run means. Both stages use seeds the comparison never uses
(:func:`engagerl.experiments.protocols.protocol_seed` derives the evaluation seeds).
The result is the ``tuned`` preset: ``engagerl/data/tuned.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from engagerl.errors import UsageError
from engagerl.io import atomic_open, check_output_dir, check_output_file, read_text
from engagerl.models import DEFAULTS, MODELS, get_model

STAGE2_TOP = 20
STAGE2_RUNS = 100
STAGE2_SEED = 1202
TUNED_FORMAT = 1


TASKS = ("tcds", "headpose")
"""Where the tuning runs: the TCDS task, or the head-pose step protocol (its own preset)."""


def sweep_name(model: str, task: str = "tcds") -> str:
    """The shipped sweep file of a model's stage 1."""
    return f"{model}-tuned" if task == "tcds" else f"{model}-{task}-tuned"


def _executor(workers: int) -> Any:
    from engagerl.sweep.executors import InProcessExecutor, LocalExecutor

    return InProcessExecutor() if workers == 1 else LocalExecutor(workers)


def tune_model(model: str, out_dir: Path, *, top: int = STAGE2_TOP, runs: int = STAGE2_RUNS,
               seed: int = STAGE2_SEED, workers: int = 1, progress: bool | None = None,
               task: str = "tcds") -> dict[str, Any]:
    """Both stages for one model; returns its entry of the preset file."""
    from engagerl.sweep import load_results, load_spec, run_sweep
    from engagerl.sweep.analyze import best_table
    from engagerl.sweep.spec import Axis

    m = get_model(model)
    spec = load_spec(sweep_name(model, task))
    t0 = time.perf_counter()
    run_sweep(spec, out_dir / "search", executor=_executor(workers), progress=progress)
    manifest, df = load_results(out_dir / "search")
    names = list(manifest["sweep"]["swept"])
    first = best_table(df, manifest, top=top)
    fixed = {k: v for k, v in spec.params.items()
             if k in m.uses and k not in names and v != DEFAULTS[k]}
    # Stage 2: the same sweep (task, fixed parameters) with the `top` settings as a list.
    stage2 = replace(spec, name=f"{spec.name}-top{top}", seed=seed, runs=runs, grid=(),
                     random=(), samples=0, store_runs=True,
                     listed=tuple(Axis(n, tuple(float(x) for x in first[n])) for n in names),
                     description=f"the {top} best of {spec.name}, {runs} fresh runs each")
    run_sweep(stage2, out_dir / "top", executor=_executor(workers), progress=progress)
    manifest2, df2 = load_results(out_dir / "top")
    best = best_table(df2, manifest2, top=1).iloc[0]
    params = {**fixed, **{n: float(best[n]) for n in names}}
    return {
        "params": params,
        "search": {"sweep": spec.name, "samples": spec.samples, "runs": spec.runs,
                   "seed": spec.seed, "best_stage1_mean": float(first["engagement_mean"].iloc[0])},
        "stage2": {"top": top, "runs": runs, "seed": seed,
                   "engagement_mean": float(best["engagement_mean"]),
                   "engagement_std": float(best["engagement_std"]),
                   # stage 2's settings are stage 1's best, in rank order
                   "stage1_rank": int(best["setting"]) + 1},
        "seconds": round(time.perf_counter() - t0, 1),
    }


def tune(models: Sequence[str], out_dir: str | Path, preset_file: str | Path, *,
         command: str, top: int = STAGE2_TOP, runs: int = STAGE2_RUNS, seed: int = STAGE2_SEED,
         workers: int = 1, progress: bool | None = None, task: str = "tcds",
         note: Callable[[str], None] = print) -> dict[str, Any]:
    """Tune each model (resuming finished sweeps in ``out_dir``) and write the preset file.

    The file gets one entry per model; entries of models not tuned now are kept from an
    existing file, so models may be tuned in separate calls.
    """
    for name in models:
        get_model(name)
    if task not in TASKS:
        raise UsageError(f"unknown tuning task {task!r}; valid: {', '.join(TASKS)}")
    if top < 1 or runs < 1:
        raise UsageError("--top and --runs must be >= 1")
    from engagerl.sweep import load_spec

    for name in models:  # stage 2 re-runs `top` of stage 1's settings: there must be as many
        n = load_spec(sweep_name(name, task)).n_settings
        if top > n:
            raise UsageError(f"--top {top} is more than the {n} settings of stage 1 "
                             f"({sweep_name(name, task)})")
    out = check_output_dir(out_dir)
    preset_path = Path(preset_file)
    check_output_file(preset_path, inputs=[], what="--preset-file")
    data: dict[str, Any] = {"format": TUNED_FORMAT, "task": task, "models": {}}
    if preset_path.exists():
        try:
            data = json.loads(read_text(preset_path, what="--preset-file"))
        except (ValueError, RecursionError) as exc:
            raise UsageError(f"{preset_path}: not a tuned-preset file ({exc}); choose another "
                             "--preset-file") from None
        if not isinstance(data, dict) or not isinstance(data.get("models"), dict):
            raise UsageError(f"{preset_path}: not a tuned-preset file (no \"models\" object); "
                             "choose another --preset-file")
    for name in models:
        entry = tune_model(name, out / name, top=top, runs=runs, seed=seed, workers=workers,
                           progress=progress, task=task)
        entry["command"] = command
        data["models"][name] = entry
        data["models"] = {k: data["models"][k] for k in MODELS if k in data["models"]}
        with atomic_open(preset_path) as fh:  # after each model: a stop loses nothing done
            json.dump(data, fh, indent=1, sort_keys=False)
            fh.write("\n")
        s2 = entry["stage2"]
        note(f"{name}: {s2['engagement_mean']:.3f} +- {s2['engagement_std']:.3f} "
             f"({s2['runs']} runs, seed {s2['seed']}; stage-1 rank {s2['stage1_rank']}) "
             f"in {entry['seconds']:.0f} s")
    return data
