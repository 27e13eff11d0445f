"""``engagerl tune`` (the fair tuning behind the ``tuned`` preset) and ``engagerl compare``."""

from __future__ import annotations

import argparse
import shlex
import sys

from engagerl.errors import UsageError


def _agent_list(text: str, valid: tuple[str, ...], what: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise UsageError(f"{what} is empty; valid: {', '.join(valid)}")
    bad = [n for n in names if n not in valid]
    if bad:
        raise UsageError(f"unknown {what} {', '.join(map(repr, bad))}; valid: {', '.join(valid)}")
    if len(set(names)) != len(names):
        raise UsageError(f"{what} names an entry twice: {text}")
    return names


def cmd_tune(args: argparse.Namespace) -> int:
    from engagerl.compare.tune import tune
    from engagerl.models import MODELS

    models = _agent_list(args.models, tuple(MODELS), "--models") if args.models else list(MODELS)
    if args.workers < 1:
        raise UsageError(f"--workers={args.workers} must be >= 1")
    from engagerl.kernels.rng import check_seed

    check_seed(args.seed, "--seed")
    command = "engagerl tune " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    tune(models, args.out, args.preset_file, command=command.strip(), top=args.top,
         runs=args.runs, seed=args.seed, workers=args.workers, task=args.task,
         progress=False if args.no_progress else None)
    print(f"tuned presets written to {args.preset_file}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from pathlib import Path

    from engagerl.compare.report import OUTPUT_FILES, write_all
    from engagerl.compare.run import PROTOCOLS, CompareSettings, resolve_agents, run_compare
    from engagerl.io import check_output_dir, check_output_file
    from engagerl.kernels.rng import check_seed

    check_seed(args.seed, "--seed")
    out = check_output_dir(args.out)
    for name in OUTPUT_FILES:
        if out.exists():
            check_output_file(out / name)
    agents = resolve_agents([a.strip() for a in args.agents.split(",") if a.strip()]
                            if args.agents else None)
    protocols = tuple(_agent_list(args.protocols, PROTOCOLS, "--protocols"))
    runs = args.runs if args.runs is not None else (10 if args.quick else 100)
    settings = CompareSettings(agents=agents, protocols=protocols, runs=runs, seed=args.seed,
                               quick=args.quick, config=args.config, deep_runs=args.deep_runs)
    from engagerl.experiments.configs import get_config

    get_config(args.config)
    command = "engagerl compare " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    cmp = run_compare(settings, progress=not args.no_progress,
                      note=lambda text: print(f"engagerl compare: {text}", file=sys.stderr,
                                              flush=True))
    paths = write_all(cmp, Path(args.out), command.strip())
    print(f"{len(agents)} agents x {len(protocols)} protocols, {runs} runs each, in "
          f"{cmp.seconds:.1f} s{' (quick: see the warning above)' if args.quick else ''}; "
          f"written: {', '.join(str(p) for p in paths)}")
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from engagerl.compare.run import PROTOCOLS
    from engagerl.compare.tune import STAGE2_RUNS, STAGE2_SEED, STAGE2_TOP
    from engagerl.models import MODELS

    p = subparsers.add_parser(
        "compare", help="every agent on every protocol: IQM with bootstrap CIs, "
                        "P(meta beats X), Tables I-IV, figures",
        description="Run the kernel agents (tuned presets) and, when named and installed, the "
                    "deep agents on the TCDS task and the head-pose protocols (the deep ones "
                    "with their own budget, --deep-runs); write "
                    "DIR/compare.md, compare.csv, compare_tables.csv, manifest.json, "
                    "curves.png and profiles.png (docs/baselines.md).")
    p.add_argument("--agents", default=None, metavar="A1,A2",
                   help=f"agents (default: every kernel model: {', '.join(MODELS)}); deep "
                        "agents (extra 'deep') by name")
    p.add_argument("--protocols", default=",".join(PROTOCOLS), metavar="P1,P2",
                   help=f"protocols (default: all: {', '.join(PROTOCOLS)})")
    p.add_argument("--runs", type=int, default=None,
                   help="runs per kernel agent and protocol (default 100; 10 with --quick)")
    p.add_argument("--deep-runs", type=int, default=3,
                   help="runs per deep agent and condition (each learns from scratch; "
                        "default 3)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--config", default="calibrated", metavar="NAME",
                   help="head-pose experiment configuration (default: calibrated)")
    p.add_argument("--quick", action="store_true",
                   help="smoke version: 2 TCDS blocks, 3 impulse durations, 3 noise levels, "
                        "10 runs")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_compare)

    p = subparsers.add_parser(
        "tune", help="fair tuning of the kernel agents: the same random-search budget each",
        description="For each model: its shipped sweep <model>-tuned (10000 random settings x 2 "
                    "runs, seed 1201), then its best settings again with fresh runs and another "
                    "seed; the best of those becomes the model's 'tuned' preset. Finished "
                    "sweeps in --out are resumed, not rerun.")
    p.add_argument("--models", default=None, metavar="M1,M2",
                   help="models to tune (default: every kernel model)")
    p.add_argument("--task", default="tcds", choices=("tcds", "headpose"),
                   help="tcds: the sweeps <model>-tuned, preset 'tuned' (the shipped one is "
                        "src/engagerl/data/tuned.json); headpose: the sweeps "
                        "<model>-headpose-tuned on the head-pose step protocol, preset "
                        "'tuned-headpose' (data/tuned-headpose.json). Default tcds")
    p.add_argument("--out", default="tune-results", metavar="DIR",
                   help="sweep results (default: tune-results)")
    p.add_argument("--preset-file", default="tuned.json", metavar="FILE.json",
                   help="preset file to write; models not tuned now keep their entries "
                        "(default tuned.json)")
    p.add_argument("--top", type=int, default=STAGE2_TOP,
                   help=f"stage-1 settings re-run in stage 2 (default {STAGE2_TOP})")
    p.add_argument("--runs", type=int, default=STAGE2_RUNS,
                   help=f"runs per setting in stage 2 (default {STAGE2_RUNS})")
    p.add_argument("--seed", type=int, default=STAGE2_SEED,
                   help=f"stage-2 seed (default {STAGE2_SEED})")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=cmd_tune)
