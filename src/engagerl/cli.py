"""The ``engagerl`` command line.

Subcommands: ``run`` (batched runs of one model), ``replay`` (a model driven by a recorded
interaction), ``bench`` (throughput), and those registered by the experiment and sweep
modules (``reproduce``, ``calibrate``, ``sweep``, ``analyze``). A user mistake ends with a
one-line message on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

import numpy as np

from engagerl import __version__
from engagerl.errors import Terminated, UsageError, os_error_line

Handler = Callable[[argparse.Namespace], int]

# Modules that add subcommands: each has register(subparsers) -> None and sets
# `handler` on its parsers with set_defaults(handler=...).
PLUGIN_MODULES = ("engagerl.experiments.cli", "engagerl.sweep.cli", "engagerl.serve.cli",
                  "engagerl.scene.cli", "engagerl.compare.cli", "engagerl.headpose.cli")


class CommandLineError(UsageError):
    """A mistake argparse finds (an unknown command or option, a value of the wrong type, a
    missing argument), reported like every other :class:`UsageError`: one line, exit 2."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    """argparse's parser, whose mistakes are one line naming ``--help`` instead of the whole
    usage text (subcommands' parsers are of this class too: ``add_subparsers`` takes the
    parent's)."""

    def error(self, message: str) -> NoReturn:
        raise CommandLineError(self.prog, message)


def _model_args(p: argparse.ArgumentParser, *, from_session: bool = False) -> None:
    """The model's arguments; ``from_session``: none is required and a flag left out is
    None, not False (``replay --session`` takes what is not given from the session)."""
    from engagerl.models import MODELS, PRESETS

    unset = None if from_session else False
    p.add_argument("--model", required=not from_session, metavar="NAME",
                   help=f"one of: {', '.join(MODELS)}"
                        + (" (with --session: the session's)" if from_session else ""))
    p.add_argument("--preset", default=None, metavar="NAME",
                   help=f"parameter preset: {', '.join(PRESETS)} (default: default)")
    p.add_argument("--params", default=None, metavar="K=V,...",
                   help="parameter overrides, e.g. gamma=0.9,tau1=20")
    p.add_argument("--task", default=None, metavar="K=V,...",
                   help="task setting overrides, e.g. blocks=3,sampling=continuous,"
                        "schedule=6:-50/2:50")
    p.add_argument("--cacla", action="store_true", default=unset,
                   help="actor learns only on delta > 0 (CACLA) instead of every delta")
    p.add_argument("--sigma-trend", action="store_true", default=unset,
                   help="models meta, meta-2: sigma from the reward trend mu (r_short - r_long), "
                        "the seed paper's Eq. 8 as printed, instead of the TCDS code's m1")


def resolve(args: argparse.Namespace):
    """(model name, params, task, agent options) from the common arguments, all checked."""
    from engagerl.engine import AgentOptions
    from engagerl.models import DEFAULTS, check_params, get_model, parse_kv, preset_params, to_float
    from engagerl.task import TaskConfig, task_setting_names

    model = get_model(args.model)
    params = preset_params(model.name, args.preset or "default")
    overrides = {k: to_float(k, v) for k, v in parse_kv(args.params, DEFAULTS,
                                                          "parameter").items()}
    check_params(overrides, model)
    params.update(overrides)
    task = TaskConfig().with_overrides(parse_kv(args.task, tuple(task_setting_names()),
                                                "task setting"))
    return model.name, params, task, AgentOptions(cacla=bool(args.cacla),
                                                  sigma_trend=bool(args.sigma_trend))


def cmd_run(args: argparse.Namespace) -> int:
    from engagerl.engine import simulate
    from engagerl.io import check_output_file, write_csv_atomic
    from engagerl.kernels.rng import check_seed
    from engagerl.progress import progress_bar, wants_progress

    name, params, task, agent = resolve(args)
    if args.runs < 1:
        raise UsageError("--runs must be >= 1")
    seed = check_seed(args.seed, "--seed")
    if args.out:
        check_output_file(args.out)
    show = wants_progress(args.no_progress)
    with progress_bar(args.runs, f"{name}", show) as advance:
        res = simulate(name, params, runs=args.runs, seed=seed, task=task, agent=agent,
                       progress=advance)
    summary = res.summary()
    summary["preset"] = args.preset
    summary["seed"] = seed
    if args.out:
        write_csv_atomic(args.out, {"run": np.arange(args.runs),
                                    "mean_engagement": res.mean_engagement,
                                    "mean_reward": res.mean_reward})
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"model {name} (preset {args.preset or 'default'}), {args.runs} runs x "
              f"{res.steps} steps, "
              f"seed {seed}")
        print(f"  engagement  {summary['mean_engagement']:.4f} +- {summary['std_engagement']:.4f}"
              "  (mean +- std over runs of each run's mean)")
        print(f"  reward      {summary['mean_reward']:.4f} +- {summary['std_reward']:.4f}")
        print(f"  {res.seconds:.3f} s, {res.agent_steps_per_second:.3g} agent-steps/s")
        if args.out:
            print(f"  runs written to {args.out}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from engagerl.io import check_input_file, check_output_file
    from engagerl.replay import check_settings, replay_file, session_of_log, session_settings

    if args.session is not None:
        # The session's own settings; what the command line gives must agree with them.
        spec = session_settings(args.session)
        check_settings(spec, _given_settings(args, spec.task()), args.session,
                       hint="leave it out to replay with the session's own settings")
        log = args.log if args.log is not None else str(Path(args.session) / "log.csv")
        name, params, task, agent = _session_replay(spec, args)
        source = f" (the settings of the session in {args.session})"
    else:
        if args.model is None or args.log is None:
            raise UsageError("give --model NAME and --log FILE.csv, or --session DIR (a served "
                             "session's directory, whose settings and log it replays)")
        log = args.log
        name, params, task, agent = resolve(args)
        home = session_of_log(log)
        if home is not None:  # a served session's log: it replays only with its settings
            check_settings(session_settings(home), _replay_settings(name, params, task, agent),
                           home, hint=f"replay it with --session {home}, which takes the "
                                      "session's settings")
        source = ""
    check_input_file(log, what="--log")
    check_output_file(args.out, inputs=[log])
    info = replay_file(name, params, log, args.out, task=task, agent=agent)
    print(f"replayed {info['steps']} steps of {log} with model {name}{source}: "
          f"log-likelihood actions {info['ll_action']:.4f}, parameters {info['ll_param']:.4f}; "
          f"trace written to {args.out}")
    return 0


def _given_settings(args: argparse.Namespace, base) -> dict[str, object]:
    """The settings the command line gives explicitly (name -> value, the names of
    :func:`engagerl.replay.session_values`): those ``replay --session`` checks. ``--task``
    is read over ``base``, the session's task."""
    from engagerl.models import DEFAULTS, get_model, parse_kv, to_float
    from engagerl.spec import ACTION_SPACE
    from engagerl.task import task_setting_names

    given: dict[str, object] = {}
    if args.model is not None:
        given["model"] = get_model(args.model).name
    if args.preset is not None:
        given["preset"] = args.preset
    given.update({k: to_float(k, v) for k, v in parse_kv(args.params, DEFAULTS,
                                                          "parameter").items()})
    task_given = parse_kv(args.task, tuple(task_setting_names()), "task setting")
    task = base.with_overrides(task_given)
    given.update({k: getattr(task, k) for k in task_given if k in ACTION_SPACE})
    for flag in ("cacla", "sigma_trend"):
        if getattr(args, flag) is not None:
            given[flag] = bool(getattr(args, flag))
    return given


def _replay_settings(name: str, params: dict[str, float], task, agent) -> dict[str, object]:
    """Every setting a replay of ``--log`` runs with (the names of
    :func:`engagerl.replay.session_values`; the preset only through the parameters)."""
    from engagerl.engine import TCDS_FEATURES
    from engagerl.spec import ACTION_SPACE

    out: dict[str, object] = {"model": name, **params}
    out.update({n: getattr(task, n) for n in ACTION_SPACE})
    out.update(cacla=agent.cacla, sigma_trend=agent.sigma_trend,
               sigma2q_init=agent.sigma2q_init,
               n_features=None if tuple(agent.features) == TCDS_FEATURES else
               len(agent.features))
    return out


def _session_replay(spec, args: argparse.Namespace):
    """(model, params, task, agent options) of ``replay --session``: the spec's (its action
    space and options), with the task settings that do not enter a replay (the schedule,
    the engagement dynamics) from ``--task`` if given (its action space agrees: checked)."""
    from engagerl.models import parse_kv
    from engagerl.replay import spec_settings
    from engagerl.task import task_setting_names

    name, params, task, agent = spec_settings(spec)
    given = parse_kv(args.task, tuple(task_setting_names()), "task setting")
    if given:
        task = task.with_overrides(given)
    return name, params, task, agent


def _int_list(text: str, what: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} {text!r} must be comma-separated whole numbers, "
                         "e.g. 1,1000") from None
    if not values or min(values) < 1:
        raise UsageError(f"{what} {text!r}: give one or more whole numbers >= 1")
    return values


