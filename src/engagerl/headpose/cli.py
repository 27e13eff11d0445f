"""The ``estimate`` subcommand: per-trial engagement estimates from a head-pose tracker file."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from engagerl.errors import UsageError
from engagerl.headpose import TASK_SETTINGS
from engagerl.limits import YAW_LIMIT

ESTIMATOR_SETTINGS = tuple(TASK_SETTINGS.values())
"""Task settings that configure the estimator (and the reward computed from it): the fields of
:class:`~engagerl.headpose.estimator.HeadposeConfig` by their task-setting names."""
LOG_BYTES_PER_BYTE = 12
"""Memory a session log takes per byte of its text once read as rows of strings (measured:
about 9), for the size check."""
OUT_COLUMNS = ("trial", "start", "end", "action", "target_yaw", "n_samples", "n_dropped", "msd",
               "h_hat", "e_hat", "e_hat_low", "e_hat_high", "reward", "logged_reward")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "estimate", help="per-trial engagement estimates from a head-pose tracker's file",
        description="Cut a head-pose tracker's recording (OpenFace 2.x FeatureExtraction CSV, "
                    "or a CSV / JSON-lines stream of timestamp, yaw_deg[, confidence]) into "
                    "trials and estimate the engagement of each from its yaw spread around the "
                    "object the robot pointed at. With --log, trial t is the time between the "
                    "decisions of rows t-1 and t of a session log and its object is that of "
                    "the action executed at step t (positions from --scene). Without a log, "
                    "--trial-seconds and --target-yaw cut fixed windows against one object. "
                    "See docs/robot.md.")
    p.add_argument("tracker", metavar="TRACKER_FILE", help="the tracker's recording")
    p.add_argument("--out", required=True, metavar="ESTIMATES.csv",
                   help="per-trial estimates to write (one row per trial)")
    p.add_argument("--log", default=None, metavar="SESSION_LOG.csv",
                   help="session log (engagerl.sessionlog) whose 'time' column gives the "
                        "decision times and 'prev_action' each trial's action")
    p.add_argument("--scene", default=None, metavar="SCENE.toml",
                   help="object positions (or yaws) per action; default: the simulated task's "
                        "cube yaws -50, -30, -10, 10, 30, 50 degrees for actions 1-6")
    p.add_argument("--trial-seconds", type=float, default=None, metavar="S",
                   help="without --log: cut the recording into windows of S seconds")
    p.add_argument("--target-yaw", type=float, default=None, metavar="DEG",
                   help="without --log: yaw of the one object the person should face")
    p.add_argument("--format", default="auto", choices=("auto", "openface", "csv", "jsonl"),
                   help="tracker file format (default: from the file name and header)")
    p.add_argument("--min-confidence", type=float, default=None, metavar="C",
                   help="drop frames whose confidence is below C (default 0.8); OpenFace "
                        "frames with success=0 are always dropped")
    p.add_argument("--time-offset", type=float, default=0.0, metavar="S",
                   help="seconds added to the tracker's timestamps to put them on the log's "
                        "clock (e.g. the Unix time at which an OpenFace recording started)")
    p.add_argument("--task", default=None, metavar="K=V,...",
                   help="estimator settings by their task-setting names: "
                        + ", ".join(ESTIMATOR_SETTINGS))
    p.add_argument("--level", type=float, default=0.95, metavar="P",
                   help="confidence level of the estimate's interval (default 0.95)")
    p.set_defaults(handler=cmd_estimate)


def _log_trials(log: str, scene_targets) -> tuple[np.ndarray, list[int], list[float],
                                                   list[float]]:
    """Boundaries (the decision times), each trial's action, target yaw and logged reward."""
    from engagerl.io import iter_text_lines
    from engagerl.limits import check_memory
    from engagerl.sessionlog import read_session_log

    size = 0
    for text in iter_text_lines(log, what="session log"):  # bounded lines before reading whole
        size += len(text)
    check_memory(LOG_BYTES_PER_BYTE * size, f"session log {log!r}")
    rows = read_session_log(log)
    if len(rows) < 2:
        raise UsageError(f"session log {log!r} has {len(rows)} row(s); a trial needs two "
                         "decisions (rows 0 and 1)")
    if "time" not in rows[0]:
        raise UsageError(f"session log {log!r} has no 'time' column (the decision times)")
    times: list[float] = []
    actions: list[int] = []
    rewards: list[float] = []
    for line, r in enumerate(rows, start=2):
        try:
            t = float(r["time"])
            a = float(r["prev_action"])
            rw = float(r.get("reward") or "nan")
        except (TypeError, ValueError):
            raise UsageError(f"session log {log!r} line {line}: time and prev_action must be "
                             "numbers") from None
        if not math.isfinite(t) or a != round(a) or a < 1:
            raise UsageError(f"session log {log!r} line {line}: time must be finite and "
                             "prev_action a whole action number >= 1")
        if times and t < times[-1]:
            raise UsageError(f"session log {log!r} line {line}: time goes back "
                             f"({times[-1]} then {t})")
        times.append(t)
        actions.append(int(a))
        rewards.append(rw)
    acts = actions[1:]  # trial t executes row t's prev_action
    return np.asarray(times), acts, [scene_targets(a) for a in acts], rewards[1:]


