"""`engagerl replay --session DIR`: a served session replayed from its own files equals the
served agent bit for bit; settings that contradict a session are refused, naming them."""

from __future__ import annotations

import csv
import math
import shutil

import pytest

from _cli import cli, one_line_error
from engagerl.serve.sessions import SessionStore, resolve_config

# Two sessions far from the defaults in every setting a replay depends on.
CONFIGS = {
    "meta-continuous": {"model": "meta", "preset": "tcds-best", "seed": 5, "n_actions": 4,
                        "sampling": "continuous", "param_min": -20.0, "param_max": 30.0,
                        "grid_step": 2.5, "cacla": True, "sigma2q_init": 0.0,
                        "sigma_trend": True, "params": {"gamma": 0.9}},
    "hybrid-grid": {"model": "hybrid", "preset": "default", "seed": 11, "n_actions": 5,
                    "param_min": 0.0, "param_max": 40.0, "grid_step": 4.0, "n_features": 3,
                    "params": {"tau1": 4.0}},
}
STEPS = 60


def reward_of(t: int) -> float:
    return 0.8 * math.sin(0.7 * t) + (0.3 if t % 7 == 0 else -0.1)


def served_session(state_dir, settings: dict) -> tuple[object, list[dict]]:
    """A session made and taught through the real store; the served agent's numbers after
    its first decision and after each learn (row t: after step t)."""
    store = SessionStore(state_dir).open()
    try:
        s = store.create(resolve_config(settings))
        seen = []
        for t in range(STEPS + 1):
            if t:
                with s.lock:
                    s.learn(reward=reward_of(t), expect_step=t - 1)
            a = s.agent
            seen.append({"q": a.q_values.tolist(), "pa": a.probabilities.tolist(),
                         "act": a.actor_outputs.tolist(), "beta": a.beta, "sigma": a.sigma})
        return s.directory, seen
    finally:
        store.close()


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def session(request, tmp_path_factory):
    state = tmp_path_factory.mktemp("replay-session") / "state"
    directory, seen = served_session(state, CONFIGS[request.param])
    return request.param, directory, seen


def read_trace(path) -> list[dict[str, float]]:
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def test_replay_of_a_session_equals_the_served_agent_bit_for_bit(session, tmp_path, capsys):
    name, directory, seen = session
    out = tmp_path / "trace.csv"
    code, text, err = cli(capsys, "replay", "--session", directory, "--out", out)
    assert code == 0, err
    assert "the settings of the session in" in text
    trace = read_trace(out)
    n = CONFIGS[name]["n_actions"]
    assert len(trace) == STEPS + 1
    assert len({max(range(n), key=lambda j: row["pa"][j]) for row in seen}) > 1  # it moved
    for t, (row, want) in enumerate(zip(trace, seen, strict=True)):
        assert [row[f"q{j}"] for j in range(1, n + 1)] == want["q"], t
        assert [row[f"pa{j}"] for j in range(1, n + 1)] == want["pa"], t
        assert [row[f"act{j}"] for j in range(1, n + 1)] == want["act"], t
        assert row["beta"] == want["beta"] and row["sigma"] == want["sigma"], t


def test_the_same_log_without_the_sessions_settings_is_another_trace(session, tmp_path,
                                                                      capsys):
    """What the settings are worth: the log copied away from its session and replayed with
    the defaults gives other numbers (the comparison above is not one the defaults pass)."""
    name, directory, seen = session
    log = tmp_path / "copied.csv"
    shutil.copy(directory / "log.csv", log)
    out = tmp_path / "trace.csv"
    model = CONFIGS[name]["model"]
    code, _, err = cli(capsys, "replay", "--model", model, "--log", log, "--out", out)
    assert code == 0, err
    trace = read_trace(out)
    assert [r["beta"] for r in trace] != [w["beta"] for w in seen]


