"""The session log: durable appends, recovery after a crash, replay of a session."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engagerl.agent import OnlineAgent
from engagerl.cli import main
from engagerl.errors import UsageError
from engagerl.sessionlog import (
    COLUMNS,
    LogPool,
    SessionLog,
    agent_record,
    catch_up,
    iter_list,
    read_session_log,
)


def _reward(d, t):
    best = (t // 10) % 6 + 1
    return (1.0 if d.action == best else -0.2) - abs(d.param - 8.0 * best) / 80.0


def _session(path, model="meta", steps=120, **kw):
    agent = OnlineAgent(model, preset="tcds-best", seed=11, **kw)
    agent.act()
    with SessionLog(path) as log:
        log.append(agent_record(agent, None, None, time=0.0))
        for t in range(steps):
            executed = agent.decision
            r = _reward(executed, t)
            agent.learn(r)
            log.append(agent_record(agent, executed, r, time=t + 1.0, e_hat=5.0 + t / 100,
                                    interval=(4.0, 6.0), target_yaw=-10.0,
                                    yaws=[-10.5, -9.25, -10.0]))
    return agent


@pytest.mark.parametrize("model,kw,flags", [
    ("meta", {}, []),
    ("meta", {"sigma_trend": True}, ["--sigma-trend"]),
    ("hybrid", {"cacla": True}, ["--cacla"]),
    ("kalman-ql", {}, []),
    ("meta-2", {}, []),
])
def test_replay_of_a_session_log_gives_back_the_agents_trace(tmp_path, model, kw, flags):
    log = tmp_path / "session.csv"
    _session(log, model, **kw)
    out = tmp_path / "trace.csv"
    assert main(["replay", "--model", model, "--preset", "tcds-best", "--log", str(log),
                 "--out", str(out), *flags]) == 0
    rows = read_session_log(log)
    with out.open(newline="") as fh:
        trace = list(csv.DictReader(fh))
    assert len(trace) == len(rows) == 121
    actions = {int(r["action"]) for r in rows}
    assert len(actions) > 2  # the agent explored: the comparison below is not trivial
    assert (rows[-1]["meta"] != "") == (model in ("meta", "hybrid"))
    assert (rows[-1]["meta2"] != "") == (model == "meta-2")
    for t, (row, tr) in enumerate(zip(rows, trace, strict=True)):
        # beta and meta after learning step t; sigma of the decision taken after it (the
        # replay knows that decision from row t + 1's prev_action: not in the last row)
        assert float(tr["beta"]) == float(row["beta"]), t
        for m in ("meta", "meta2"):  # logged for the models that compute them
            if row[m] != "":
                assert float(tr[m]) == float(row[m]), (t, m)
        if t < len(rows) - 1:
            assert float(tr["sigma"]) == float(row["sigma"]), t


def test_columns_read_back_exactly(tmp_path):
    path = tmp_path / "s.csv"
    agent = _session(path, steps=5)
    rows = read_session_log(path)
    assert list(rows[0]) == list(COLUMNS)
    assert [int(r["step"]) for r in rows] == list(range(6))
    assert rows[0]["prev_action"] == rows[0]["action"] and rows[0]["reward"] == "0.0"
    assert rows[0]["e_hat"] == "" and rows[0]["yaws"] == ""
    last = rows[-1]
    assert (int(last["action"]), float(last["param"])) == (agent.decision.action,
                                                           agent.decision.param)
    assert float(last["sigma"]) == agent.sigma and float(last["beta"]) == agent.beta
    assert float(last["e_hat_low"]) == 4.0 and float(last["time"]) == 5.0
    assert list(iter_list(last["yaws"])) == [-10.5, -9.25, -10.0]
    assert rows[1]["prev_action"] == rows[0]["action"]  # the executed decision is the last one


def test_partial_last_line_is_cut_and_complete_lines_kept(tmp_path):
    path = tmp_path / "s.csv"
    _session(path, steps=7)
    whole = path.read_bytes()
    partial = b"8,8.0,3,-5.0,0.12"  # what a crash during a write can leave
    path.write_bytes(whole + partial)
    assert len(read_session_log(path)) == 8  # readers ignore it too
    with SessionLog(path) as log:
        assert log.rows == 8 and log.recovered_bytes == len(partial)
        assert path.read_bytes() == whole
        log.append({"step": 8, "prev_action": 2, "prev_param": 5.0, "reward": 0.5})
    rows = read_session_log(path)
    assert len(rows) == 9 and rows[-1]["reward"] == "0.5" and rows[-1]["beta"] == ""
    # a crash while the header was being written: the log starts again
    path.write_bytes(b"step,time,prev_")
    with SessionLog(path) as log:
        assert log.rows == 0
    assert path.read_text() == ",".join(COLUMNS) + "\n"


def test_bad_records_are_refused_and_nothing_is_written(tmp_path):
    path = tmp_path / "s.csv"
    good = {"step": 1, "prev_action": 2, "prev_param": 5.0, "reward": 0.5}
    with SessionLog(path) as log:
        before = path.read_bytes()
        for bad, msg in [({**good, "colour": 1}, "unknown session log column"),
                         ({"step": 1, "prev_action": 2, "prev_param": 5.0}, "needs reward"),
                         ({**good, "reward": math.nan}, "finite"),
                         ({**good, "prev_param": math.inf}, "finite"),
                         ({**good, "prev_action": 0}, "action number"),
                         ({**good, "prev_action": 2.5}, "action number"),
                         ({**good, "e_hat": "a\nb"}, "line breaks"),
                         ({**good, "yaws": [1.0, "x"]}, "numbers only")]:
            with pytest.raises(UsageError, match=msg):
                log.append(bad)
            assert path.read_bytes() == before
        assert log.rows == 0
        log.append(good)
        assert log.rows == 1


def test_second_writer_and_foreign_files_are_refused(tmp_path):
    path = tmp_path / "s.csv"
    with SessionLog(path), pytest.raises(UsageError, match="open for writing in another"):
        SessionLog(path)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(UsageError, match="not a session log"):
        SessionLog(other)
    assert other.read_text() == "a,b\n1,2\n"  # untouched
    with pytest.raises(UsageError, match="not a session log"):
        read_session_log(other)
    with pytest.raises(UsageError, match="does not exist"):
        read_session_log(tmp_path / "absent.csv")


def test_truncate_brings_the_log_back_to_a_step(tmp_path):
    path = tmp_path / "s.csv"
    _session(path, steps=6)
    with SessionLog(path) as log:
        log.truncate(4)
        assert log.rows == 4
        with pytest.raises(UsageError):
            log.truncate(5)
    assert [r["step"] for r in read_session_log(path)] == ["0", "1", "2", "3"]


# A writer that acknowledges each step on a pipe once append() has returned.
WRITER = textwrap.dedent("""
    import sys
    from engagerl.agent import OnlineAgent
    from engagerl.sessionlog import SessionLog, agent_record

    from pathlib import Path
    from engagerl.sessionlog import catch_up, read_session_log

    log = SessionLog(sys.argv[1])
    if Path(sys.argv[2]).exists():  # a restart: the checkpoint, then the log's later steps
        agent = OnlineAgent.load(sys.argv[2])
    else:
        agent = OnlineAgent("meta", preset="tcds-best", seed=3)
    rows = read_session_log(sys.argv[1])
    if rows:
        catch_up(agent, rows)
    start = log.rows
    if start == 0:
        agent.act()
        log.append(agent_record(agent, None, None))
        start = 1
    print("ready", flush=True)
    for step in range(start, 10**9):
        executed = agent.decision
        r = 0.01 * (step % 17)
        agent.learn(r)
        rec = agent_record(agent, executed, r, yaws=[0.5 * step, 1.0, -2.0], target_yaw=3.0)
        rec["step"] = step
        log.append(rec)
        if step % 7 == 0:  # a checkpoint now and then; the log holds the steps between
            agent.save(sys.argv[2])
        print(step, flush=True)
