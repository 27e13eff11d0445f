"""Speed of the 3D scene (engagerl.scene): trials per second without rendering, frames per second.

Usage::

    python benchmarks/bench_scene.py               # ~2 minutes
    python benchmarks/bench_scene.py --trials 2000 # longer, steadier measurements
    python benchmarks/bench_scene.py --no-condition   # without the 50-run condition rows

Pinned to one core (``os.sched_setaffinity``; MuJoCo and the online agent are single-threaded).
Each row is the best of ``--repeats`` passes of a session of the ``calibrated`` configuration
(impulse protocol): one trial = the agent's decision, 1.2 s of simulated gesture and head
motion (240 physics steps of 5 ms, servo references every 10 ms), 5 yaw readings, the
estimator, the reward and the agent's learning step (the camera tracker's row: a tenth of the
trials, each reading one 200x150 segmentation image of the robot's tracking camera per yaw
sample). The frame rows time
``ScenePhysics.render`` of the overview camera at 320x240 (``MUJOCO_GL``: egl unless set),
alone and with the video's text overlay and H.264 encoding. The 1-minute load average is
printed: other processes on the machine lower every number.

The condition rows are not pinned: they time one whole protocol condition, ``--runs`` runs (50)
of the 400-trial impulse protocol (D = 10) of the ``calibrated`` configuration
(:func:`engagerl.scene.session.scene_impulses`, what ``engagerl scene --tables`` runs for each
duration), wall-clock seconds from the call to the result, with 1 worker process and with
``--workers`` (default: the cores in the CPU affinity), including the workers' start.
``--no-condition`` leaves them out.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import engagerl.scene  # noqa: F401  (MUJOCO_GL=egl by default without a display)


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:  # pragma: no cover
        return "n/a"


def bench_trials(trials: int, repeats: int, ideal: bool, tracker: str = "sensor") -> float:
    from engagerl.experiments.configs import get_config
    from engagerl.scene.session import SceneRun, protocol_schedule
    from engagerl.scene.sim import SceneSettings

    exp = get_config("calibrated")
    best = 0.0
    for rep in range(repeats):
        mu = protocol_schedule(exp, "step", trials=trials)
        s = SceneRun.start("meta", exp, exp.task(mu),
                          SceneSettings(ideal_head=ideal, tracker=tracker), seed=rep)
        s.step()  # first call: load the compiled kernel (and calibrate the camera tracker)
        t0 = time.perf_counter()
        for _ in range(trials - 1):
            s.step()
        best = max(best, (trials - 1) / (time.perf_counter() - t0))
    return best


def bench_frames(frames: int, repeats: int, encode: bool) -> float:
    """Frames per second of the overview camera at 320x240 while the scene runs.

    One frame every 4 control steps (the video's 25 frames per simulated second); with
    ``encode`` each frame also gets the text overlay and goes to an H.264 file.
    """
    import numpy as np

    from engagerl.scene.sim import ScenePhysics
    from engagerl.scene.video import VideoWriter, annotate

    ph = ScenePhysics()
    ph.render("overview", 320, 240)  # create the GL context
    gaze = np.full(5, 20.0)
    best = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(repeats):
            ph.reset()
            grabbed: list[np.ndarray] = []

            def grab(_k: int, grabbed: list[np.ndarray] = grabbed) -> None:
                frame = ph.render("overview", 320, 240)
                grabbed.append(annotate(frame, ["trial 1", "theta 5.00", "e 5.00"])
                               if encode else frame)

            t0 = time.perf_counter()
            if encode:
                with VideoWriter(Path(tmp) / f"b{rep}.mp4", 25.0) as vw:
                    while len(grabbed) < frames:
                        ph.run_trial(2, 0.5, gaze, grab, 4)
                        for f in grabbed[vw.frames:]:
                            vw.append(f)
            else:
                while len(grabbed) < frames:
                    ph.run_trial(2, 0.5, gaze, grab, 4)
            best = max(best, len(grabbed) / (time.perf_counter() - t0))
    return best


def bench_condition(runs: int, workers: int) -> float:
    """Wall seconds of one 400-trial impulse condition (D = 10), ``runs`` runs, ``workers``."""
    from engagerl.experiments.configs import get_config
    from engagerl.scene.session import scene_impulses
    from engagerl.scene.sim import SceneSettings

    exp = get_config("calibrated")
    t0 = time.perf_counter()
    scene_impulses(exp, [10], runs=runs, seed=0, settings=SceneSettings(), workers=workers)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=500, help="trials per pass (500)")
    ap.add_argument("--frames", type=int, default=150, help="frames per pass (150)")
    ap.add_argument("--repeats", type=int, default=2, help="passes; the best is shown (2)")
    ap.add_argument("--runs", type=int, default=50,
                    help="runs of the timed protocol condition (50)")
    ap.add_argument("--workers", type=int, default=None,
                    help="workers of the condition's second row (default: the cores in the "
                         "CPU affinity)")
    ap.add_argument("--no-condition", action="store_true",
                    help="leave out the protocol-condition rows")
    args = ap.parse_args()
    from engagerl.sweep.executors import available_cores

    workers = args.workers or available_cores()
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if cores is not None:
        os.sched_setaffinity(0, {sorted(cores)[0]})
    rows = [
        ("trials/s, physical head (no rendering)", bench_trials(args.trials, args.repeats,
                                                                False)),
        ("trials/s, ideal head (no rendering)", bench_trials(args.trials, args.repeats, True)),
        ("trials/s, camera tracker (200x150 images)", bench_trials(
            max(20, args.trials // 10), args.repeats, False, "camera")),
        ("frames/s, render 320x240 (with physics)", bench_frames(args.frames, args.repeats,
                                                                 False)),
        ("frames/s, render + overlay + H.264", bench_frames(args.frames, args.repeats, True)),
    ]
    if not args.no_condition:
        if cores is not None:
            os.sched_setaffinity(0, cores)  # the workers inherit the affinity
        for w in sorted({1, workers}):
            rows.append((f"s, {args.runs} runs x 400 trials, {w} worker{'s' if w > 1 else ''}",
                         bench_condition(args.runs, w)))
    print(f"{'measurement':44s} {'value':>10s}")
    print("-" * 55)
    for name, value in rows:
        print(f"{name:44s} {value:10.1f}")
    ncores = len(cores) if cores is not None else os.cpu_count()
    print(f"rates on one core, condition rows on {ncores}; "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}; load average {_load()}; "
          f"{args.trials} trials, {args.frames} frames per pass, best of {args.repeats}")


if __name__ == "__main__":
    main()