def cmd_bench(args: argparse.Namespace) -> int:
    from engagerl.bench import FULL_SIZES, QUICK_SIZES, format_row, format_table, run_bench

    if args.sizes:
        sizes = _int_list(args.sizes, "--sizes")
    else:
        sizes = list(FULL_SIZES if args.full else QUICK_SIZES)
    if args.steps < 1:
        raise UsageError("--steps must be >= 1")
    models = [m.strip() for m in args.models.split(",")] if args.models else None
    from engagerl.models import MODELS
    from engagerl.progress import progress_bar, wants_progress

    show_bar = wants_progress(args.no_progress)
    n_rows = len(models or MODELS) * (len(sizes) + 1)
    head, rule, *_ = format_table([]).split("\n")
    if not args.json:
        print(head, rule, sep="\n", flush=True)
    with progress_bar(n_rows, "bench", show_bar, unit="row") as adv:
        def show(row: dict[str, object]) -> None:
            if not args.json:
                print(format_row(row), flush=True)
            adv(1)

        rows = run_bench(models=models, sizes=sizes, steps=args.steps, on_row=show)
    if args.json:
        print(json.dumps(rows))
    else:
        print(format_table([]).split("\n")[-1])
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="engagerl",
        description="Hybrid RL with meta-learned exploration for engagement-driven interaction.")
    parser.add_argument("--version", action="version", version=f"engagerl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run a model on the TCDS task, many runs in one batch")
    _model_args(p)
    p.add_argument("--runs", type=int, default=100, help="independent runs (default 100)")
    p.add_argument("--seed", type=int, default=0, help="random seed in [0, 2^64) (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, metavar="RUNS.csv",
                   help="write one row per run: run, mean_engagement, mean_reward")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("replay", help="drive a model with a recorded interaction (model fitting)")
    _model_args(p, from_session=True)
    p.add_argument("--session", default=None, metavar="DIR",
                   help="a served session's directory (STATE_DIR/sessions/ID): its model, "
                        "parameters and settings from its session.json, its log.csv replayed; "
                        "settings given beside it must agree with the session's")
    p.add_argument("--log", default=None, metavar="FILE.csv",
                   help="recorded steps with columns prev_action (1..6), prev_param, reward "
                        "(with --session: its log.csv)")
    p.add_argument("--out", required=True, metavar="TRACE.csv", help="internal trace to write")
    p.set_defaults(handler=cmd_replay)

    p = sub.add_parser("bench", help="agent-steps per second of each model, and peak memory")
    p.add_argument("--models", default=None, help="comma-separated models (default: all)")
    p.add_argument("--sizes", default=None, metavar="R,...",
                   help="batch sizes R (default 1,1000; with --full 1,1000,100000)")
    p.add_argument("--full", action="store_true",
                   help="the large table: also R = 100000 for every model (tens of minutes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--steps", type=int, default=5000, help="steps per run (default 5000)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(handler=cmd_bench)

    for mod_name in PLUGIN_MODULES:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name and mod_name.startswith(exc.name):
                continue  # that part of the package is not there
            raise
        mod.register(sub)
    return parser


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except CommandLineError as exc:
        print(f"{exc.prog}: error: {exc}; see '{exc.prog} --help'", file=sys.stderr)
        return 2
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    # SIGTERM unwinds like Ctrl-C (workers stopped, temporary files removed), then exit 143.
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        from engagerl.progress import install_compile_notices

        install_compile_notices()  # a first run compiles kernels: say so, terminal or not
        code = handler(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers below
        return code
    except UsageError as exc:
        print(f"engagerl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        print(f"engagerl {args.command}: error: this command needs the optional package "
              f"{exc.name!r}; install it with: pip install 'engagerl[all]'", file=sys.stderr)
        return 2
    except MemoryError as exc:
        # A size no check foresaw: still one line, naming the allocation that failed.
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else "an allocation"
        print(f"engagerl {args.command}: error: out of memory ({detail}); ask for less "
              "(fewer runs, settings or steps)", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`engagerl analyze DIR | head`): stop quietly, as `cat` does.
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:
        print(f"engagerl {args.command}: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"engagerl {args.command}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"engagerl {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
