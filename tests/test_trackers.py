"""Head-pose tracker readers, trial cutting, scene yaws and ``engagerl estimate``."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from engagerl.agent import OnlineAgent
from engagerl.cli import main
from engagerl.errors import UsageError
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.headpose.trackers import (
    YawSamples,
    cube_yaws,
    cut_trials,
    estimate_trials,
    fixed_windows,
    read_openface,
    read_scene,
    read_tracker,
    read_yaw_csv,
    read_yaw_jsonl,
    reliable,
    yaw_towards,
)
from engagerl.sessionlog import SessionLog, agent_record
from engagerl.task import TaskConfig

pytest.importorskip("scipy")  # the estimator's interval (extra 'repro')

EXAMPLES = Path(__file__).parent.parent / "docs" / "examples"
T0 = 1765800000.0


def _frames(n=60, seed=0):
    """(t, yaw_deg, confidence, success) at 10 Hz with some lost and doubtful frames."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(n) / 10.0, 3)
    yaw = np.round(-30.0 + 5.0 * rng.standard_normal(n), 4)
    conf = np.round(rng.uniform(0.5, 1.0, n), 2)
    ok = rng.random(n) > 0.1
    return t, yaw, conf, ok


def _write_openface(path, t, yaw, conf, ok, extra_columns=True):
    names = ["frame", "face_id", "timestamp", "confidence", "success"]
    if extra_columns:
        names += ["gaze_angle_x", "pose_Tx", "pose_Ty", "pose_Tz"]
    names += ["pose_Rx", "pose_Ry", "pose_Rz"]
    lines = [", ".join(names)]  # OpenFace's separator: names and values after ", "
    for k in range(t.size):
        vals = [str(k + 1), "0", f"{t[k]:.3f}", f"{conf[k]:.2f}", str(int(ok[k]))]
        if extra_columns:
            vals += ["0.01", "2.0", "-90.0", "850.0"]
        vals += ["0.1", repr(math.radians(yaw[k])), "-0.02"]
        lines.append(", ".join(vals))
    path.write_text("\n".join(lines) + "\n")


def test_openface_reader_strips_the_leading_spaces_and_converts_radians(tmp_path):
    t, yaw, conf, ok = _frames()
    path = tmp_path / "of.csv"
    _write_openface(path, t, yaw, conf, ok)
    assert path.read_text().startswith("frame, face_id, timestamp, confidence, success")
    s = read_openface(path)
    assert np.array_equal(s.time, t) and np.array_equal(s.confidence, conf)
    assert np.array_equal(s.success, ok)
    np.testing.assert_allclose(s.yaw, yaw, rtol=0, atol=1e-12)  # pose_Ry, in degrees
    assert read_tracker(path).yaw.tolist() == s.yaw.tolist()  # detected as OpenFace


def test_plain_csv_and_json_lines_read_the_same_samples(tmp_path):
    t, yaw, conf, _ = _frames()
    c = tmp_path / "y.csv"
    c.write_text("timestamp, yaw_deg, confidence\n"
                 + "".join(f"{T0 + a!r}, {b!r}, {d!r}\n"
                           for a, b, d in zip(t.tolist(), yaw.tolist(), conf.tolist(),
                                              strict=True)))
    j = tmp_path / "y.jsonl"
    j.write_text("".join(json.dumps({"timestamp": T0 + a, "yaw_deg": b, "confidence": d})
                         + "\n" for a, b, d in zip(t.tolist(), yaw.tolist(), conf.tolist(),
                                                   strict=True))
                 + "\n")
    a, b = read_yaw_csv(c), read_yaw_jsonl(j)
    for s in (a, b, read_tracker(c), read_tracker(j)):
        assert s.time.tolist() == (T0 + t).tolist() and s.yaw.tolist() == yaw.tolist()
        assert s.confidence.tolist() == conf.tolist() and s.success.all()
    no_conf = tmp_path / "n.csv"
    no_conf.write_text("timestamp,yaw_deg\n0.0,1.5\n0.5,-2.0\n")
    assert read_tracker(no_conf).confidence.tolist() == [1.0, 1.0]


