"""The ``engagerl scene`` subcommand (registered by engagerl.cli).

This module imports nothing optional at load time, so ``engagerl --help`` works without the
``scene`` extra; the command itself says in one line that it needs it (exit status 2).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from engagerl.errors import UsageError

if TYPE_CHECKING:
    from collections.abc import Iterable

    import numpy as np

    from engagerl.experiments.settings import HeadposeExperiment
    from engagerl.scene.session import SceneRun
    from engagerl.scene.sim import SceneSettings

EXTRA_HINT = "pip install 'engagerl[scene]'"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "scene", help="run the online agent in the 3D interaction scene (MuJoCo; extra 'scene')",
        description="Run the online agent in the MuJoCo scene (a robot points at one of six "
                    "cubes, a person's head turns) under one of the reproduction's protocols. "
                    "Writes DIR/trials.csv (one row per trial; readable by 'engagerl replay "
                    "--log'), DIR/summary.png, DIR/session.json and, with --video, "
                    "DIR/scene.mp4. See docs/scene.md.")
    p.add_argument("--model", default=None, metavar="NAME",
                   help="agent model (default: the configuration's, meta)")
    p.add_argument("--config", default="calibrated", metavar="NAME",
                   help="experiment configuration of the head-pose experiments: agent, person, "
                        "estimator and protocol settings (default: calibrated)")
    p.add_argument("--protocol", default="impulse", choices=("step", "impulse", "noise"),
                   help="mu* schedule: step changes every step_period trials, an impulse of "
                        "--duration trials after onset, or the noise protocol's "
                        "noise_duration-trial impulse at --sigma-n (default: impulse)")
    p.add_argument("--trials", type=int, default=None, metavar="N",
                   help="trials (default: the protocol's length, onset + window for impulse "
                        "and noise, step_period x step_count for step)")
    p.add_argument("--duration", type=int, default=None, metavar="D",
                   help="impulse: perturbed trials (default: the longest duration of Fig. 4, 10)")
    p.add_argument("--sigma-n", type=float, default=None, metavar="DEG",
                   help="head-pose measurement noise in degrees (default: the configuration's; "
                        "noise protocol: the largest level of its sweep)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--scene", default=None, metavar="K=V,...",
                   help="scene settings, e.g. head_peak_speed=200,trial_duration=1.5 "
                        "(see docs/scene.md)")
    p.add_argument("--ideal-head", action="store_true",
                   help="the head reaches each gaze target at once (no lag): the abstract "
                        "channel's statistics")
    p.add_argument("--video", action="store_true",
                   help="also write DIR/scene.mp4 (overview camera, 320x240, 25 fps)")
    p.add_argument("--video-trials", type=int, default=None, metavar="N",
                   help="with --video: film only the first N trials (default: all)")
    p.add_argument("--snapshot", default=None, metavar="FILE.png",
                   help="also save the overview camera (480x360) during the last trial's "
                        "pointing gesture")
    p.add_argument("--tables", action="store_true",
                   help="instead of one session: Tables I-IV (impulse durations of the "
                        "configuration) in the scene and in the abstract channel, --runs runs "
                        "each; writes DIR/tables.md and DIR/tables.json")
    p.add_argument("--runs", type=int, default=None, metavar="R",
                   help="with --tables: runs per duration (default: the configuration's, 50)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with --tables: worker processes for the scene's runs (default: the "
                        "cores this process may use); the tables are the same bit for bit "
                        "whatever N")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_scene)


def require_extra() -> None:
    """One line, exit 2 (through UsageError), when the scene's packages are missing."""
    missing = []
    for name in ("mujoco", "imageio", "matplotlib"):
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
        except RuntimeError as exc:  # mujoco refuses an unknown MUJOCO_GL at import
            raise UsageError(f"cannot load {name}: {exc}; use MUJOCO_GL=egl (headless) or "
                             "osmesa") from None
    if missing:
        raise UsageError(f"the scene needs the optional extra 'scene' (missing: "
                         f"{', '.join(missing)}); install it with: {EXTRA_HINT}")


