"""The ``sweep`` and ``analyze`` subcommands (registered by engagerl.cli)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from engagerl.errors import UsageError

if TYPE_CHECKING:
    from engagerl.sweep.spec import SweepSpec


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "sweep", help="run a parameter sweep from a sweep file (resumable; local or Dask)",
        description="Run the settings of a sweep file that DIR does not hold yet: one Parquet "
                    "file per finished chunk plus manifest.json. Re-running the same command "
                    "resumes. See docs/sweeps.md.")
    p.add_argument("sweep", nargs="?", metavar="SWEEP.toml",
                   help="a sweep file, or the name of a shipped sweep (see --list)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="results directory (default: sweep-results/NAME)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead of local processes")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: all cores; 1 runs in this process); "
                        "with --scheduler, wait for N workers to join (default 1)")
    p.add_argument("--chunk-size", type=int, default=None, metavar="N",
                   help="settings per work unit (default: the file's chunk_size, else about "
                        "1e7 agent-steps); results do not depend on it")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="override [random] samples (a different sweep: its own directory)")
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="override [sweep] runs (a different sweep: its own directory)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="override [sweep] seed (a different sweep: its own directory)")
    p.add_argument("--precision", default=None, choices=("float64", "float32"),
                   help="the engine's arithmetic (default: the file's precision, else float64); "
                        "float32 is faster, runs on the lockstep path only and gives other "
                        "runs (a different sweep: its own directory); see docs/sweeps.md")
    p.add_argument("--max-chunks", type=int, default=None, metavar="K",
                   help="stop after K new chunks (resume later with the same command)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan (settings, chunks, work left) and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped sweep files and exit")
    p.set_defaults(handler=cmd_sweep)

    a = subparsers.add_parser(
        "analyze", help="best settings (mean ± std, confidence interval) and a plot of a sweep",
        description="Summarise a sweep results directory (complete or not).")
    a.add_argument("dir", metavar="DIR", help="a sweep results directory")
    a.add_argument("--top", type=int, default=10, help="rows of the best-settings table (10)")
    a.add_argument("--metric", default="engagement", choices=("engagement", "reward"),
                   help="performance measure (default engagement, as in bestModels100.csv)")
    a.add_argument("--ci", default="t", choices=("t", "bootstrap"),
                   help="confidence interval: Student t (default) or BCa bootstrap (needs the "
                        "per-run values, store_runs = true)")
    a.add_argument("--level", type=float, default=0.95, help="confidence level (0.95)")
    a.add_argument("--csv", default=None, metavar="FILE", help="also write the table as CSV")
    a.add_argument("--plot", default=None, metavar="FILE.png",
                   help="plot file (default DIR/performance.png)")
    a.add_argument("--no-plot", action="store_true", help="do not draw the plot")
    a.add_argument("--x", default=None, metavar="PARAM",
                   help="plot this swept parameter only (default: one panel per parameter)")
    a.add_argument("--y", default=None, metavar="PARAM",
                   help="with --x: a heat map over the two parameters")
    a.add_argument("--export", default=None, metavar="FILE.toml",
                   help="write a sweep file that re-runs the --top settings with --export-runs "
                        "runs each (a fresh estimate, free of the selection bias)")
    a.add_argument("--export-runs", type=int, default=100, help="runs per exported setting (100)")
    a.add_argument("--export-seed", type=int, default=None,
                   help="seed of the exported sweep (default: this sweep's seed + 1)")
    a.set_defaults(handler=cmd_analyze)


def _default_out(name: str, args: argparse.Namespace) -> Path:
    suffix = "".join(f"-{tag}{v}" for tag, v in (("s", args.samples), ("r", args.runs),
                                                   ("seed", args.seed)) if v is not None)
    if args.precision == "float32":
        suffix += "-f32"
    return Path("sweep-results") / f"{name}{suffix}"


def cmd_sweep(args: argparse.Namespace) -> int:
    from engagerl.io import check_output_dir
    from engagerl.sweep.spec import load_spec, shipped_sweeps, with_overrides

    if args.list:
        for name, desc in shipped_sweeps().items():
            print(f"{name:28s} {desc}")
        return 0
    if not args.sweep:
        raise UsageError("a sweep file is required (or --list to see the shipped ones)")
    spec = with_overrides(load_spec(args.sweep), samples=args.samples, runs=args.runs,
                          seed=args.seed, precision=args.precision)
    if args.chunk_size is not None and args.chunk_size < 1:
        raise UsageError(f"--chunk-size={args.chunk_size} must be >= 1")
    if args.max_chunks is not None and args.max_chunks < 0:
        raise UsageError(f"--max-chunks={args.max_chunks} must be >= 0")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers={args.workers} must be >= 1")
    if args.scheduler is not None:
        from engagerl.sweep.executors import scheduler_host_port

        scheduler_host_port(args.scheduler)  # its form, before any work or connection
    out = Path(args.out) if args.out else _default_out(spec.name, args)

    if args.dry_run:
        return _dry_run(spec, out, args)

    from engagerl.errors import Terminated
    from engagerl.sweep.executors import make_executor
    from engagerl.sweep.runner import run_sweep

    check_output_dir(out)  # before connecting to a cluster or starting workers
    executor = make_executor(workers=args.workers, scheduler=args.scheduler)
    try:
        report = run_sweep(spec, out, executor=executor, chunk_size=args.chunk_size,
                           progress=False if args.no_progress else None,
                           max_chunks=args.max_chunks)
    except KeyboardInterrupt as exc:
        term = isinstance(exc, Terminated)
        r = getattr(exc, "sweep_report", None)
        saved = (f"{r.done_settings}/{r.n_settings} settings are saved ({r.new_chunks} "
                 "chunk(s) written now)" if r is not None else "nothing was lost")
        print(f"engagerl sweep: {'terminated (SIGTERM)' if term else 'interrupted (Ctrl-C)'}: "
              f"stopped at once; {saved}; chunks that were still running were discarded and "
              "run again when the same command resumes", file=sys.stderr, flush=True)
        return 143 if term else 130
    print(report.summary())
    sys.stdout.flush()
    return 0


def _dry_run(spec: SweepSpec, out: Path, args: argparse.Namespace) -> int:
    """The plan, by arithmetic: answers at once and in constant memory for any size."""
    from engagerl.sweep.executors import available_cores
    from engagerl.sweep.plan import Plan
    from engagerl.sweep.runner import check_plan_memory
    from engagerl.sweep.store import SweepStore

    plan = Plan(spec)
    size = args.chunk_size or spec.chunk_size or plan.default_chunk_size()
    covered: list[tuple[int, int]] = []
    notes = []
    store = SweepStore(out)
    if store.manifest_path.exists():
        manifest = store.read_manifest(check_identity=False)
        if manifest.get("identity") != plan.identity:
            notes.append(f"{out} holds a different sweep; running would refuse it")
        else:
            prev = 0
            for c in store.chunks():  # names only; running checks each file's content
                if (c.start >= prev and c.stop <= plan.n_settings
                        and plan.digest(c.start, c.stop) == c.digest):
                    covered.append((c.start, c.stop))
                    prev = c.stop
                else:
                    notes.append(f"{c.path.name} is not a chunk of this sweep; running would "
                                 "move it aside")
    n_left, left = plan.pending_counts(covered, size)
    slots = 0 if args.scheduler else (args.workers or available_cores())
    print(f"sweep {spec.name} ({spec.source}): model {spec.model}, seed {spec.seed}, "
          f"identity {plan.identity[:12]}")
    print(f"  swept: {', '.join(spec.swept_names) or '(none)'}")
    print(f"  {spec.n_settings} settings = grid {spec.n_grid} x list {spec.n_list} x random "
          f"{spec.n_random}; {spec.runs} run(s) x {spec.steps} steps each "
          f"= {spec.agent_steps:.4g} agent-steps")
    print(f"  chunks of {size} settings: {plan.n_chunks(size)} in all; "
          f"{left} settings in {n_left} chunk(s) left in {out}")
    from engagerl.limits import format_bytes

    try:
        check_plan_memory(plan, size, slots)
        print(f"  memory: about {format_bytes(plan.chunk_bytes(size))} per chunk, "
              f"{max(slots, 1)} at a time")
    except UsageError as exc:
        print(f"  memory: running would be refused: {exc}")
    for text in notes:
        print(f"  note: {text}")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from engagerl.io import check_output_file, check_png_name
    from engagerl.sweep.analyze import (
        best_table,
        export_top,
        format_table,
        plot_performance,
        stored_comparison,
    )
    from engagerl.sweep.store import load_results

    if args.y and not args.x:
        raise UsageError("--y needs --x")
    # Every output is checked before the results are read.
    plot_path = None if args.no_plot else Path(args.plot or Path(args.dir) / "performance.png")
    if plot_path is not None:
        check_png_name(plot_path, what="--plot")
    if plot_path is not None and Path(args.dir).is_dir():
        check_output_file(plot_path, what="--plot")
    for flag, path in (("--csv", args.csv), ("--export", args.export)):
        if path:
            check_output_file(path, what=flag)
    manifest, df = load_results(args.dir, runs_columns=args.ci == "bootstrap")
    table = best_table(df, manifest, metric=args.metric, top=args.top, level=args.level,
                       ci=args.ci)
    print(format_table(table, manifest, metric=args.metric, level=args.level, ci=args.ci,
                       done=len(df)))
    if args.metric == "engagement":
        line = stored_comparison(table, manifest, args.level)
        if line:
            print(line)
    if manifest["sweep"]["runs"] == 1 and len(df) > 1:
        print("note: one run per setting: the top rows are the luckiest of many noisy draws; "
              "re-run them with --export FILE.toml for an unbiased estimate")
    if args.csv:
        from engagerl.io import atomic_path

        with atomic_path(args.csv) as tmp:
            table.to_csv(tmp, index=False, float_format="%.17g")
        print(f"table written to {args.csv}")
    if plot_path is not None and manifest["sweep"]["swept"] and len(df):
        params = [p for p in (args.x, args.y) if p] or None
        path = plot_performance(df, manifest, plot_path, params=params, metric=args.metric)
        print(f"plot written to {path}")
    if args.export:
        seed = args.export_seed if args.export_seed is not None else manifest["sweep"]["seed"] + 1
        export_top(table, manifest, args.export, runs=args.export_runs, seed=seed)
        print(f"re-evaluation sweep written to {args.export} ({len(table)} settings x "
              f"{args.export_runs} runs, seed {seed}); run it with: engagerl sweep {args.export}")
    sys.stdout.flush()  # a closed pipe (analyze DIR | head) is reported here, not at exit
    return 0