def test_unreliable_frames_are_dropped_at_the_threshold():
    s = YawSamples(np.arange(5.0), np.zeros(5), np.array([0.9, 0.8, 0.79, 1.0, 0.95]),
                   np.array([True, True, True, True, False]))
    assert reliable(s, 0.8).tolist() == [True, True, False, True, False]
    assert reliable(s, 0.0).tolist() == [True, True, True, True, False]  # success still counts
    assert reliable(s, 0.95).tolist() == [False, False, False, True, False]


def test_cut_trials_by_hand():
    times = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.7])
    trials = cut_trials(times, [0.5, 1.5, 1.5, 3.0])
    # [0.5, 1.5): 0.5 and 1.0; [1.5, 1.5): empty; [1.5, 3.0): 1.5, 2.0, 2.5. 0.0 and 3.0+ out.
    assert [x.tolist() for x in trials] == [[1, 2], [], [3, 4, 5]]
    with pytest.raises(UsageError, match="non-decreasing"):
        cut_trials(times, [2.0, 1.0])
    b = fixed_windows(times, 1.0)
    assert b.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert sum(x.size for x in cut_trials(times, b)) == times.size  # every sample in a window


def test_yaw_towards_by_hand():
    head = (0.0, -100.0, 1000.0)
    assert yaw_towards(head, (0.0, 0.0, 0.0)) == 0.0            # facing the camera
    assert yaw_towards(head, (-500.0, 200.0, 500.0)) == pytest.approx(45.0)
    assert yaw_towards(head, (500.0, 200.0, 500.0)) == pytest.approx(-45.0)
    assert yaw_towards(head, (-1000.0, 0.0, 1000.0)) == pytest.approx(90.0)
    assert yaw_towards((0, 0, 0), (1.0, 0.0, math.sqrt(3.0) * -1.0)) == pytest.approx(-30.0)


def test_scene_file_gives_each_action_its_yaw(tmp_path):
    sc = read_scene(EXAMPLES / "cubes.toml")
    assert sorted(sc.yaws) == [1, 2, 3, 4, 5, 6]
    assert sc.yaws[6] == 50.0  # given directly
    assert sc.yaws[1] == pytest.approx(-50.0, abs=0.05) and sc.yaws[5] == pytest.approx(30.0,
                                                                                          abs=0.05)
    assert sc.target(2) == sc.yaws[2]
    with pytest.raises(UsageError, match="no object for action 7"):
        sc.target(7)
    for bad, msg in [({"cube": [{"action": 1, "position": [1.0, 0.0, 0.0]}]}, "no 'head"),
                     ({"cube": [{"action": 1, "yaw": 3.0, "position": [0, 0, 0]}]},
                      "exactly one"),
                     ({"cube": [{"action": 1, "yaw": 3.0}, {"action": 1, "yaw": 4.0}]},
                      "two objects"),
                     ({"cube": [{"action": 0, "yaw": 3.0}]}, "whole number >= 1"),
                     ({"cube": [{"action": 1, "yaw": float("nan")}]}, "finite"),
                     ({"cube": [{"action": 1, "yaw": 1.0, "colour": "red"}]}, "unknown key"),
                     ({"head": [0, 0], "cube": [{"action": 1, "position": [1, 2, 3]}]},
                      "three numbers"),
                     ({"cubes": []}, "needs \\[\\[cube\\]\\]"),
                     ({"cube": [{"action": 1, "yaw": 1.0}], "yaw_sign": 2}, "1 or -1")]:
        with pytest.raises(UsageError, match=msg):
            cube_yaws(bad)
    broken = tmp_path / "bad.toml"
    broken.write_text("[[cube]\naction = 1\n")
    with pytest.raises(UsageError, match="not valid TOML"):
        read_scene(broken)