def test_log_of_a_session_with_other_settings_is_refused(session, tmp_path, capsys):
    name, directory, _ = session
    model = CONFIGS[name]["model"]
    code, _, err = cli(capsys, "replay", "--model", model, "--log", directory / "log.csv",
                       "--out", tmp_path / "t.csv")
    line = one_line_error(code, err, "contradicts the session in", "session.json",
                          f"--session {directory}")
    first = {"meta-continuous": "gamma=0.99", "hybrid-grid": "tau1=100.0"}[name]
    assert first in line, line
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.parametrize("argv,setting", [
    (["--model", "hybrid"], "model=hybrid"),
    (["--preset", "tuned"], "preset=tuned"),
    (["--params", "gamma=0.5"], "gamma=0.5"),
    (["--task", "n_actions=6"], "n_actions=6"),
    (["--task", "param_max=100"], "param_max=100.0"),
    (["--task", "sampling=grid"], "sampling=grid"),
    (["--sigma-trend"], None),
])
def test_session_with_contradicting_settings_is_refused(tmp_path, capsys, argv, setting):
    directory, _ = served_session(tmp_path / "state", {**CONFIGS["meta-continuous"],
                                                       "sigma_trend": False})
    code, _, err = cli(capsys, "replay", "--session", directory, *argv, "--out",
                       tmp_path / "t.csv")
    line = one_line_error(code, err, "contradicts the session in", "leave it out")
    assert (setting or "sigma_trend=true") in line, line


def test_session_with_agreeing_settings_replays(session, tmp_path, capsys):
    name, directory, seen = session
    cfg = CONFIGS[name]
    argv = ["--model", cfg["model"], "--task", f"n_actions={cfg['n_actions']},blocks=3"]
    argv += ["--params", ",".join(f"{k}={v}" for k, v in cfg["params"].items())]
    code, _, err = cli(capsys, "replay", "--session", directory, *argv, "--out",
                       tmp_path / "t.csv")
    assert code == 0, err
    assert [r["beta"] for r in read_trace(tmp_path / "t.csv")] == [w["beta"] for w in seen]


def test_log_of_a_default_session_replays_with_the_defaults(tmp_path, capsys):
    """`replay --log` of a session's log.csv works as before when its settings agree."""
    directory, seen = served_session(tmp_path / "state", {"model": "meta", "seed": 2})
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", directory / "log.csv",
                       "--out", tmp_path / "t.csv")
    assert code == 0, err
    assert [r["beta"] for r in read_trace(tmp_path / "t.csv")] == [w["beta"] for w in seen]


@pytest.mark.parametrize("option,setting", [
    ({"cacla": True}, "cacla=false contradicts"),
    ({"sigma2q_init": 0.0}, "sigma2q_init=1.0 contradicts"),
    ({"n_features": 5}, "n_features=null contradicts"),
    ({"grid_step": 10.0}, "grid_step=5.0 contradicts"),
])
def test_log_of_a_session_refused_for_an_option_the_command_line_lacks(tmp_path, capsys,
                                                                        option, setting):
    """Settings `replay --log` cannot spell (sigma2q_init, n_features) or left at their
    defaults: the session's log is refused, naming the one that differs."""
    directory, _ = served_session(tmp_path / "state", {"model": "meta", "preset": "tcds-best",
                                                       **option})
    code, _, err = cli(capsys, "replay", "--model", "meta", "--preset", "tcds-best", "--log",
                       directory / "log.csv", "--out", tmp_path / "t.csv")
    one_line_error(code, err, setting, "--session")
    code, _, err = cli(capsys, "replay", "--session", directory, "--out", tmp_path / "t.csv")
    assert code == 0, err


def test_session_that_is_not_one(tmp_path, capsys):
    code, _, err = cli(capsys, "replay", "--session", tmp_path, "--out", tmp_path / "t.csv")
    one_line_error(code, err, "holds no session.json", "STATE_DIR/sessions/ID")
    code, _, err = cli(capsys, "replay", "--session", tmp_path / "nope", "--out",
                       tmp_path / "t.csv")
    one_line_error(code, err, "is not a directory")
    code, _, err = cli(capsys, "replay", "--out", tmp_path / "t.csv")
    one_line_error(code, err, "--session DIR")
    (tmp_path / "session.json").write_text("{\"format\": \"engagerl-serve-session\"}")
    code, _, err = cli(capsys, "replay", "--session", tmp_path, "--out", tmp_path / "t.csv")
    one_line_error(code, err, "session.json")