def cmd_scene(args: argparse.Namespace) -> int:
    from engagerl.io import check_output_dir
    from engagerl.kernels.rng import check_seed
    from engagerl.models import parse_kv

    out = check_output_dir(args.out)
    seed = check_seed(args.seed)
    if args.video_trials is not None and args.video_trials < 1:
        raise UsageError("--video-trials must be >= 1")
    if args.sigma_n is not None and not (args.sigma_n >= 0 and args.sigma_n < float("inf")):
        raise UsageError("--sigma-n must be a finite number >= 0")
    if args.duration is not None and args.protocol != "impulse":
        raise UsageError("--duration applies to --protocol impulse only")

    from engagerl.experiments.configs import get_config
    from engagerl.models import get_model
    from engagerl.scene.session import SceneRun, protocol_schedule
    from engagerl.scene.sim import SceneSettings, scene_setting_names

    exp = get_config(args.config)
    model = get_model(args.model or exp.model).name
    settings = SceneSettings().with_overrides(
        parse_kv(args.scene, tuple(scene_setting_names()), "scene setting"))
    if args.ideal_head:
        settings = SceneSettings(**{**settings.__dict__, "ideal_head": True})
    if args.tables:
        require_extra()
        return _tables(args, exp, settings, seed, out)
    if args.runs is not None:
        raise UsageError("--runs applies to --tables only")
    if args.workers is not None:
        raise UsageError("--workers applies to --tables only (one session runs in one "
                         "process)")
    mu = protocol_schedule(exp, args.protocol, trials=args.trials, duration=args.duration)
    sigma_n = args.sigma_n
    if sigma_n is None and args.protocol == "noise":
        sigma_n = max(exp.noise_levels)
    task = exp.task(mu, sigma_n=sigma_n)
    snapshot = None
    if args.snapshot:
        from engagerl.io import check_output_file, check_png_name

        check_png_name(args.snapshot, what="--snapshot")
        snapshot = check_output_file(args.snapshot, what="--snapshot", create_parents=True)
    require_extra()  # after every check of the arguments, which need no MuJoCo
    session = SceneRun.start(model, exp, task, settings, seed=seed)
    n = session.interaction.steps
    n_video = 0 if not args.video else min(n, args.video_trials or n)

    from tqdm import tqdm

    bar = tqdm(total=n, desc="scene", unit="trial", file=sys.stderr, disable=args.no_progress)
    try:
        if n_video or snapshot is not None or settings.tracker == "camera":
            session.interaction.physics.render("overview", 320, 240)  # fails early without GL
        if n_video:
            _run_with_video(session, n_video, out / "scene.mp4", bar)
        while session.trials_done < n - (1 if args.snapshot else 0):
            session.step()
            bar.update(1)
        if snapshot is not None and session.trials_done < n:
            _snapshot(session, snapshot)
            bar.update(1)
    finally:
        bar.close()
        session.interaction.physics.close()

    from engagerl.io import atomic_open, write_csv_atomic
    from engagerl.scene.video import summary_plot

    cols = session.columns()
    write_csv_atomic(out / "trials.csv", cols)
    title = (f"{model}, config {exp.name}, protocol {args.protocol}, seed {seed}"
             f"{', ideal head' if settings.ideal_head else ''}")
    summary_plot(cols, out / "summary.png", title=title)
    manifest = {"model": model, "config": exp.name, "protocol": args.protocol, "seed": seed,
                "trials": n, "sigma_n": task.sigma_n, "duration": args.duration,
                "scene": {k: (list(v) if isinstance(v, tuple) else v)
                          for k, v in settings.__dict__.items()},
                "experiment": exp.describe(), "video_trials": n_video,
                "replay": replay_hint(model, exp, out / "trials.csv")}
    with atomic_open(out / "session.json") as fh:
        json.dump(manifest, fh, indent=2)
    written = ["trials.csv", "summary.png", "session.json"] + (["scene.mp4"] if n_video else [])
    written = [str(out / w) for w in written] + ([str(snapshot)] if snapshot else [])
    print(f"scene: {n} trials of {model} ({exp.name}, {args.protocol}, seed {seed}); mean "
          f"engagement {cols['engagement'][1:].mean():.3f}, mean estimate "
          f"{cols['e_hat'][1:].mean():.3f}; wrote {', '.join(written)}")
    return 0