def test_estimate_trials_updates_the_estimator_on_each_trials_reliable_samples():
    t, yaw, conf, ok = _frames(80, seed=3)
    s = YawSamples(t, yaw, conf, ok)
    keep = reliable(s, 0.7)
    bounds = [0.0, 2.0, 2.0, 5.0, 8.0]
    targets = [-30.0, 10.0, -25.0, -35.0]
    got = estimate_trials(EngagementEstimator(), s, keep, bounds, targets)
    by_hand = EngagementEstimator()
    ranges = [(0.0, 2.0), (2.0, 2.0), (2.0, 5.0), (5.0, 8.0)]
    for tr, (lo, hi), target in zip(got, ranges, targets, strict=True):
        inside = (t >= lo) & (t < hi)
        use = inside & keep
        assert (tr.n_samples, tr.n_dropped) == (use.sum(), (inside & ~keep).sum())
        if use.any():
            assert tr.e_hat == by_hand.update(yaw[use], target)
            assert (tr.e_hat_low, tr.e_hat_high) == by_hand.interval
            assert tr.e_hat_low <= tr.e_hat <= tr.e_hat_high
        else:  # the empty trial leaves the estimate where it was
            assert math.isnan(tr.msd) and math.isnan(tr.e_hat_low)
            assert tr.e_hat == by_hand.e_hat
    assert got[1].n_samples == 0 and got[2].n_samples > 0
    # the target matters: the same samples against another object give another estimate
    other = estimate_trials(EngagementEstimator(), s, keep, bounds, [0.0] * 4)
    assert other[0].e_hat != got[0].e_hat
    # yaw_sign flips the tracker's yaws
    flipped = YawSamples(t, -yaw, conf, ok)
    again = estimate_trials(EngagementEstimator(), flipped, keep, bounds, targets, -1.0)
    assert [x.e_hat for x in again] == [x.e_hat for x in got]


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_estimate_of_the_examples_gives_back_the_sessions_online_estimates(tmp_path):
    # docs/examples/session.csv was logged by a robot that estimated each trial online from
    # the reliable frames of the tracker (make_examples.py); offline, from any of the three
    # recordings of the same frames, `engagerl estimate` must find the same estimates.
    logged = _rows(EXAMPLES / "session.csv")[1:]
    for name, extra, exact in [("yaw.csv", [], True), ("yaw.jsonl", [], True),
                               ("openface.csv", ["--time-offset", str(T0)], False)]:
        out = tmp_path / f"{name}.est.csv"
        assert main(["estimate", str(EXAMPLES / name), "--log", str(EXAMPLES / "session.csv"),
                     "--scene", str(EXAMPLES / "cubes.toml"), "--out", str(out), *extra]) == 0
        est = _rows(out)
        assert len(est) == len(logged) == 10
        for e, row in zip(est, logged, strict=True):
            assert e["action"] == row["prev_action"]
            assert float(e["target_yaw"]) == float(row["target_yaw"])
            assert int(e["n_samples"]) == len(row["yaws"].split(";"))
            for col, logcol in (("e_hat", "e_hat"), ("e_hat_low", "e_hat_low"),
                                ("e_hat_high", "e_hat_high"), ("reward", "reward"),
                                ("logged_reward", "reward")):
                if exact:
                    assert float(e[col]) == float(row[logcol]), (name, col)
                else:  # OpenFace's radians, printed to 6 decimals
                    assert float(e[col]) == pytest.approx(float(row[logcol]), abs=1e-5)


def _session_log(path, times):
    agent = OnlineAgent("meta", preset="tcds-best", seed=2)
    agent.act()
    with SessionLog(path) as log:
        log.append(agent_record(agent, None, None, time=times[0]))
        for t in times[1:]:
            executed = agent.decision
            agent.learn(0.1)
            log.append(agent_record(agent, executed, 0.1, time=t))
    return log.path


