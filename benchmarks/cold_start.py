"""Cold start: what a command compiles on a fresh install, and for how long (prints a table).

Runs each command in a fresh process with an empty Numba cache (a temporary NUMBA_CACHE_DIR),
as on a first run after ``pip install``, and reports its wall time, its CPU time, and each
kernel it compiled with the time spent compiling it (Numba's compile events; a kernel that
inlines others is timed whole, its callees inside it) and the part of it spent in LLVM.

    python benchmarks/cold_start.py                      # the two commands of the issue
    python benchmarks/cold_start.py -- run --model meta --runs 10
    python benchmarks/cold_start.py --warm -- reproduce --out /tmp/r   # with the cache kept
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

# Runs inside the measured process: records every top-level compile and the LLVM time in it.
_PROBE = r"""
import json, sys, time
import numba.core.event as ev

records, stack, llvm = [], [], [0.0]


class Compiles(ev.Listener):
    def on_start(self, event):
        d = event.data["dispatcher"]
        name = f"{d.py_func.__module__ or 'generated'}.{d.py_func.__qualname__}"
        stack.append((name, time.perf_counter(), llvm[0]))

    def on_end(self, event):
        name, t0, l0 = stack.pop()
        if not stack:  # a top-level compile: its callees' time is inside it
            records.append((name, time.perf_counter() - t0, llvm[0] - l0))


class Llvm(ev.Listener):
    def on_start(self, event):
        self.t0 = time.perf_counter()

    def on_end(self, event):
        llvm[0] += time.perf_counter() - self.t0


ev.register("numba:compile", Compiles())
ev.register("numba:llvm_lock", Llvm())
from engagerl.cli import main
try:
    code = main(sys.argv[2:])
finally:
    with open(sys.argv[1], "w") as f:
        json.dump(records, f)
sys.exit(code)
"""

DEFAULT = (("run", "--model", "meta", "--runs", "10"),
           ("reproduce", "--out", "{tmp}/reproduction"))


def measure(cmd: list[str], warm_dir: str | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cache = warm_dir or os.path.join(tmp, "numba-cache")
        rec = os.path.join(tmp, "compiles.json")
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        args = [a.replace("{tmp}", tmp) for a in cmd]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _PROBE, rec, *args], env=env,
                             stdin=subprocess.DEVNULL, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        with open(rec) as f:
            compiles = json.load(f)
    return {"cmd": " ".join(cmd), "rc": out.returncode, "wall": wall,
            "cpu": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "compiles": compiles, "stderr": out.stderr}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--warm", action="store_true",
                    help="keep one cache across the commands (the second run of each is warm)")
    ap.add_argument("command", nargs="*", help="an engagerl command line (after --)")
    a = ap.parse_args()
    cmds = [a.command] if a.command else [list(c) for c in DEFAULT]
    warm = tempfile.mkdtemp(prefix="numba-warm-") if a.warm else None
    print(f"host: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"{'one shared' if warm else 'an empty'} Numba cache per command")
    for cmd in cmds:
        r = measure(cmd, warm)
        print(f"\n$ engagerl {r['cmd']}\n  exit {r['rc']}, {r['wall']:.1f} s wall, "
              f"{r['cpu']:.1f} s CPU")
        if r["rc"] != 0:
            print("  " + r["stderr"].strip().replace("\n", "\n  "))
        notices = [ln for ln in r["stderr"].splitlines() if "compil" in ln]
        for ln in notices:
            print(f"  stderr: {ln}")
        total = sum(t for _, t, _ in r["compiles"])
        print(f"  {'kernel compiled':<58} {'s':>7} {'LLVM s':>7}")
        for name, t, llvm in sorted(r["compiles"], key=lambda x: -x[1]):
            print(f"  {name:<58} {t:7.1f} {llvm:7.1f}")
        print(f"  {'all compiles':<58} {total:7.1f}")


if __name__ == "__main__":
    main()
