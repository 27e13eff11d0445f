"""Faults of engagerl serve, for real: the server process killed with SIGKILL under load and
started again on its state directory; learn on a file system that is really full (a 1 MiB
tmpfs, mounted as root)."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("uvicorn", reason="needs the 'serve' extra")

from _fs import Tmpfs, fill  # noqa: E402
from engagerl.agent import OnlineAgent  # noqa: E402

STARTUP_S = 240  # a first start compiles the kernel (about 30 s on a quiet machine)


class Server:
    """A real `engagerl serve` process on a free port."""

    def __init__(self, state_dir: Path, *args: str, host: str | None = None,
                 preexec_fn=None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "engagerl.cli", "serve", "--state-dir", str(state_dir),
             "--port", "0", *(("--host", host) if host else ()), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=preexec_fn)
        assert self.proc.stdout is not None
        line = ""
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if "listening on" in line or not line:
                break
        if "listening on" not in line:
            self.kill()
            raise AssertionError(f"server did not start: {line!r}")
        self.url = line.split("listening on ")[1].split()[0].rstrip("/")
        self.port = int(self.url.rsplit(":", 1)[1])

    def call(self, method: str, path: str, body: dict | None = None, timeout: float = 10.0,
             token: str | None = None):
        data = None if body is None else json.dumps(body).encode()
        headers = {"Content-Type": "application/json"}
        if token is not None:
            headers["Authorization"] = f"Bearer {token}"
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read())

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(30)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return rc


def reward_of(session: int, step: int) -> float:
    """The reward of step `step` (1-based) of session `session`: the same on every try."""
    return float(np.random.default_rng([session, step]).normal(0.0, 0.7))


SESSIONS = [("meta", "tcds-best", 1), ("hybrid", "tcds-best", 2), ("fixed", "default", 3),
            ("kalman-ql", "default", 4)]


def reference(i: int, steps: int) -> list[dict]:
    model, preset, seed = SESSIONS[i]
    agent = OnlineAgent(model, preset=preset, seed=seed)
    d = agent.act()
    out = [{"action": d.action, "param": d.param}]
    for k in range(1, steps + 1):
        d = agent.learn(reward_of(i, k))
        out.append({"action": d.action, "param": d.param})
    return out


def test_kill_9_under_load_loses_no_acknowledged_step(tmp_path):
    state = tmp_path / "state"
    srv = Server(state, "--snapshot-every", "25")
    acked: list[dict[int, dict]] = [{} for _ in SESSIONS]
    try:
        ids = []
        for model, preset, seed in SESSIONS:
            status, out = srv.call("POST", "/sessions",
                                   {"model": model, "preset": preset, "seed": seed})
            assert status == 201
            ids.append(out["id"])
        stop = threading.Event()

        def drive(i: int) -> None:
            step = 0
            while not stop.is_set():
                try:
                    status, out = srv.call("POST", f"/sessions/{ids[i]}/learn",
                                           {"reward": reward_of(i, step + 1), "step": step})
                except (OSError, ValueError):
                    return  # the server is gone
                assert status == 200, out
                step = out["step"]
                acked[i][step] = out["decision"]

        threads = [threading.Thread(target=drive, args=(i,)) for i in range(len(SESSIONS))]
        for t in threads:
            t.start()
        time.sleep(2.0)
        srv.proc.send_signal(signal.SIGKILL)  # in the middle of the requests
        srv.proc.wait(10)
        stop.set()
        for t in threads:
            t.join(20)
    finally:
        srv.kill()
    assert all(len(a) > 20 for a in acked), [len(a) for a in acked]

    srv = Server(state)
    try:
        for i, sid in enumerate(ids):
            status, st = srv.call("GET", f"/sessions/{sid}")
            n_acked = max(acked[i])
            # every acknowledged step survived; at most the one in flight was also logged
            assert n_acked <= st["step"] <= n_acked + 1
            status, tr = srv.call("GET", f"/sessions/{sid}/trials")
            logged = {t["step"]: {"action": t["action"], "param": t["param"]}
                      for t in tr["trials"]}
            for k, dec in acked[i].items():
                assert logged[k] == dec
            # the session continues exactly where the uninterrupted one would be
            step = st["step"]
            got = [logged[k] for k in range(step + 1)]
            for k in range(step + 1, step + 16):
                status, out = srv.call("POST", f"/sessions/{sid}/learn",
                                       {"reward": reward_of(i, k), "step": k - 1})
                assert status == 200, out
                got.append(out["decision"])
            assert got == reference(i, step + 15)
            log = state / "sessions" / sid / "log.csv"
            assert log.read_bytes().endswith(b"\n")
        assert srv.stop() in (0, 143)
    finally:
        if srv.proc.poll() is None:
            srv.kill()
    leftovers = [p for p in state.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []


# -- a full disk ------------------------------------------------------------------------------
@pytest.fixture
def small_fs(tmp_path):
    with Tmpfs(tmp_path / "small", "1m") as mnt:
        yield mnt


def test_full_disk_is_507_and_corrupts_nothing(small_fs):
    with warnings.catch_warnings():  # newer Starlette suggests httpx2; httpx works on all
        warnings.filterwarnings("ignore", message="Using `httpx`")
        from starlette.testclient import TestClient

    from engagerl.serve.app import create_app
    from engagerl.serve.sessions import SessionStore

    state = small_fs / "state"

    def open_api():
        store = SessionStore(state, snapshot_every=3).open()
        client = TestClient(create_app(store))
        client.__enter__()
        return store, client

    store, api = open_api()
    sid = api.post("/sessions", json={"model": "meta", "preset": "tcds-best",
                                      "seed": 1}).json()["id"]
    got = [api.get(f"/sessions/{sid}").json()["decision"]]
    step = 0

    def learn():
        nonlocal step
        r = api.post(f"/sessions/{sid}/learn", json={"reward": reward_of(0, step + 1)})
        if r.status_code == 200:
            step += 1
            got.append(r.json()["decision"])
        return r

    for _ in range(5):
        assert learn().status_code == 200
    filler = fill(small_fs)
    before = None
    for _ in range(500):  # the log's last page may still take a few lines
        before = api.get(f"/sessions/{sid}").json()
        r = learn()
        if r.status_code != 200:
            break
    assert r.status_code == 507, r.text
    msg = r.json()["error"]
    assert "no space left" in msg and "not learned" in msg and "\n" not in msg
    assert api.get(f"/sessions/{sid}").json() == before  # untouched
    for _ in range(3):  # still refused, still untouched
        assert learn().status_code == 507
    assert api.get(f"/sessions/{sid}").json() == before
    r = api.post("/sessions", json={"model": "fixed", "seed": 2})
    assert r.status_code == 507 and "not created" in r.json()["error"]
    assert [s["id"] for s in api.get("/sessions").json()["sessions"]] == [sid]
    assert api.post(f"/sessions/{sid}/checkpoint").status_code == 507
    session_dir = state / "sessions" / sid
    log = session_dir / "log.csv"
    assert log.read_bytes().endswith(b"\n")
    assert len(log.read_text().splitlines()) == step + 2  # header, row 0, one per step

    filler.unlink()  # space again: the same session goes on as if nothing had happened
    for _ in range(10):
        assert learn().status_code == 200
    api.__exit__(None, None, None)
    store.close()
    assert [p for p in state.rglob("*") if p.name.endswith(".tmp")] == []
    assert not any(p.name.startswith(".new-") for p in (state / "sessions").iterdir())
    store, api = open_api()  # and after a restart
    try:
        for _ in range(5):
            assert learn().status_code == 200
    finally:
        api.__exit__(None, None, None)
        store.close()
    assert got == reference(0, step)