def test_estimate_cuts_a_generated_recording_at_the_logs_decision_times(tmp_path):
    t, yaw, conf, ok = _frames(100, seed=5)  # 0.0 .. 9.9 s
    rec = tmp_path / "of.csv"
    _write_openface(rec, t, yaw, conf, ok, extra_columns=False)
    log = _session_log(tmp_path / "session.csv", [T0 + 1.0, T0 + 3.0, T0 + 3.5, T0 + 8.0])
    out = tmp_path / "est.csv"
    assert main(["estimate", str(rec), "--log", str(log), "--out", str(out), "--time-offset",
                 str(T0), "--min-confidence", "0.6", "--task", "hp_k=2,sigma_n=0.5",
                 "--level", "0.9"]) == 0
    est = _rows(out)
    rows = _rows(log)
    task = TaskConfig(hp_k=2.0, sigma_n=0.5)
    by_hand = EngagementEstimator.from_task(task)
    by_hand.confidence = 0.9
    s = read_openface(rec)
    keep = ok & (conf >= 0.6)
    for i, e in enumerate(est):
        lo, hi = (float(rows[i]["time"]) - T0, float(rows[i + 1]["time"]) - T0)
        assert (float(e["start"]) - T0, float(e["end"]) - T0) == pytest.approx((lo, hi))
        a = int(rows[i + 1]["prev_action"])
        assert int(e["action"]) == a and float(e["target_yaw"]) == task.cube_yaws[a - 1]
        use = (t >= lo - 1e-9) & (t < hi - 1e-9) & keep
        assert int(e["n_samples"]) == use.sum()
        assert float(e["e_hat"]) == by_hand.update(s.yaw[use], task.cube_yaws[a - 1])
    assert len(est) == 3


def test_estimate_without_a_log_uses_fixed_windows(tmp_path):
    rec = tmp_path / "y.jsonl"
    rec.write_text("".join(json.dumps({"timestamp": 100 + 0.25 * k, "yaw_deg": 4.0 + (k % 3)})
                           + "\n" for k in range(20)))  # 100.0 .. 104.75 s
    out = tmp_path / "est.csv"
    assert main(["estimate", str(rec), "--trial-seconds", "2", "--target-yaw", "5",
                 "--out", str(out)]) == 0
    est = _rows(out)
    assert [int(e["n_samples"]) for e in est] == [8, 8, 4]
    assert "action" not in est[0] and float(est[0]["target_yaw"]) == 5.0
    by_hand = EngagementEstimator.from_task(TaskConfig())  # the documented default
    assert float(est[0]["e_hat"]) == by_hand.update([4.0 + (k % 3) for k in range(8)], 5.0)


