"""Wall time of ``engagerl reproduce`` (full and ``--quick``), each in a fresh process.

    python benchmarks/bench_reproduce.py [--repeat 2] [--out /tmp/bench_reproduce]

The first run of a fresh checkout also compiles the Numba kernel (cached on disk afterwards);
the table shows every run, so the first line of each mode includes that cost when the cache was
cold. The target (issue 3): the full reproduction under 60 s on a 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "engagerl.cli", *args], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=2, help="runs per mode (default 2)")
    p.add_argument("--out", default=None, help="scratch directory (default: a temporary one)")
    a = p.parse_args()
    root = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_reproduce_"))
    rows = []
    for mode, extra in (("quick", ["--quick"]), ("full", [])):
        for i in range(a.repeat):
            out = root / f"{mode}{i}"
            shutil.rmtree(out, ignore_errors=True)
            secs = run_once(["reproduce", "--out", str(out), "--no-progress", *extra])
            rows.append((mode, i + 1, secs))
    print(f"engagerl reproduce, {os.cpu_count()} CPUs")
    print(f"{'mode':<6} {'run':>3} {'seconds':>8}")
    for mode, i, secs in rows:
        print(f"{mode:<6} {i:>3} {secs:>8.1f}")
    if not a.out:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