""")


def _kill_at_random(script, path, rng):
    proc = subprocess.Popen([sys.executable, str(script), str(path),
                             str(path.with_suffix(".json"))], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "ready\n"
        time.sleep(rng.uniform(0.05, 0.4))
        os.kill(proc.pid, signal.SIGKILL)
        # Through the same buffered reader as "ready": readline() may have read later lines
        # into its buffer, which communicate(timeout=...) (os.read on the pipe) would skip.
        out = proc.stdout.read()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    acked = [int(x) for x in out.split()]
    return acked


def test_kill_9_at_a_random_moment_loses_no_acknowledged_step(tmp_path):
    seed = random.randrange(2**32)
    rng = random.Random(seed)
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    path = tmp_path / "session.csv"
    last = 0
    for round_ in range(2):  # the second writer recovers the log and goes on after the kill
        acked = _kill_at_random(script, path, rng)
        assert acked, f"seed {seed}: the writer acknowledged nothing before the kill"
        assert acked == list(range(last + 1, acked[-1] + 1)), (seed, round_, last, acked[:3])
        raw = path.read_bytes()
        rows = read_session_log(path)
        steps = [int(r["step"]) for r in rows]
        # every acknowledged step is there, in order, once; at most one more (appended, the
        # kill came before its acknowledgement)
        assert steps == list(range(len(steps))), (seed, round_)
        assert acked[-1] <= steps[-1] <= acked[-1] + 1, (seed, round_)
        assert raw.endswith(b"\n"), (seed, round_)  # no partial line
        assert all(len(r) == len(COLUMNS) and None not in r.values() for r in rows)
        assert all(list(iter_list(r["yaws"]))[0] == 0.5 * int(r["step"]) for r in rows[1:])
        last = steps[-1]
    with SessionLog(path) as log:
        assert log.rows == last + 1 and log.recovered_bytes == 0
    # the last checkpoint plus the log is the agent that ran every logged step, bit for bit
    restored = OnlineAgent.load(path.with_suffix(".json"))
    catch_up(restored, read_session_log(path))
    reference = OnlineAgent("meta", preset="tcds-best", seed=3)
    reference.act()
    for step in range(1, last + 1):
        reference.learn(0.01 * (step % 17))
    assert restored.step == last and _state_text(restored) == _state_text(reference)


FULL_DISK = textwrap.dedent("""
    import errno, resource, signal, sys
    from engagerl.sessionlog import SessionLog

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # over the limit: EFBIG, not a signal
    log = SessionLog(sys.argv[1])
    rec = {"step": 1, "prev_action": 2, "prev_param": 5.0, "reward": 0.5, "yaws": [1.0] * 40}
    log.append(rec)
    size = log.path.stat().st_size
    resource.setrlimit(resource.RLIMIT_FSIZE, (size + 100, size + 100))
    try:
        log.append(rec)  # about 200 bytes: crosses the limit part way
    except OSError as exc:
        print("refused", log.rows, log.path.stat().st_size == size, flush=True)
    else:
        print("written", flush=True)
