"""State that cannot be swapped (issue 26, item 4): every log line chained to the one before,
the snapshot bound to its session and its log position. On the real store: an edited reward,
a deleted, reordered or cut line, another session's agent.json (or its snapshot.json) copied
in are refused at start in one line naming the file (and the line); a log and snapshot
written before the chain still load, and are chained from their end."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.errors import UsageError  # noqa: E402
from engagerl.serve.sessions import SessionStore, resolve_config  # noqa: E402

STEPS = 30


def rewards(n, seed=4):
    return np.random.default_rng(seed).normal(0.0, 0.6, n).tolist()


def config(seed):
    return resolve_config({"model": "meta", "preset": "tcds-best", "seed": seed})


def make(state, seeds=(3,), steps=STEPS, snapshot_every=1000):
    """Sessions of ``steps`` learned rewards each, closed (so snapshotted at their last
    step); their directories."""
    dirs = []
    with SessionStore(state, snapshot_every=snapshot_every) as store:
        for seed in seeds:
            s = store.create(config(seed))
            with s.lock:
                for r in rewards(steps, seed):
                    s.learn(reward=r)
            dirs.append(s.directory)
    return dirs


def reference(seed, n):
    agent = OnlineAgent("meta", preset="tcds-best", seed=seed)
    agent.act()
    for r in rewards(n, seed):
        agent.learn(r)
    return agent


def refused(state):
    with pytest.raises(UsageError) as info:
        SessionStore(state).open()
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def lines_of(d):
    return (d / "log.csv").read_text().splitlines(keepends=True)


def put(d, lines):
    (d / "log.csv").write_text("".join(lines))


def test_an_intact_session_loads_with_a_current_snapshot(tmp_path):
    state = tmp_path / "s"
    (d,) = make(state)
    assert (d / "snapshot.json").exists()
    with SessionStore(state) as store:
        s = store.get(d.name)
        assert s.snapshot_step == STEPS and s.agent.state() == reference(3, STEPS).state()


def test_an_edited_reward_before_the_snapshot_is_refused(tmp_path):
    """The snapshot is current, so the replay never reads the edited line: only the chain
    can see it."""
    state = tmp_path / "s"
    (d,) = make(state)
    lines = lines_of(d)
    cells = lines[6].split(",")
    cells[4] = repr(float(cells[4]) + 0.25)  # the reward of step 5
    lines[6] = ",".join(cells)
    put(d, lines)
    msg = refused(state)
    assert f"{d / 'log.csv'} line 7: its chain digest does not follow" in msg, msg


@pytest.mark.parametrize("damage", ["delete", "reorder", "cut", "blank chain"])
def test_a_deleted_reordered_or_cut_line_is_refused(tmp_path, damage):
    state = tmp_path / "s"
    (d,) = make(state)
    lines = lines_of(d)
    if damage == "delete":
        del lines[10]
    elif damage == "reorder":
        lines[10], lines[11] = lines[11], lines[10]
    elif damage == "cut":
        lines[10] = lines[10][: len(lines[10]) // 2] + "\n"
    else:
        lines[10] = lines[10].rpartition(",")[0] + ",\n"
    put(d, lines)
    msg = refused(state)
    assert re.search(re.escape(str(d / "log.csv")) + r" line 1[01]: ", msg), msg


def test_the_last_lines_removed_behind_a_snapshot_are_refused(tmp_path):
    state = tmp_path / "s"
    (d,) = make(state)
    put(d, lines_of(d)[:-3])
    assert "is ahead of its log" in refused(state)


def test_another_sessions_agent_json_is_refused(tmp_path):
    state = tmp_path / "s"
    mine, other = make(state, seeds=(3, 5))
    shutil.copy(other / "agent.json", mine / "agent.json")
    msg = refused(state)
    assert f"{mine / 'agent.json'}: not a snapshot this session wrote" in msg, msg
    # with its snapshot.json too: bound to the other session
    shutil.copy(other / "snapshot.json", mine / "snapshot.json")
    msg = refused(state)
    assert f"{mine / 'snapshot.json'}: it binds the snapshot of session {other.name!r}" in msg
    # the recovery of docs/robot.md: delete both; the log rebuilds the session
    (mine / "agent.json").unlink()
    (mine / "snapshot.json").unlink()
    with SessionStore(state) as store:
        assert store.get(mine.name).agent.state() == reference(3, STEPS).state()


def test_another_sessions_log_is_refused(tmp_path):
    state = tmp_path / "s"
    mine, other = make(state, seeds=(3, 5))
    shutil.copy(other / "log.csv", mine / "log.csv")
    msg = refused(state)  # the chain starts from the session id
    assert f"{mine / 'log.csv'} line 2: its chain digest" in msg, msg


def test_an_agent_json_without_its_binding_is_refused(tmp_path):
    state = tmp_path / "s"
    (d,) = make(state)
    (d / "snapshot.json").unlink()
    assert f"{d / 'agent.json'}: no snapshot.json binds it" in refused(state)


def test_a_crash_between_the_binding_and_the_snapshot_loads(tmp_path, monkeypatch):
    """snapshot.json is written first, naming the new snapshot and the one on disk: a crash
    before agent.json is replaced leaves the old pair, which loads."""
    state = tmp_path / "s"
    (d,) = make(state, steps=10)
    before = (d / "agent.json").read_bytes()
    store = SessionStore(state).open()
    s = store.get(d.name)
    with s.lock:
        for r in rewards(20, 3)[10:]:
            s.learn(reward=r)
        monkeypatch.setattr(OnlineAgent, "save", lambda self, path: (_ for _ in ()).throw(
            OSError(5, "the crash")))
        with pytest.raises(OSError):
            s.checkpoint()
    monkeypatch.undo()
    for s in store:
        s.close()
    store._lock.release()  # a crash: no shutdown snapshot
    assert (d / "agent.json").read_bytes() == before
    assert len(json.loads((d / "snapshot.json").read_text())["snapshots"]) == 2
    with SessionStore(state) as store:
        assert store.get(d.name).agent.state() == reference(3, 20).state()


def unchain(d):
    """What a server before the chain left: no chain column, no snapshot.json."""
    lines = [line.rpartition(",")[0] + "\n" for line in lines_of(d)]
    put(d, lines)
    (d / "snapshot.json").unlink()


def test_a_session_written_before_the_chain_loads_and_is_chained_from_its_end(tmp_path):
    state = tmp_path / "s"
    (d,) = make(state, steps=10)
    unchain(d)
    assert "chain" not in lines_of(d)[0]
    with SessionStore(state) as store:
        s = store.get(d.name)
        assert s.agent.state() == reference(3, 10).state()
        with s.lock:
            for r in rewards(20, 3)[10:]:
                s.learn(reward=r)
    lines = lines_of(d)
    assert lines[0].rstrip("\n").endswith(",chain")
    assert all(line.endswith(",\n") for line in lines[1:12])  # the old lines: no digest
    assert all(re.search(r",[0-9a-f]{16}\n$", line) for line in lines[12:])
    with SessionStore(state) as store:
        assert store.get(d.name).agent.state() == reference(3, 20).state()
    # the first chained line covers every line before it: an old line edited is now seen
    cells = lines[4].split(",")
    cells[4] = repr(float(cells[4]) + 0.25)
    lines[4] = ",".join(cells)
    put(d, lines)
    assert f"{d / 'log.csv'} line 13: its chain digest" in refused(state)
