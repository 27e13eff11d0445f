"""Load on ``engagerl serve``: many sessions acting and learning at a fixed rate, on loopback.

    python benchmarks/bench_serve.py [--sessions 100] [--rate 10] [--seconds 60]
                                     [--kill-at SECONDS] [--state-dir DIR] [--no-progress]

Starts a real server (``engagerl serve --port 0``) on a fresh state directory, creates the
sessions (model ``meta``, preset ``tcds-best``, seed = session number), and runs one client
task per session: every 1/rate seconds (each session with its own phase) a ``learn`` with a
reward, sending the step it expects. The latency of a learn is from its first byte sent to
its last byte received, so it includes the server's durable write (the log line fsynced).
Each session keeps one keep-alive connection, as a robot's client would; the client is a
minimal HTTP/1.1 writer/reader on asyncio streams, so its own cost on the shared cores stays
small beside the server's.

``--kill-at S`` kills the server with SIGKILL S seconds into the run and starts it again on the
same state directory; clients reconnect and go on from the step the server reports.

At the end the server is stopped and started again, and every session's step and logged
decisions are compared with what the clients were told: a step acknowledged but missing
after the restart counts as lost, a logged decision that differs from the acknowledged one
as mismatched. Printed as a table; the goal of the issue: p99 < 10 ms, 0 errors, 0 lost.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STARTUP_S = 240.0


class ServerProcess:
    def __init__(self, state_dir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "engagerl.cli", "serve", "--state-dir", str(state_dir),
             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + STARTUP_S
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if "listening on" in line or not line:
                break
        if "listening on" not in line:
            self.proc.kill()
            raise SystemExit(f"the server did not start: {line.strip()!r}")
        url = line.split("listening on ")[1].split()[0].rstrip("/")
        host, port = url.split("://")[1].rsplit(":", 1)
        self.host, self.port = host, int(port)

    def cpu_seconds(self) -> float:
        with open(f"/proc/{self.proc.pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(60)


class Connection:
    """One keep-alive HTTP/1.1 connection; :meth:`call` sends a request, reads the answer."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def call(self, method: str, path: str, body: dict | None = None
                   ) -> tuple[int, dict]:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        assert self.reader is not None
        data = b"" if body is None else json.dumps(body).encode()
        head = (f"{method} {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n\r\n")
        self.writer.write(head.encode() + data)
        status_line = await self.reader.readline()
        if not status_line:
            raise ConnectionError("the server closed the connection")
        length = 0
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b""):
                break
            name, _, value = line.decode("latin-1").partition(":")
            if name.lower() == "content-length":
                length = int(value)
        payload = await self.reader.readexactly(length)
        return int(status_line.split()[1]), json.loads(payload)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


@dataclass
class Tally:
    latencies: list[float] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    late: int = 0
    acked: list[dict[int, dict]] = field(default_factory=list)
    generation: int = 0
    """incremented at each restart of the server"""
    downtime: float = 0.0

    def error(self, what: str) -> None:
        self.errors[what] = self.errors.get(what, 0) + 1


async def drive(i: int, sid: str, server: list[ServerProcess], tally: Tally, t_end: float,
                rate: float, down: asyncio.Event) -> None:
    conn = Connection(server[0].host, server[0].port)
    generation = tally.generation
    rng = np.random.default_rng([7, i])
    step = 0
    period = 1.0 / rate
    due = time.perf_counter() + random.Random(i).random() * period  # its own phase
    while True:
        now = time.perf_counter()
        if due > t_end:
            break
        if due > now:
            await asyncio.sleep(due - now)
        elif now - due > period:
            tally.late += 1
            due = now
        due += period
        if down.is_set():
            continue
        body = {"reward": float(rng.normal(0.0, 0.6)), "step": step}
        t0 = time.perf_counter()
        try:
            status, out = await conn.call("POST", f"/sessions/{sid}/learn", body)
        except (OSError, ConnectionError, asyncio.IncompleteReadError, ValueError):
            conn.close()
            if down.is_set() or generation != tally.generation:
                # the server was killed on purpose: resume from the step it reports
                while down.is_set():
                    await asyncio.sleep(0.05)
                conn = Connection(server[0].host, server[0].port)
                generation = tally.generation
                _, st = await conn.call("GET", f"/sessions/{sid}")
                step = st["step"]
                continue
            tally.error("connection")
            continue
        tally.latencies.append(time.perf_counter() - t0)
        if status == 200:
            step = out["step"]
            tally.acked[i][step] = out["decision"]
        else:
            tally.error(f"HTTP {status}")
    conn.close()


async def run_load(server: list[ServerProcess], ids: list[str], rate: float, seconds: float,
                   kill_at: float | None, state_dir: Path, progress: bool, tally: Tally
                   ) -> float:
    t_start = time.perf_counter()
    t_end = t_start + seconds
    down = asyncio.Event()
    tasks = [asyncio.create_task(drive(i, sid, server, tally, t_end, rate, down))
             for i, sid in enumerate(ids)]
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=int(seconds), unit="s", desc="load", leave=False)
        except ImportError:
            bar = None
    killed = False
    while not all(t.done() for t in tasks):
        await asyncio.sleep(0.25)
        elapsed = time.perf_counter() - t_start
        if bar is not None:
            bar.n = min(int(elapsed), int(seconds))
            bar.refresh()
        if kill_at is not None and not killed and elapsed >= kill_at:
            killed = True
            down.set()
            t_kill = time.perf_counter()
            server[0].kill()
            server[0] = await asyncio.to_thread(ServerProcess, state_dir)
            tally.downtime = time.perf_counter() - t_kill
            tally.generation += 1
            down.clear()
    if bar is not None:
        bar.close()
    for t in tasks:
        t.result()
    return time.perf_counter() - t_start