""")


def test_a_failed_write_leaves_the_log_as_it_was(tmp_path):
    # A real failed write (file size limit, as a full disk would): the partial line the
    # kernel wrote is taken back, the log keeps its complete rows.
    script = tmp_path / "full.py"
    script.write_text(FULL_DISK)
    path = tmp_path / "s.csv"
    res = subprocess.run([sys.executable, str(script), str(path)], capture_output=True,
                         text=True, timeout=60, check=True)
    assert res.stdout.split() == ["refused", "1", "True"]
    assert path.read_bytes().endswith(b"\n")
    assert len(read_session_log(path)) == 1


def _state_text(agent):
    return json.dumps(agent.state(), allow_nan=False)


@pytest.mark.parametrize("kw", [{}, {"n_features": 3}], ids=["tcds-state", "3-features"])
def test_a_checkpoint_plus_the_log_gives_back_the_agent_exactly(tmp_path, kw):
    def feats(t):
        return None if not kw else [1.0, (t % 3) / 2.0, (t % 2) * 1.0]

    agent = OnlineAgent("meta", preset="tcds-best", seed=5, **kw)
    agent.act(feats(0))
    path = tmp_path / "s.csv"
    with SessionLog(path) as log:
        log.append(agent_record(agent, None, None))
        for t in range(1, 51):
            executed = agent.decision
            r = _reward(executed, t)
            agent.learn(r, feats(t))
            log.append(agent_record(agent, executed, r))
            if t == 13:
                agent.save(tmp_path / "checkpoint.json")
    rows = read_session_log(path)
    assert (rows[4]["features"] != "") == bool(kw)  # [1, 0.5, 0]: not the default
    restored = OnlineAgent.load(tmp_path / "checkpoint.json")
    assert restored.step == 13
    assert catch_up(restored, rows) == 37
    assert _state_text(restored) == _state_text(agent)
    fresh = OnlineAgent("meta", preset="tcds-best", seed=5, **kw)  # from nothing: whole log
    assert catch_up(fresh, rows) == 50 and _state_text(fresh) == _state_text(agent)
    # a log that is not this agent's, or behind it
    rows[20]["action"] = str(1 + int(rows[20]["action"]) % 6)
    with pytest.raises(UsageError, match="row 20"):
        catch_up(OnlineAgent.load(tmp_path / "checkpoint.json"), rows)
    with pytest.raises(UsageError, match="behind"):
        catch_up(OnlineAgent.load(tmp_path / "checkpoint.json"), rows[:10])


@settings(max_examples=50, deadline=None)
@given(x=st.floats(allow_nan=False, allow_infinity=False),
       ys=st.lists(st.floats(allow_nan=False), max_size=5),
       text=st.text(alphabet=st.characters(blacklist_characters="\r\n",
                                           blacklist_categories=("Cs",)), max_size=10))
def test_every_float_and_text_reads_back_exactly(tmp_path_factory, x, ys, text):
    path = tmp_path_factory.mktemp("log") / "s.csv"
    with SessionLog(path) as log:
        log.append({"step": 1, "prev_action": 3, "prev_param": x, "reward": x, "e_hat": text,
                    "yaws": ys})
    row = read_session_log(path)[0]
    assert float(row["reward"]) == x and math.copysign(1.0, float(row["reward"])) == \
        math.copysign(1.0, x)  # -0.0 stays -0.0
    assert row["e_hat"] == text
    assert list(iter_list(row["yaws"])) == ys


# -- the chain ---------------------------------------------------------------------------------
@contextlib.contextmanager
def _case(name):
    try:
        yield
    except AssertionError as exc:
        raise AssertionError(f"{name}: {exc}") from None


def _lines(path):
    return path.read_text().splitlines(keepends=True)


def test_every_line_is_chained_and_a_change_is_refused_naming_the_line(tmp_path):
    path = tmp_path / "s.csv"
    _session(path, steps=12)
    lines = _lines(path)
    with SessionLog(path) as log:
        assert log.rows == 13 and log.first_chained == 0
        assert log.digest == lines[-1].rstrip("\n").rpartition(",")[2].encode()
        assert log.digest_at(4) == lines[5].rstrip("\n").rpartition(",")[2].encode()
    cases = {
        "edited": lambda ls: ls.__setitem__(5, ls[5].replace(",0.", ",1.", 1)),
        "deleted": lambda ls: ls.__delitem__(5),
        "reordered": lambda ls: ls.insert(6, ls.pop(5)),
        "cut": lambda ls: ls.__setitem__(5, ls[5][:30] + "\n"),
    }
    for name, change in cases.items():
        changed = list(lines)
        change(changed)
        path.write_text("".join(changed))
        with pytest.raises(UsageError, match=f"{path} line [56]: "), _case(name):
            SessionLog(path)
    path.write_text("".join(lines))
    with pytest.raises(UsageError, match="line 2: its chain digest"):
        SessionLog(path, chain_seed="another session")  # the seed is the first link


def test_a_log_written_before_the_chain_is_chained_from_its_end(tmp_path):
    path = tmp_path / "s.csv"
    old = COLUMNS[:-1]
    agent = OnlineAgent("meta", preset="tcds-best", seed=2)
    agent.act()
    with SessionLog(path, old) as log:
        log.append(agent_record(agent, None, None, time=0.0))
        for t in range(5):
            executed = agent.decision
            agent.learn(0.1 * t)
            log.append(agent_record(agent, executed, 0.1 * t, time=t + 1.0))
    before = read_session_log(path)
    with SessionLog(path) as log:
        assert log.migrated and log.rows == 6 and log.first_chained is None
        log.append({"step": 6, "prev_action": 1, "prev_param": 0.0, "reward": 0.5})
        assert log.first_chained == 6
    rows = read_session_log(path)
    assert [{k: v for k, v in r.items() if k != "chain"} for r in rows[:6]] == before
    assert [r["chain"] for r in rows] == [""] * 6 + [rows[6]["chain"]] != [""] * 7
    with SessionLog(path) as log:  # now an ordinary chained log
        assert not log.migrated and log.rows == 7
    lines = _lines(path)
    lines[2] = lines[2].replace(",0.0,", ",0.5,", 1)  # an old line: the new one covers it
    path.write_text("".join(lines))
    with pytest.raises(UsageError, match="line 8: its chain digest"):
        SessionLog(path)


def test_views_read_any_rows_without_the_whole_file(tmp_path, monkeypatch):
    import engagerl.sessionlog as sessionlog

    monkeypatch.setattr(sessionlog, "INDEX_EVERY", 4)
    path = tmp_path / "s.csv"
    with SessionLog(path) as log:
        for t in range(23):
            log.append({"step": t, "prev_action": 1, "prev_param": float(t), "reward": 0.0})
        view = log.view()
        log.append({"step": 23, "prev_action": 1, "prev_param": 23.0, "reward": 0.0})
    assert view.rows == 23  # what it was when taken
    every = read_session_log(path)
    for start, stop in [(0, 23), (5, 9), (8, 12), (21, 30), (3, 3)]:
        assert view.read(start, stop) == every[start:min(stop, 23)], (start, stop)
    assert [r["step"] for r in view.rows_back(10, block=3)] == [str(t) for t in range(9, -1, -1)]
    with SessionLog(path) as log:
        assert log.rows == 24
        log.truncate(13)  # and the chain goes on from there
        log.append({"step": 13, "prev_action": 2, "prev_param": 1.0, "reward": 0.0})
    with SessionLog(path) as log:
        assert log.rows == 14


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_a_pool_holds_few_descriptors_and_the_chain_goes_on_across_a_reopen(tmp_path):
    """40 logs in a pool of 3: never more than 3 descriptors, each log appended to in turn
    (so closed and opened again between its appends), every append durable, and every log
    equal, chain included, to one written with its descriptor held open throughout."""
    pool = LogPool(3)
    before = _open_fds()
    logs = [SessionLog(tmp_path / f"pooled{i}.csv", chain_seed=f"s{i}", pool=pool)
            for i in range(40)]
    assert len(pool) == 3 and _open_fds() <= before + 3
    plain = [SessionLog(tmp_path / f"plain{i}.csv", chain_seed=f"s{i}") for i in range(40)]
    rec = {"step": 0, "time": 1.0, "prev_action": 1, "prev_param": 2.5, "reward": 0.0}
    for k in range(4):
        for i, (a, b) in enumerate(zip(logs, plain, strict=True)):
            r = {**rec, "step": k, "reward": 0.1 * i - 0.05 * k}
            assert a.append(r) == b.append(r) == k
            assert len(pool) <= 3 and _open_fds() <= before + 3 + 40
            assert (tmp_path / f"pooled{i}.csv").read_bytes() == \
                (tmp_path / f"plain{i}.csv").read_bytes()  # on disk on return
    for a, b in zip(logs, plain, strict=True):
        assert a.digest == b.digest and a.rows == b.rows == 4
        a.truncate(2)
        r = {**rec, "step": 9, "reward": 0.5}
        b.truncate(2)
        a.append(r)
        b.append(r)
        a.close()
        b.close()
    assert len(pool) == 0 and _open_fds() == before
    for i in range(40):
        assert (tmp_path / f"pooled{i}.csv").read_bytes() == \
            (tmp_path / f"plain{i}.csv").read_bytes()
        again = SessionLog(tmp_path / f"pooled{i}.csv", chain_seed=f"s{i}")  # chain checked
        assert again.rows == 3
        again.close()
    with pytest.raises(UsageError, match="closed"):
        logs[0].append(rec)


def test_a_pooled_log_changed_while_closed_is_refused(tmp_path):
    """A log whose file another program appended to (or replaced) while its descriptor was
    closed is refused at its next append, in one line naming the file; nothing is written."""
    pool = LogPool(1)
    a = SessionLog(tmp_path / "a.csv", pool=pool)
    b = SessionLog(tmp_path / "b.csv", pool=pool)  # closes a's descriptor
    rec = {"step": 0, "prev_action": 1, "prev_param": 2.5, "reward": 0.0}
    with open(tmp_path / "a.csv", "a") as fh:
        fh.write("0,,1,2.5,0.0,,,,,,,,,,,,,,\n")
    size = (tmp_path / "a.csv").stat().st_size
    with pytest.raises(UsageError, match="a.csv: the log was replaced or changed") as exc:
        a.append(rec)
    assert "\n" not in str(exc.value)
    assert (tmp_path / "a.csv").stat().st_size == size and a.rows == 0
    assert b.append(rec) == 0 and len(pool) == 1
    a.close()
    b.close()
