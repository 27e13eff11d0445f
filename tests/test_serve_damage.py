"""Damaged session files: the start of engagerl serve refuses each in one line naming the file
(and, in a log, the line), never with a traceback; the real command too."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")

from engagerl.errors import UsageError  # noqa: E402
from engagerl.serve.sessions import SessionStore, resolve_config  # noqa: E402

STEPS = 5


def make_session(state: Path) -> Path:
    """A session of STEPS learned steps with head-pose settings; its directory."""
    with SessionStore(state) as store:
        cfg = resolve_config({"model": "meta", "preset": "tcds-best", "seed": 3})
        s = store.create(cfg)
        with s.lock:
            for k in range(STEPS):
                s.learn(reward=0.1 * k)
        return s.directory


def edit_json(path: Path, change) -> None:
    d = json.loads(path.read_text())
    d = change(d)
    path.write_text(json.dumps(d))


def set_cell(log: Path, column: str, value: str) -> None:
    lines = log.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[-1].split(",")
    cells[header.index(column)] = value
    lines[-1] = ",".join(cells)
    log.write_text("\n".join(lines) + "\n")


def _pop(d, *keys):
    for k in keys[:-1]:
        d = d[k]
    del d[keys[-1]]


LAST_LINE = STEPS + 2  # the header, row 0, one line per step
NEXT_LINE = LAST_LINE + 1

# (name, damage(session dir), file the message names, its line or None)
CASES = [
    ("garbage line", lambda d: (d / "log.csv").open("a").write("garbage\n"), "log.csv",
     NEXT_LINE),
    ("17 commas", lambda d: (d / "log.csv").open("a").write("," * 17 + "\n"), "log.csv",
     NEXT_LINE),
    ("binary junk", lambda d: (d / "log.csv").open("ab").write(bytes(range(256)) + b"\n"),
     "log.csv", NEXT_LINE),
    ("reward abc", lambda d: set_cell(d / "log.csv", "reward", "abc"), "log.csv", LAST_LINE),
    ("action x", lambda d: set_cell(d / "log.csv", "action", "x"), "log.csv", LAST_LINE),
    ("session.json []", lambda d: (d / "session.json").write_text("[]"), "session.json", None),
    ("session.json 12", lambda d: (d / "session.json").write_text("12"), "session.json", None),
    ("no config", lambda d: edit_json(d / "session.json", lambda j: (_pop(j, "config"), j)[1]),
     "session.json", None),
    ("no created", lambda d: edit_json(d / "session.json",
                                       lambda j: (_pop(j, "created"), j)[1]),
     "session.json", None),
    ("no config.model", lambda d: edit_json(d / "session.json",
                                            lambda j: (_pop(j, "config", "model"), j)[1]),
     "session.json", None),
    ("headpose extra key", lambda d: edit_json(
        d / "session.json", lambda j: (j["config"]["headpose"].update(x=1), j)[1]),
     "session.json", None),
    ("headpose = 5", lambda d: edit_json(
        d / "session.json", lambda j: (j["config"].update(headpose=5), j)[1]),
     "session.json", None),
    ("config = []", lambda d: edit_json(d / "session.json",
                                        lambda j: (j.update(config=[]), j)[1]),
     "session.json", None),
    ('created "x"', lambda d: edit_json(d / "session.json",
                                        lambda j: (j.update(created="x"), j)[1]),
     "session.json", None),
]


@pytest.mark.parametrize(("damage", "name", "line"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_damaged_session_refused_in_one_line(tmp_path, damage, name, line):
    state = tmp_path / "state"
    directory = make_session(state)
    damage(directory)
    with pytest.raises(UsageError) as info:
        SessionStore(state).open()
    msg = str(info.value)
    assert "\n" not in msg
    assert str(directory / name) in msg, msg
    if line is not None:
        assert f"line {line}" in msg, msg
    with pytest.raises(UsageError):  # the store let go of its lock: the same refusal again
        SessionStore(state).open()


def test_the_command_refuses_a_damaged_session_in_one_line(tmp_path):
    state = tmp_path / "state"
    directory = make_session(state)
    (directory / "log.csv").open("a").write("garbage\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    r = subprocess.run([sys.executable, "-m", "engagerl.cli", "serve", "--state-dir",
                        str(state), "--port", "0"], capture_output=True, text=True, timeout=120,
                       env=env)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert f"{directory / 'log.csv'} line {NEXT_LINE}" in r.stderr
