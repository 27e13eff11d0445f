"""Subcommands ``reproduce`` and ``calibrate`` (registered by :mod:`engagerl.cli`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from engagerl.errors import UsageError
from engagerl.io import check_output_dir
from engagerl.progress import wants_progress


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text} must be >= 1")
    return n


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return n


def cmd_reproduce(args: argparse.Namespace) -> int:
    from engagerl.experiments.configs import get_config
    from engagerl.experiments.reproduce import reproduce
    from engagerl.kernels.rng import check_seed

    exp = get_config(args.config)
    out = check_output_dir(args.out)
    if args.seed is not None:
        check_seed(args.seed, "--seed")
    seeds = None
    if args.seeds is not None:
        from engagerl.experiments.seeds import parse_seeds

        if args.seed is not None:
            raise UsageError("give --seed or --seeds, not both (--seeds 0-9 reports the first "
                             "seed's figures and tables, and the score at every seed)")
        seeds = parse_seeds(args.seeds)
    seed = seeds[0] if seeds else (args.seed if args.seed is not None else 0)
    res = reproduce(exp, out, seed=seed, quick=args.quick,
                    progress=wants_progress(args.no_progress), seeds=seeds)
    n_pass = sum(c.passed for c in res.claims)
    print(f"reproduction of the seed paper (configuration {exp.name}, seed {seed}"
          f"{', quick' if args.quick else ''}) written to {out} in {res.seconds:.1f} s")
    print(f"  Tables I-IV: {res.score.hits}/{res.score.cells} means inside the paper's IQR "
          f"({', '.join(f'{k} {v}' for k, v in res.score.per_table().items())})")
    print(f"  claims: {n_pass}/{len(res.claims)} pass "
          f"({', '.join(c.id + (' pass' if c.passed else ' FAIL') for c in res.claims)})")
    if res.seeds is not None:
        print(f"  {res.seeds.headline()}")
    print(f"  report: {out / 'report.md'}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from engagerl.experiments import calibration as cal
    from engagerl.experiments.configs import get_config
    from engagerl.kernels.rng import check_seed

    base = get_config(args.base)
    check_output_dir(args.out)
    check_seed(args.seed, "--seed")
    space = cal.SEARCH_SPACE
    if args.reading is not None:
        from engagerl.experiments.readings import get_reading

        reading = get_reading(args.reading)
        base, space = reading.base(base), reading.space()
    if args.quick:
        args.samples, args.agents, args.generations, args.children = 2, 2, 1, 2
        args.elite, args.runs, args.refine_runs = 2, 5, 5
        args.validate, args.validate_runs = 1, 5
    total = cal.total_evaluations(args.samples, args.agents, args.generations, args.children,
                                  args.elite, args.validate)
    bar = None
    if wants_progress(args.no_progress):  # a bar where a person watches
        from tqdm import tqdm

        bar = tqdm(total=total, desc="calibrate", unit="candidate", file=sys.stderr)
    try:
        result = cal.calibrate(base, space=space, samples=args.samples,
                               agents_per_sample=args.agents,
                               runs=args.runs, generations=args.generations,
                               children=args.children, elite=args.elite,
                               refine_runs=args.refine_runs, validate=args.validate,
                               validate_runs=args.validate_runs, seed=args.seed,
                               progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    paths = cal.write_calibration(result, Path(args.out))
    best = result.best
    print(f"calibrated {len(result.evaluated)} candidates from configuration {base.name} "
          f"(search seed {args.seed})")
    print(f"  best ({best.stage}, {best.runs} runs, seed {best.seed}): "
          f"{cal.format_score(best.score, best.claims)}")
    print("  settings (HeadposeExperiment keyword arguments):")
    for line in cal.python_snippet(base, best.candidate).splitlines():
        print(f"    {line}")
    print(f"  every candidate: {paths['candidates']}; the best: {paths['best']}")
    return 0


def cmd_readings(args: argparse.Namespace) -> int:
    from engagerl.experiments.configs import get_config
    from engagerl.experiments.readings import (
        READINGS,
        Budget,
        get_reading,
        run_readings,
        write_readings,
    )
    from engagerl.experiments.seeds import parse_seeds
    from engagerl.kernels.rng import check_seed

    out = check_output_dir(args.out)
    check_seed(args.seed, "--seed")
    readings = (list(READINGS) if args.only is None
                else [get_reading(n.strip()) for n in args.only.split(",") if n.strip()])
    if not readings:
        raise UsageError("--only names no reading")
    held_out = parse_seeds(args.seeds)
    budget = Budget(args.samples, args.agents, args.runs, args.generations, args.children,
                    args.elite, args.refine_runs, args.validate, args.validate_runs)
    command = "engagerl readings " + " ".join(
        [budget.flags(), f"--seed {args.seed}", f"--seeds {args.seeds}"]
        + ([f"--only {args.only}"] if args.only else []))
    bar = None
    if wants_progress(args.no_progress):  # a bar where a person watches
        from tqdm import tqdm

        bar = tqdm(total=budget.evaluations() * len(readings), desc="readings",
                   unit="candidate", file=sys.stderr)
    try:
        results = run_readings(get_config("calibrated"), readings, budget, seed=args.seed,
                               held_out=held_out,
                               progress=bar.update if bar is not None else None,
                               log=(bar.write if bar is not None else print))
    finally:
        if bar is not None:
            bar.close()
    paths = write_readings(results, budget, Path(out), seed=args.seed, command=command)
    print(f"{len(results)} readings calibrated ({budget.evaluations()} candidates each) and "
          f"scored on seeds {args.seeds}: {paths['md']}, {paths['csv']}, {paths['figure']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from engagerl.experiments.configs import CONFIGS, DEFAULT_CONFIG
    from engagerl.experiments.readings import READING_NAMES, Budget

    p = sub.add_parser("reproduce", help="run every experiment of the seed paper: figures 1-6, "
                                         "tables I-IV and report.md")
    p.add_argument("--out", default="reproduction", metavar="DIR",
                   help="output directory (default: ./reproduction)")
    p.add_argument("--quick", action="store_true",
                   help="few runs, small figures: a smoke test in seconds, not the reproduction")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument("--seeds", default=None, metavar="LIST",
                   help="score the reproduction at several seeds, e.g. 0-9 or 0,3,7: the "
                        "report and tables/seed_scores.csv give the score's min/median/max "
                        "beside the spread the 50-run sampling alone explains; figures and "
                        "tables are the first seed's")
    p.add_argument("--config", default=DEFAULT_CONFIG, metavar="NAME",
                   help=f"experiment configuration: {', '.join(CONFIGS)} "
                        f"(default {DEFAULT_CONFIG})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(handler=cmd_reproduce)

    p = sub.add_parser("calibrate", help="fit the open settings of the head-pose experiments "
                                         "to the paper's Tables I-IV")
    p.add_argument("--out", default="calibration", metavar="DIR",
                   help="output directory for candidates.csv and best.json "
                        "(default: ./calibration)")
    p.add_argument("--base", default="spec-first-try", metavar="NAME",
                   help=f"configuration to start from: {', '.join(CONFIGS)} "
                        "(default spec-first-try)")
    p.add_argument("--samples", type=_positive, default=200,
                   help="random draws of the person/estimator/protocol settings, >= 1 (the "
                        "base configuration is scored besides them; default 200)")
    p.add_argument("--agents", type=_positive, default=8,
                   help="agent parameter draws per sample (default 8)")
    p.add_argument("--runs", type=_positive, default=50,
                   help="runs per candidate in the random search (default 50)")
    p.add_argument("--generations", type=_count, default=40,
                   help="refinement generations (default 40)")
    p.add_argument("--children", type=_positive, default=16,
                   help="candidates per generation (default 16)")
    p.add_argument("--elite", type=_positive, default=6,
                   help="candidates kept between generations (default 6)")
    p.add_argument("--refine-runs", type=_positive, default=150,
                   help="runs per candidate in the refinement (default 150)")
    p.add_argument("--validate", type=_count, default=8,
                   help="best distinct candidates re-scored at the end (default 8)")
    p.add_argument("--validate-runs", type=_positive, default=400,
                   help="runs per candidate in the validation (default 400)")
    p.add_argument("--seed", type=int, default=1000,
                   help="search seed (default 1000; refinement seed + 1, validation seed + 2)")
    p.add_argument("--reading", default=None, metavar="NAME",
                   help=f"a reading of Section III.B to search under: {', '.join(READING_NAMES)}"
                        " (docs/reproduction.md, Readings)")
    p.add_argument("--quick", action="store_true", help="a tiny search (smoke test)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(handler=cmd_calibrate)

    p = sub.add_parser("readings", help="calibrate each reading of Section III.B with one "
                                        "budget and score its best on held-out seeds")
    p.add_argument("--out", default="readings", metavar="DIR",
                   help="output directory for readings.csv, readings.md and the trade-off "
                        "figure (default: ./readings)")
    p.add_argument("--only", default=None, metavar="LIST",
                   help=f"comma-separated readings (default all: {', '.join(READING_NAMES)})")
    d = Budget()
    for flag, name, kind, help_ in (
            ("--samples", "samples", _positive, "random person/protocol draws per reading"),
            ("--agents", "agents", _positive, "agent draws per sample"),
            ("--runs", "runs", _positive, "runs per candidate in the random search"),
            ("--generations", "generations", _count, "refinement generations"),
            ("--children", "children", _positive, "candidates per generation"),
            ("--elite", "elite", _positive, "lineages of the refinement"),
            ("--refine-runs", "refine_runs", _positive, "runs per refined candidate"),
            ("--validate", "validate", _count, "candidates validated at the end"),
            ("--validate-runs", "validate_runs", _positive, "runs per validated candidate")):
        p.add_argument(flag, dest=name, type=kind, default=getattr(d, name),
                       help=f"{help_} (default {getattr(d, name)})")
    p.add_argument("--seed", type=int, default=9000,
                   help="search seed of every reading (default 9000)")
    p.add_argument("--seeds", default="0-9", metavar="LIST",
                   help="held-out seeds the best of each reading is scored on, 50 runs each "
                        "(default 0-9)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(handler=cmd_readings)