def _tables(args: argparse.Namespace, exp: HeadposeExperiment, settings: SceneSettings,
            seed: int, out: Path) -> int:
    import time

    from tqdm import tqdm

    from engagerl.io import atomic_open
    from engagerl.scene.tables import compare_tables, markdown

    if args.video or args.trials is not None or args.duration is not None:
        raise UsageError("--tables runs the configuration's impulse protocol: drop --video, "
                         "--trials and --duration")
    runs = exp.runs if args.runs is None else args.runs
    if runs < 2:
        raise UsageError("--runs must be >= 2 (a confidence interval needs two runs)")
    from engagerl.limits import check_memory
    from engagerl.scene.session import TRIAL_BYTES

    # By arithmetic, before any run: every duration's runs, in the scene and the abstract
    # channel, are kept for the tables.
    check_memory(2 * runs * len(exp.durations) * exp.trials * TRIAL_BYTES,
                 f"--tables with --runs {runs}", hint="use fewer runs")
    if args.model is not None or args.sigma_n is not None:
        raise UsageError("--tables uses the configuration's model and noise: drop --model and "
                         "--sigma-n")
    from engagerl.sweep.executors import available_cores

    workers = available_cores() if args.workers is None else args.workers
    if workers < 1:
        raise UsageError(f"--workers={workers} must be >= 1")
    t0 = time.perf_counter()

    def bar(it: Iterable[int]) -> Iterable[int]:
        return tqdm(it, total=runs, desc="scene tables", unit="run", file=sys.stderr,
                    disable=args.no_progress)

    cells = compare_tables(exp, runs=runs, seed=seed, settings=settings, progress=bar,
                           workers=workers)
    head = ("ideal head" if settings.ideal_head else
            f"physical head ({settings.head_peak_speed:g} deg/s peak)")
    title = (f"Config {exp.name}, {head}: scene vs abstract channel, {runs} runs per duration, "
             f"seed {seed}")
    text = markdown(cells, title=title)
    with atomic_open(out / "tables.md") as fh:
        fh.write(text)
    data = [{"table": c.table, "duration": c.duration, "overlap": c.overlap, "z": c.z,
             "scene": c.scene.summary.as_dict(), "abstract": c.abstract.summary.as_dict(),
             "censored_scene": c.scene.censored, "censored_abstract": c.abstract.censored}
            for c in cells]
    with atomic_open(out / "tables.json") as fh:
        json.dump({"config": exp.name, "runs": runs, "seed": seed,
                   "scene": {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in settings.__dict__.items()},
                   "seconds": time.perf_counter() - t0, "workers": workers,
                   "cells": data}, fh, indent=2)
    print(text.splitlines()[-1])
    print(f"scene tables: wrote {out / 'tables.md'}, {out / 'tables.json'} "
          f"({time.perf_counter() - t0:.0f} s, {workers} worker{'s' if workers > 1 else ''})")
    return 0


def _snapshot(session: SceneRun, path: Path) -> None:
    """Run the next trial and save the overview frame 0.9 s into it (the arm pointing)."""
    from PIL import Image

    from engagerl.io import atomic_path

    physics = session.interaction.physics
    k_hold = int(round(0.9 / session.interaction.settings.control_dt))
    frames: list[np.ndarray] = []

    def grab(k: int) -> None:
        if k == k_hold:
            frames.append(physics.render("overview", 480, 360))

    session.step(grab, 1)
    if frames:
        with atomic_path(path) as tmp:
            Image.fromarray(frames[0]).save(tmp, format="PNG", optimize=True)


def _run_with_video(session: SceneRun, trials: int, path: Path, bar: Any) -> None:
    from engagerl.scene.video import VideoWriter, annotate, trial_lines

    physics = session.interaction.physics
    frame_every = max(1, int(round(0.04 / session.interaction.settings.control_dt)))
    fps = 1.0 / (frame_every * session.interaction.settings.control_dt)
    with VideoWriter(path, fps) as vw:
        state: dict[str, float] = {}

        def on_frame(_k: int) -> None:
            vw.append(annotate(physics.render("overview", 320, 240), trial_lines(state)))

        for _ in range(trials):
            a, theta = session.pending
            opt_a, mu = session.interaction.optimum()
            last = {c: v[-1] for c, v in session.rows.items()}
            state.update(trial=session.trials_done + 1, action=a, a_star=opt_a, param=theta,
                         mu_star=mu, engagement=last["engagement"], e_hat=last["e_hat"],
                         reward=last["reward"])
            session.step(on_frame, frame_every)
            bar.update(1)


def replay_hint(model: str, exp: HeadposeExperiment, log: Path) -> str:
    """The ``engagerl replay`` command that replays a session's decisions through its model."""
    from engagerl.scene.session import agent_params

    params = ",".join(f"{k}={v!r}" for k, v in agent_params(model, exp).items())
    task = exp.task([exp.mu_base])
    parts = [f"engagerl replay --model {model} --params {params}",
             f"--task n_actions={task.n_actions},sampling={task.sampling},"
             f"schedule={exp.optimal_action}:{exp.mu_base:g}"]
    if exp.meta_sigma == "eq8" and model in ("meta", "meta-2"):
        parts.append("--sigma-trend")
    parts.append(f"--log {log} --out replay.csv")
    return " ".join(parts)