def _fails(capsys, argv, *pieces):
    assert main(["estimate", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("engagerl estimate: error:") and "\n" not in err, err
    for p in pieces:
        assert p in err, err
    return err


def test_malformed_inputs_end_with_one_line_and_exit_2(tmp_path, capsys):
    log = _session_log(tmp_path / "session.csv", [T0, T0 + 1.0, T0 + 2.0])
    out = str(tmp_path / "est.csv")
    good = tmp_path / "good.csv"
    good.write_text("timestamp,yaw_deg\n" + "".join(f"{T0 + k / 4},{k}\n" for k in range(8)))

    def bad(name, text):
        p = tmp_path / name
        p.write_text(text)
        return str(p)

    cases = [
        (bad("nohead.csv", "time,yaw\n1,2\n"), ["no column(s) timestamp, yaw_deg"]),
        (bad("word.csv", "timestamp,yaw_deg\n1.0,2.0\n1.5,left\n"), ["line 3", "yaw_deg"]),
        (bad("short.csv", "timestamp,yaw_deg,confidence\n1.0,2.0\n"), ["line 2", "fields"]),
        (bad("inf.csv", "timestamp,yaw_deg\n1.0,inf\n"), ["not finite"]),
        (bad("back.csv", "timestamp,yaw_deg\n2.0,1\n1.0,1\n"), ["go back"]),
        (bad("empty.csv", "timestamp,yaw_deg\n"), ["no samples"]),
        (bad("of.csv", "frame, timestamp, confidence, success, pose_Rx, pose_Rz\n"),
         ["not an OpenFace", "pose_Ry"]),
        (bad("of2.csv", "frame, timestamp, confidence, success, pose_Rx, pose_Ry, pose_Rz\n"
                        "1, 0.0, 0.9, 2, 0.1, 0.2, 0.3\n"), ["success must be 0 or 1"]),
        (bad("of3.csv", "frame, timestamp, confidence, success, pose_Rx, pose_Ry, pose_Rz\n"
                        "1, 0.0, 0.9, 1, 0.1, 0.2\n"), ["line 2", "6 fields"]),
        (bad("j.jsonl", '{"timestamp": 1, "yaw_deg": 2}\n{"timestamp": 2, "yaw_deg": \n'),
         ["line 2", "not JSON"]),
        (bad("j2.jsonl", '{"timestamp": 1}\n'), ["line 1", "'yaw_deg'"]),
        (bad("j3.jsonl", '[1, 2]\n'), ["JSON object"]),
        (bad("j4.jsonl", '{"timestamp": 1, "yaw_deg": "7"}\n'), ["finite number"]),
        (str(tmp_path / "absent.csv"), ["does not exist"]),
        (bad("of4.csv", "timestamp, confidence, success, pose_Rx, pose_Ry, pose_Rz\n"
                        "0.5, 0.9, 1, 0.1, 0.2, 0.3\n"), ["no tracker sample falls",
                                                          "--time-offset"]),
    ]
    for path, pieces in cases:
        _fails(capsys, [path, "--log", str(log), "--out", out], *pieces)
    # the modes and the options
    _fails(capsys, [str(good), "--out", out], "give --log")
    _fails(capsys, [str(good), "--out", out, "--trial-seconds", "1"], "give --log")
    _fails(capsys, [str(good), "--log", str(log), "--trial-seconds", "1", "--out", out],
           "without --log")
    _fails(capsys, [str(good), "--trial-seconds", "0", "--target-yaw", "0", "--out", out],
           "positive")
    _fails(capsys, [str(good), "--log", str(log), "--out", out, "--time-offset=-1e6"],
           "--time-offset")
    _fails(capsys, [str(good), "--log", str(log), "--out", out, "--task", "hp_kk=1"],
           "hp_kk")
    _fails(capsys, [str(good), "--log", str(log), "--out", out, "--level", "1.5"],
           "confidence")
    _fails(capsys, [str(good), "--log", str(log), "--out", str(good)], "input file")
    _fails(capsys, [str(good), "--log", str(log), "--out", out, "--scene",
                    bad("s.toml", "head = [0, 0, 1]\n")], "s.toml", "[[cube]]")
    _fails(capsys, [str(good), "--log", str(log), "--out", out, "--scene",
                    bad("s2.toml", "[[cube]]\naction = 1\nyaw = 0.0\n")], "no object for action")
    _fails(capsys, [str(good), "--log", bad("notlog.csv", "a,b\n1,2\n"), "--out", out],
           "not a session log")
    assert not Path(out).exists()  # nothing written by any failed run


def test_the_example_files_are_the_generators_output(tmp_path):
    # docs/examples is reproducible: the generator, run into a copy, rewrites the same files
    copy = tmp_path / "examples"
    shutil.copytree(EXAMPLES, copy)
    import runpy

    runpy.run_path(str(copy / "make_examples.py"), run_name="__main__")
    for name in ("session.csv", "openface.csv", "yaw.csv", "yaw.jsonl"):
        if name == "session.csv":  # the log's times are fixed; every column must match
            assert (copy / name).read_text() == (EXAMPLES / name).read_text(), name
        else:
            assert (copy / name).read_bytes() == (EXAMPLES / name).read_bytes(), name
