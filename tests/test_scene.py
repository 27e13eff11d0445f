"""The 3D interaction scene (engagerl.scene, extra 'scene'): physics, pixels, sessions, CLI, Gym.

Skipped when MuJoCo is not installed; the render tests also skip when no headless OpenGL
(Mesa's EGL or OSMesa) can be started.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import engagerl.scene  # noqa: F401  (sets MUJOCO_GL=egl without a display, before mujoco loads)

mujoco = pytest.importorskip("mujoco", reason="the scene needs the extra 'scene' (MuJoCo)")

from engagerl.cli import main  # noqa: E402
from engagerl.experiments.configs import get_config  # noqa: E402
from engagerl.scene.session import (  # noqa: E402
    SceneRun,
    protocol_schedule,
    scene_impulses,
)
from engagerl.scene.sim import (  # noqa: E402
    CUBE_NAMES,
    Interaction,
    ScenePhysics,
    SceneSettings,
)
from engagerl.task import TaskConfig  # noqa: E402


@pytest.fixture(scope="module")
def physics() -> ScenePhysics:
    return ScenePhysics()


def _renderable(ph: ScenePhysics) -> None:
    try:
        ph.render("overview", 320, 240)
    except Exception as exc:  # no EGL/OSMesa context on this machine
        pytest.skip(f"headless rendering unavailable ({type(exc).__name__}: {exc})")


# ---------------------------------------------------------------------------------------
# Pixels: the six cubes and the head in the overview camera.
def _hue(rgb: np.ndarray) -> float:
    import colorsys

    return colorsys.rgb_to_hsv(*(np.asarray(rgb, dtype=float) / 255.0))[0]


def test_frame_shows_six_cubes_in_their_colours_and_the_head(physics):
    _renderable(physics)
    physics.reset()
    frame = physics.render("overview", 320, 240)
    seg = physics.segment("overview", 320, 240)
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    m = physics.model
    hues = [_hue(255 * m.geom(n).rgba[:3]) for n in CUBE_NAMES]
    for i, name in enumerate(CUBE_NAMES):
        mask = seg == m.geom(name).id
        assert mask.sum() >= 20, f"{name} covers {mask.sum()} pixels: not visible"
        seen = frame[mask].mean(axis=0)
        # the rendered colour is nearest in hue to this cube's own colour, not another's
        dist = [min(abs(_hue(seen) - h), 1 - abs(_hue(seen) - h)) for h in hues]
        assert int(np.argmin(dist)) == i, f"{name}: rendered {seen.round()} reads as cube " \
                                          f"{int(np.argmin(dist)) + 1}"
        assert seen.max() - seen.min() > 60, f"{name} is grey in the frame: {seen.round()}"
    head = seg == m.geom("p_head").id
    assert head.sum() >= 100
    skin = frame[head].mean(axis=0)
    assert skin[0] > skin[1] > skin[2] and skin[0] > 120, f"the head is not skin-coloured: {skin}"
    for part in ("p_nose", "p_eye_l", "p_eye_r"):  # the face shows its direction
        assert (seg == m.geom(part).id).sum() > 0, f"{part} not visible"
    # and the camera looks where expected: the cubes' pixels lie left to right 1..6
    xs = [np.nonzero(seg == m.geom(n).id)[1].mean() for n in CUBE_NAMES]
    assert xs == sorted(xs)


# ---------------------------------------------------------------------------------------
# The head and its sensor.
def _settle(ph: ScenePhysics, yaw: float, trials: int = 1) -> np.ndarray:
    out = np.empty(0)
    for _ in range(trials):
        out = ph.run_trial(2, 0.5, np.full(5, yaw))
    return out


def test_yaw_sensor_follows_a_commanded_gaze_after_settling():
    ph = ScenePhysics()
    for target in (25.0, -40.0, 3.0):
        got = _settle(ph, target)
        assert abs(got[-1] - target) < 0.3, (target, got)
        # the face direction (a frame sensor) agrees with the yaw sensor's heading
        fx = ph.data.sensor("face_direction").data
        heading = math.degrees(math.atan2(-fx[1], -fx[0]))
        assert abs(heading - got[-1]) < 0.5


def test_head_lags_and_its_speed_is_capped():
    s = SceneSettings(head_peak_speed=200.0)
    ph = ScenePhysics(s)
    ph.run_trial(2, 0.5, np.zeros(5))
    # a 60-degree gaze shift held for one window (0.24 s): the head cannot get there
    yaws, speeds = [], []
    q = ph.model.joint("neck_yaw").dofadr[0]

    def probe(_k: int) -> None:
        yaws.append(ph.head_yaw())
        speeds.append(abs(math.degrees(ph.data.qvel[q])))

    got = ph.run_trial(2, 0.5, np.array([60.0, 0.0, 0.0, 0.0, 0.0]), probe, 1)
    assert got[0] < 50.0, "the head reached a 60-degree target in 0.24 s: no lag"
    assert max(speeds) < 1.15 * 200.0, max(speeds)
    assert max(speeds) > 0.6 * 200.0
    ideal = ScenePhysics(SceneSettings(ideal_head=True))
    ideal.run_trial(2, 0.5, np.zeros(5))
    got = ideal.run_trial(2, 0.5, np.array([60.0, -10.0, 0.0, 5.0, 1.0]))
    np.testing.assert_allclose(got, [60.0, -10.0, 0.0, 5.0, 1.0], atol=1e-9)


def test_cubes_sit_at_their_yaw_from_the_head(physics):
    physics.reset()
    centre = physics.neck_axis
    for name, yaw in zip(CUBE_NAMES, physics.settings.cube_yaws, strict=True):
        d = physics.model.body(name).pos[:2] - centre
        # the person faces -x, and positive yaw turns the face towards -y
        assert math.degrees(math.atan2(-d[1], -d[0])) == pytest.approx(yaw, abs=1e-9)


# ---------------------------------------------------------------------------------------
# The gesture.
def test_gesture_points_at_each_cube_without_self_collision():
    ph = ScenePhysics()
    for cube in range(6):
        for u in (0.0, 1.0):
            ph.reset()
            tip = []

            def probe(k: int, tip=tip) -> None:
                if k == 88:  # 0.88 s: the slowest gesture (0.8 s) is done, not yet returning
                    tip.append((ph.data.site("fingertip").xpos.copy(),
                                ph.data.body("r_hand").xmat.reshape(3, 3)[:, 0].copy()))

            ph.run_trial(cube, u, np.zeros(5), probe, 1)
            assert ph.contacts == 0, f"cube {cube + 1}, intensity {u}: arm contacts"
            pos, axis = tip[0]
            to_cube = ph.cube_position(cube) - pos
            cos = float(axis @ to_cube / np.linalg.norm(to_cube))
            assert math.degrees(math.acos(min(1.0, cos))) < 4.0, (cube, u)


def test_intensity_sets_the_arms_peak_speed():
    peaks = []
    for u in (0.0, 0.5, 1.0):
        ph = ScenePhysics()
        v = []
        dof = ph.model.joint("shoulder_pitch").dofadr[0]
        ph.run_trial(3, u, np.zeros(5), lambda _k, v=v, ph=ph, dof=dof: v.append(
            abs(ph.data.qvel[dof])), 1)
        peaks.append(max(v[:60]))
    assert peaks[0] < peaks[1] < peaks[2]
    assert peaks[2] / peaks[0] > 2.0  # gesture_slow / gesture_fast = 3.2


# ---------------------------------------------------------------------------------------
# The ideal head has the abstract channel's distribution; the physical head does not.
def _deviations(ideal: bool, trials: int, theta: float, mu: float) -> tuple[np.ndarray, float]:
    task = TaskConfig(reward_source="headpose", n_actions=1, schedule=((1, mu),),
                      sampling="continuous", hp_k=1.2, sigma_n=1.0, hp_n_obs=5)
    inter = Interaction(task, SceneSettings(ideal_head=ideal), seed=11)
    dev = []
    for _ in range(trials):
        rec = inter.trial(1, theta)
        dev.append(rec.yaw - inter.task.cube_yaws[0])
    s = math.hypot(task.hp_k * abs(theta - mu), task.sigma_n)
    return np.concatenate(dev), s


def test_ideal_head_matches_the_abstract_channel_ks():
    from scipy import stats

    from engagerl.kernels.headpose import sample_msd2
    from engagerl.kernels.rng import new_state

    dev, s = _deviations(True, 300, theta=15.0, mu=5.0)
    assert stats.kstest(dev / s, "norm").pvalue > 0.01
    # the trial's mean squared deviation, against the abstract channel's own draws
    msd2 = (dev.reshape(-1, 5) ** 2).mean(axis=1)
    rng = new_state(5, 0)
    ref = np.array([sample_msd2(rng, 1.2 * 10.0, 1.0, 5) for _ in range(3000)])
    assert stats.ks_2samp(msd2, ref).pvalue > 0.01
    # the physical head lags behind large gaze shifts: its spread is visibly smaller
    dev_p, _ = _deviations(False, 300, theta=45.0, mu=5.0)
    dev_i, s = _deviations(True, 300, theta=45.0, mu=5.0)
    assert stats.kstest(dev_i / s, "norm").pvalue > 0.01
    assert stats.kstest(dev_p / s, "norm").pvalue < 1e-4
    assert dev_p.std() < 0.9 * dev_i.std()


# ---------------------------------------------------------------------------------------
# Sessions: determinism, forks, replay.
def _scene_cli(out: Path, *extra: str) -> int:
    return main(["scene", "--protocol", "step", "--trials", "25", "--no-progress",
                 "--out", str(out), *extra])


def test_same_seed_same_trials_csv_bit_for_bit(tmp_path, capsys):
    assert _scene_cli(tmp_path / "a", "--seed", "4") == 0
    assert _scene_cli(tmp_path / "b", "--seed", "4") == 0
    assert _scene_cli(tmp_path / "c", "--seed", "5") == 0
    a = (tmp_path / "a" / "trials.csv").read_bytes()
    assert a == (tmp_path / "b" / "trials.csv").read_bytes()
    assert a != (tmp_path / "c" / "trials.csv").read_bytes()
    rows = list(csv.DictReader((tmp_path / "a" / "trials.csv").open()))
    assert len(rows) == 26 and rows[0]["trial"] == "0"
    assert (tmp_path / "a" / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_trials_csv_replays_through_the_model_exactly(tmp_path):
    out = tmp_path / "s"
    assert _scene_cli(out, "--seed", "2") == 0
    hint = json.loads((out / "session.json").read_text())["replay"]
    args = hint.split()[1:]
    args[args.index("--out") + 1] = str(tmp_path / "replay.csv")
    assert main(args) == 0
    rep = list(csv.DictReader((tmp_path / "replay.csv").open()))
    log = list(csv.DictReader((out / "trials.csv").open()))
    sig_rep = np.array([float(r["sigma"]) for r in rep])
    sig_log = np.array([float(r["sigma"]) for r in log])
    np.testing.assert_allclose(sig_rep[1:], sig_log[1:], rtol=0, atol=1e-12)


def test_forked_impulses_equal_runs_from_the_start():
    exp = get_config("calibrated").with_changes(onset=12, window=10, durations=(1, 4))
    res = scene_impulses(exp, [1, 4], runs=2, seed=3, settings=SceneSettings())
    from engagerl.experiments.protocols import impulse_schedule, protocol_seed

    mu = impulse_schedule(exp.trials, exp.onset, 4, exp.mu_base, exp.mu_perturbed)
    s = SceneRun.start("meta", exp, exp.task(mu), SceneSettings(),
                      seed=protocol_seed(3, "impulse"), run=1)
    while s.trials_done < exp.trials:
        s.step()
    c = s.columns()
    np.testing.assert_array_equal(c["engagement"], res[4].trace["engagement"][1])
    np.testing.assert_array_equal(c["param"], res[4].trace["param"][1])
    assert res[4].metrics["engagement_mad"].shape == (2,)


def test_protocol_schedules_come_from_the_experiments():
    exp = get_config("calibrated")
    step = protocol_schedule(exp, "step")
    assert step.size == exp.step_period * exp.step_count
    assert set(step) == {exp.mu_base, exp.mu_perturbed}
    imp = protocol_schedule(exp, "impulse", duration=3)
    assert np.count_nonzero(imp == exp.mu_perturbed) == 3
    assert imp[exp.onset] == exp.mu_perturbed and imp[exp.onset - 1] == exp.mu_base


# ---------------------------------------------------------------------------------------
# Command line: one-line errors.
@pytest.mark.parametrize("extra, message", [
    (["--scene", "wobble=1"], "unknown scene setting 'wobble'"),
    (["--scene", "head_peak_speed=fast"], "malformed"),
    (["--scene", "control_dt=0.003"], "multiple"),
    (["--protocol", "impulse", "--trials", "50"], "too few"),
    (["--config", "nope"], "unknown experiment configuration"),
    (["--model", "nope"], "unknown model"),
    (["--video-trials", "0", "--video"], "--video-trials"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, extra, message):
    rc = main(["scene", "--no-progress", "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------
# Gymnasium.
def test_scene_env_passes_the_checker_and_is_deterministic():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import engagerl.envs  # noqa: F401  (registers engagerl/Scene-v0)

    env = gym.make("engagerl/Scene-v0", blocks=1, block_length=4, n_actions=3,
                   schedule=((2, 10.0),), head_peak_speed=250.0)
    assert env.unwrapped.task.n_actions == 3 and env.unwrapped.scene.head_peak_speed == 250.0
    check_env(env.unwrapped, skip_render_check=True)

    def episode(seed: int) -> list[float]:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        out = []
        while True:
            _, r, _, trunc, info = env.step(env.action_space.sample())
            out += [r, info["engagement"], *info["yaw"]]
            if trunc:
                return out

    a = episode(1)
    assert a == episode(1) and a != episode(2)
    assert len(a) == 4 * 7  # truncated at the task's length


def test_scene_env_renders_the_overview(physics):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import engagerl.envs  # noqa: F401

    _renderable(physics)
    env = gym.make("engagerl/Scene-v0", render_mode="rgb_array", blocks=1, block_length=3)
    check_env(env.unwrapped)
    env.reset(seed=0)
    env.step((5, np.array([-50.0], np.float32)))
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 10
    from engagerl.errors import UsageError
    from engagerl.scene.env import SceneEnv

    with pytest.raises(UsageError, match="render_mode"):
        SceneEnv(render_mode="human")


@pytest.mark.slow
def test_ideal_head_tables_match_the_abstract_channel():
    # Tables I-IV (durations 1 and 10) in the scene with the ideal head, against the batched
    # abstract channel: the confidence intervals of the means overlap (about 20 s; the full
    # 30-run comparison is in docs/scene.md).
    from engagerl.scene.tables import compare_tables

    cells = compare_tables(get_config("calibrated"), runs=10, seed=1,
                           settings=SceneSettings(ideal_head=True), durations=[1, 10])
    assert len(cells) == 8
    assert sum(c.overlap for c in cells) >= 7, [(c.table, c.duration, c.z) for c in cells]


def test_cli_without_an_opengl_context_says_how_to_get_one(tmp_path):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["MUJOCO_GL"] = "glfw"  # needs a display: no context can be made
    r = subprocess.run([sys.executable, "-m", "engagerl.cli", "scene", "--protocol", "step",
                        "--trials", "2", "--video", "--no-progress", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "cannot render the scene" in last and "MUJOCO_GL=egl" in last
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o" / "trials.csv").exists()


def test_camera_tracker_reads_the_yaw_from_the_robot_camera_image():
    ph = ScenePhysics(SceneSettings(tracker="camera"))
    _renderable(ph)
    for target in (-52.0, -21.0, 4.0, 37.0):
        got = ph.run_trial(0, 0.5, np.full(5, target))
        # read from pixels (the nose on the head's silhouette), not from the joint
        # (pixel quantisation: RMS error 0.4 degrees, at most 1.4, over -58..58 degrees)
        assert abs(got[-1] - ph.head_yaw()) < 1.5, (target, got, ph.head_yaw())
        assert abs(got[-1] - target) < 1.5
    # a face turned further than the calibration saturates instead of failing
    got = ph.run_trial(0, 0.5, np.full(5, 80.0))
    assert 55.0 <= got[-1] <= 60.0
    # the reading comes from the image: a nose moved 2 cm sideways on the face moves it
    ph.run_trial(0, 0.5, np.full(5, 0.0))
    before = ph.camera_yaw()
    ph.model.geom("p_nose").pos[1] += 0.02
    ph.run_trial(0, 0.5, np.full(5, 0.0))
    assert abs(ph.camera_yaw() - before) > 3.0 and abs(ph.head_yaw()) < 0.3
    # and the sensor tracker does read the joint
    ph2 = ScenePhysics()
    got = ph2.run_trial(0, 0.5, np.full(5, -21.0))
    assert got[-1] == pytest.approx(ph2.head_yaw(), abs=1e-9)


# ---------------------------------------------------------------------------------------
# Worker processes: the same tables whatever the number of workers; clean shutdown.
def test_impulse_runs_in_two_workers_equal_one_worker_bit_for_bit():
    exp = get_config("calibrated").with_changes(onset=8, window=6, durations=(1, 3))
    one = scene_impulses(exp, [1, 3], runs=3, seed=5, settings=SceneSettings(), workers=1)
    two = scene_impulses(exp, [1, 3], runs=3, seed=5, settings=SceneSettings(), workers=2)
    for d in (1, 3):
        for k, v in one[d].trace.items():
            assert v.shape[0] == 3
            assert v.tobytes() == two[d].trace[k].tobytes(), (d, k)
        for k, v in one[d].metrics.items():
            assert np.asarray(v).tobytes() == np.asarray(two[d].metrics[k]).tobytes(), (d, k)
    # the runs differ from each other (each has its own streams), so the order is checked too
    assert not np.array_equal(one[3].trace["param"][0], one[3].trace["param"][1])


CLI = "import sys; from engagerl.cli import main; sys.exit(main())"


def _descendants(pid: int) -> set[int]:
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        kids = []
        for task in Path(f"/proc/{p}/task").glob("*"):  # children of every thread
            try:
                kids += (task / "children").read_text().split()
            except OSError:
                continue
        for k in map(int, kids):
            if k not in out:
                out.add(k)
                todo.append(k)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads /proc (Linux)")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT", "SIGKILL"])
def test_tables_workers_stop_on_a_signal_leaving_no_process(tmp_path, sig):
    # Runs made long (12 s trials: each run takes tens of seconds), so a command that waited
    # for its workers' runs to finish would take far longer than the 10 s allowed below.
    # SIGKILL: the command cannot clean up; the kernel kills its workers (PR_SET_PDEATHSIG).
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "t"
    log = (tmp_path / "stderr").open("wb")  # a file, not a pipe: an orphan could hold a pipe
    proc = subprocess.Popen([sys.executable, "-c", CLI, "scene", "--tables", "--runs",
                             "50", "--workers", "2", "--scene", "trial_duration=12",
                             "--no-progress", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + 60
        kids: set[int] = set()
        while time.monotonic() < deadline and proc.poll() is None:
            kids = _descendants(proc.pid)
            if len(kids) >= 2:
                break
            time.sleep(0.2)
        assert len(kids) >= 2, "the workers did not start"
        time.sleep(1.0)  # the workers are computing
        kids |= _descendants(proc.pid)
        proc.send_signal(getattr(signal, sig))
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    err = (tmp_path / "stderr").read_bytes()
    expected = {"SIGTERM": 143, "SIGINT": 130, "SIGKILL": -signal.SIGKILL}[sig]
    assert proc.returncode == expected, err.decode()[-2000:]
    assert b"Traceback" not in err, err.decode()[-2000:]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    left = [k for k in kids if _alive(k)]
    for k in left:  # leave nothing behind when the test fails
        os.kill(k, signal.SIGKILL)
    assert not left, f"worker processes outlived the command: {left}"
    assert not (out / "tables.md").exists() and not (out / "tables.json").exists()
