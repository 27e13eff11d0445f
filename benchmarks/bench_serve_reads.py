"""Reads of a big session against the real server: /trials, the restart, and the learns of
the same and of another session while the reads run (issue 26, item 5).

    python benchmarks/bench_serve_reads.py [--steps 200000] [--dir DIR] [--requests 10]

Writes a session of ``--steps`` head-pose trials (24 yaw samples each) through the real
``SessionStore`` (fsync skipped while writing it, to build it quickly; the file is the one a
server writes), then prints, as one table:

* ``restart``: a new process opening the state directory (imports excluded): its time and
  peak resident memory (VmHWM), and that of the imports alone;
* ``trials``: ``GET /sessions/{id}/trials?since=S&limit=5000`` from the middle of the log and
  with no query (the default page), on a running ``engagerl serve``: time per request and the
  server's peak memory;
* ``learn``: while those requests run back to back, a learn every 20 ms of the big session and
  of a second one: their median and largest latency.

Run it with ``PYTHONPATH`` set to another checkout's ``src`` to measure that code.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

OPEN = r"""
import json, resource, sys, time
from engagerl.serve.sessions import SessionStore
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024
t = time.perf_counter()
base = hwm()
store = SessionStore(sys.argv[1]).open()
print(json.dumps({"s": time.perf_counter() - t, "hwm": hwm(), "base": base}))
"""


def build(state: Path, steps: int) -> str:
    import numpy as np

    import engagerl.sessionlog as sessionlog
    from engagerl.serve.sessions import SessionStore, resolve_config

    real = sessionlog._sync
    sessionlog._sync = lambda fd: None
    rng = np.random.default_rng(1)
    try:
        with SessionStore(state) as store:
            cfg = resolve_config(model="meta", preset="tcds-best", params=None,
                                 experiment=None, seed=1, n_actions=None, sampling=None,
                                 cacla=False, sigma_trend=None, headpose=None)
            s = store.create(cfg)
            yaws = rng.normal(0.0, 3.0, (steps, 24)).round(6).tolist()
            with s.lock:
                for y in yaws:
                    s.learn(yaws=y, target_yaw=1.0)
            return s.id
    finally:
        sessionlog._sync = real


def hwm_of(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024
    return float("nan")


def call(url: str, method: str = "GET", body: dict | None = None) -> tuple[float, dict]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    t = time.perf_counter()
    with urllib.request.urlopen(req, timeout=120) as r:
        out = json.loads(r.read())
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--dir", default=None)
    ap.add_argument("--requests", type=int, default=10)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir or ".") as tmp:
        state = Path(tmp) / "state"
        t = time.perf_counter()
        sid = build(state, args.steps)
        log = state / "sessions" / sid / "log.csv"
        print(f"built {args.steps} steps in {time.perf_counter() - t:.1f} s: log "
              f"{log.stat().st_size / 1e6:.1f} MB", flush=True)
        opened = json.loads(subprocess.run([sys.executable, "-c", OPEN, str(state)],
                                           capture_output=True, text=True, check=True).stdout)
        proc = subprocess.Popen([sys.executable, "-m", "engagerl.cli", "serve", "--state-dir",
                                 str(state), "--port", "0"], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            url = line.split("listening on ")[1].split()[0].rstrip("/")
            other = call(url + "/sessions", "POST", {"model": "meta", "seed": 2})[1]["id"]
            idle = hwm_of(proc.pid)
            lat: dict[str, list[float]] = {sid: [], other: []}
            stop = threading.Event()

            def learner(s: str) -> None:
                while not stop.is_set():
                    lat[s].append(call(f"{url}/sessions/{s}/learn", "POST",
                                       {"reward": 0.1})[0])
                    time.sleep(0.02)

            threads = [threading.Thread(target=learner, args=(s,)) for s in lat]
            for th in threads:
                th.start()
            times: dict[str, list[float]] = {"middle": [], "default": []}
            for _ in range(args.requests):
                times["middle"].append(call(
                    f"{url}/sessions/{sid}/trials?since={args.steps // 2}&limit=5000")[0])
                times["default"].append(call(f"{url}/sessions/{sid}/trials")[0])
            stop.set()
            for th in threads:
                th.join()
            peak = hwm_of(proc.pid)
        finally:
            proc.terminate()
            proc.wait(60)
    print(f"restart (open the store): {opened['s']:.2f} s, peak {opened['hwm']:.0f} MB "
          f"(imports alone {opened['base']:.0f} MB)")
    for k, v in times.items():
        print(f"trials {k}: median {statistics.median(v) * 1e3:.0f} ms, max "
              f"{max(v) * 1e3:.0f} ms")
    print(f"server memory: {idle:.0f} MB idle, {peak:.0f} MB peak during the reads")
    for name, s in (("big session", sid), ("other session", other)):
        v = lat[s]
        print(f"learn of the {name} during the reads: {len(v)} learns, median "
              f"{statistics.median(v) * 1e3:.1f} ms, max {max(v) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