def cmd_estimate(args: argparse.Namespace) -> int:
    from engagerl.headpose.estimator import EngagementEstimator, HeadposeConfig
    from engagerl.headpose.trackers import (
        DEFAULT_MIN_CONFIDENCE,
        CubeLayout,
        estimate_trials,
        fixed_windows,
        read_scene,
        read_tracker,
        reliable,
    )
    from engagerl.io import check_output_file, write_csv_atomic
    from engagerl.models import parse_kv
    from engagerl.task import TaskConfig, reward

    seconds: float | None = args.trial_seconds
    target_yaw: float | None = args.target_yaw
    inputs = [p for p in (args.tracker, args.log, args.scene) if p]
    check_output_file(args.out, inputs=inputs)
    if args.log is None:
        if args.trial_seconds is None or args.target_yaw is None:
            raise UsageError("give --log SESSION_LOG, or both --trial-seconds S and "
                             "--target-yaw DEG for fixed windows against one object")
        if args.scene:
            raise UsageError("--scene goes with --log (without a log, --target-yaw gives the "
                             "one object's yaw)")
        if not abs(args.target_yaw) <= YAW_LIMIT:
            raise UsageError(f"--target-yaw {args.target_yaw:g} is not a yaw in degrees "
                             f"[-{YAW_LIMIT:g}, {YAW_LIMIT:g}]")
    elif args.trial_seconds is not None or args.target_yaw is not None:
        raise UsageError("--trial-seconds and --target-yaw are for a recording without --log; "
                         "with --log the trials are the log's steps")
    min_conf = DEFAULT_MIN_CONFIDENCE if args.min_confidence is None else args.min_confidence
    if not 0.0 <= min_conf <= 1.0:
        raise UsageError(f"--min-confidence {min_conf:g} is outside [0, 1], the range of "
                         "trackers' confidence (above 1 would drop every frame)")
    if not math.isfinite(args.time_offset):
        raise UsageError("--time-offset must be a finite number of seconds")
    task = TaskConfig().with_overrides(parse_kv(args.task, ESTIMATOR_SETTINGS,
                                                "estimator setting"))
    config = HeadposeConfig.from_task(task, confidence=args.level)
    estimator = EngagementEstimator(config)

    samples = read_tracker(args.tracker, args.format)
    samples = dataclasses.replace(samples, time=samples.time + args.time_offset)
    keep = reliable(samples, min_conf)
    if args.log is not None:
        scene = (read_scene(args.scene) if args.scene else
                 CubeLayout(dict(enumerate(task.cube_yaws, start=1))))
        bounds, actions, targets, logged = _log_trials(args.log, scene.target)
        sign = scene.yaw_sign
    else:
        assert seconds is not None and target_yaw is not None  # checked above
        bounds = fixed_windows(samples.time, seconds)
        n = bounds.size - 1
        actions, targets, logged, sign = [0] * n, [target_yaw] * n, [math.nan] * n, 1.0
    inside = int(np.count_nonzero((samples.time >= bounds[0]) & (samples.time < bounds[-1])))
    if inside == 0:
        raise UsageError(
            f"no tracker sample falls between the first and last decision times of the log "
            f"(tracker {samples.time[0]:.13g}..{samples.time[-1]:.13g} s, log "
            f"{bounds[0]:.13g}..{bounds[-1]:.13g} s); put both on one clock with --time-offset")
    trials = estimate_trials(estimator, samples, keep, bounds, targets, sign)
    e_prev = config.e0
    rewards = []
    for tr in trials:  # the reward the kernel's head-pose channel computes from e_hat
        if math.isnan(tr.msd):
            rewards.append(math.nan)
        else:
            rewards.append(float(reward(tr.e_hat, e_prev, config.lam, config.e_min,
                                          config.e_max)))
        e_prev = tr.e_hat
    names = OUT_COLUMNS if args.log is not None else tuple(
        c for c in OUT_COLUMNS if c not in ("action", "logged_reward"))
    cols: dict[str, list] = {c: [] for c in names}
    for tr, a, rw, lr in zip(trials, actions, rewards, logged, strict=True):
        row = dataclasses.asdict(tr)
        row.update(action=a, reward=rw, logged_reward=lr)
        for c in names:
            cols[c].append(row[c])
    write_csv_atomic(args.out, cols)
    used = sum(t.n_samples for t in trials)
    dropped = sum(t.n_dropped for t in trials)
    empty = sum(1 for t in trials if math.isnan(t.msd))
    outside = len(samples) - inside
    print(f"{len(trials)} trials from {Path(args.tracker).name}: {used} samples used, "
          f"{dropped} dropped (confidence < {min_conf:g} or not tracked), {empty} trial(s) "
          f"without enough samples, {outside} sample(s) outside the trials; estimates "
          f"written to {args.out}")
    return 0