async def create_sessions(server: ServerProcess, n: int) -> list[str]:
    conn = Connection(server.host, server.port)
    ids = []
    for i in range(n):
        status, out = await conn.call("POST", "/sessions", {"model": "meta",
                                                            "preset": "tcds-best", "seed": i})
        if status != 201:
            raise SystemExit(f"creating a session failed: {out}")
        ids.append(out["id"])
    conn.close()
    return ids


async def verify(server: ServerProcess, ids: list[str], tally: Tally) -> tuple[int, int, int]:
    """(acknowledged steps, lost, mismatched) against the restarted server."""
    conn = Connection(server.host, server.port)
    acked = lost = mismatched = 0
    for i, sid in enumerate(ids):
        _, st = await conn.call("GET", f"/sessions/{sid}")
        _, tr = await conn.call("GET", f"/sessions/{sid}/trials")
        logged = {t["step"]: {"action": t["action"], "param": t["param"]}
                  for t in tr["trials"]}
        for k, decision in tally.acked[i].items():
            acked += 1
            if k > st["step"] or k not in logged:
                lost += 1
            elif logged[k] != decision:
                mismatched += 1
    conn.close()
    return acked, lost, mismatched


def fsync_baseline(directory: Path, n: int = 200) -> tuple[float, float]:
    """p50, p99 (ms) of appending one log-sized line and fdatasync-ing it, alone: the disk's
    share of a learn's latency, measured on the state directory's file system."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / ".fsync-probe"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    line = b"x" * 160 + b"\n"
    times = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            os.write(fd, line)
            os.fdatasync(fd)
            times.append(time.perf_counter() - t0)
    finally:
        os.close(fd)
        path.unlink()
    p50, p99 = np.percentile(np.asarray(times) * 1e3, [50, 99])
    return float(p50), float(p99)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=100)
    ap.add_argument("--rate", type=float, default=10.0, help="learn calls per second and session")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--kill-at", type=float, default=None, metavar="S",
                    help="SIGKILL the server S seconds into the run and start it again")
    ap.add_argument("--state-dir", default=None,
                    help="state directory (default: a fresh temporary one, removed after)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    if args.sessions < 1 or args.rate <= 0 or args.seconds <= 0:
        ap.error("--sessions, --rate and --seconds must be positive")
    tmp = None
    if args.state_dir is None:
        tmp = tempfile.mkdtemp(prefix="bench-serve-")
        state_dir = Path(tmp) / "state"
    else:
        state_dir = Path(args.state_dir)
    load_before = os.getloadavg()[0]
    disk = fsync_baseline(state_dir.parent)
    server = [ServerProcess(state_dir)]
    try:
        ids = asyncio.run(create_sessions(server[0], args.sessions))
        tally = Tally(acked=[{} for _ in ids])
        cpu0 = server[0].cpu_seconds()
        wall = asyncio.run(run_load(server, ids, args.rate, args.seconds, args.kill_at,
                                    state_dir, not args.no_progress, tally))
        cpu = server[0].cpu_seconds() - (cpu0 if args.kill_at is None else 0.0)
        load_after = os.getloadavg()[0]
        server[0].stop()
        server[0] = ServerProcess(state_dir)
        acked, lost, mismatched = asyncio.run(verify(server[0], ids, tally))
        server[0].stop()
    finally:
        if server[0].proc.poll() is None:
            server[0].kill()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    lat = np.asarray(tally.latencies) * 1e3
    errors = sum(tally.errors.values())
    q = np.percentile(lat, [50, 90, 99, 99.9]) if lat.size else [float("nan")] * 4
    rows = [
        ("sessions", f"{args.sessions}"),
        ("rate per session", f"{args.rate:g} Hz"),
        ("duration", f"{wall:.1f} s"),
        ("learn requests", f"{lat.size} ({lat.size / wall:.0f}/s)"),
        ("latency p50", f"{q[0]:.2f} ms"),
        ("latency p90", f"{q[1]:.2f} ms"),
        ("latency p99", f"{q[2]:.2f} ms"),
        ("latency p99.9", f"{q[3]:.2f} ms"),
        ("latency max", f"{lat.max():.2f} ms" if lat.size else "-"),
        ("machine load (1-min average)", f"{load_before:.1f} before, {load_after:.1f} at the end"
         f" ({os.cpu_count()} cores, shared)"),
        ("disk alone: append + fdatasync", f"p50 {disk[0]:.2f} ms, p99 {disk[1]:.2f} ms"),
        ("errors", f"{errors}" + (f" ({tally.errors})" if errors else "")),
        ("late starts", f"{tally.late}"),
        ("server killed (SIGKILL)", "no" if args.kill_at is None else
         f"at {args.kill_at:g} s, listening again {tally.downtime:.1f} s later"),
        ("acknowledged steps", f"{acked}"),
        ("lost after restart", f"{lost}"),
        ("mismatched decisions", f"{mismatched}"),
        ("server CPU", f"{cpu:.1f} s ({100 * cpu / wall:.0f} % of one core)"
         + (" since the restart" if args.kill_at is not None else "")),
    ]
    w = max(len(k) for k, _ in rows)
    print(f"engagerl serve under load (loopback, {os.cpu_count()} cores)")
    print(f"| {'measure'.ljust(w)} | value |")
    print(f"|{'-' * (w + 2)}|-------|")
    for k, v in rows:
        print(f"| {k.ljust(w)} | {v} |")
    return 0 if errors == 0 and lost == 0 and mismatched == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
