"""Throughput of parameter sweeps: local workers, a local Dask cluster, a 10^6-sample search.

Usage::

    python benchmarks/bench_sweep.py                 # ~2-4 minutes on 2 cores
    python benchmarks/bench_sweep.py --samples 40000 # a bigger workload per measurement
    python benchmarks/bench_sweep.py --full          # also run all 10^6 samples of meta-random

Each measurement runs the shipped ``meta-random`` sweep (the original's ranges, one run of
5 x 1000 steps per sample) restricted to its first ``--samples`` settings, into a fresh
temporary directory, and times the whole call (starting the workers, loading the compiled
kernel, writing the Parquet chunks). Agent-steps per second = settings x 5000 / wall time.
Scaling efficiency with n workers = rate(n) / (n x rate(1)). Without ``--full`` the time of
the 10^6-sample search is an extrapolation from the best measured rate, labelled as such.
The 1-minute load average is printed, and for local workers the CPU share (their CPU time
over wall time x workers): other processes on the machine lower every number.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from engagerl.sweep import SweepSpec
    from engagerl.sweep.executors import Executor


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:  # pragma: no cover
        return "n/a"


def _warm() -> None:
    """Import the engine and load the compiled kernel in a worker."""
    from engagerl.engine import warm_up

    warm_up("meta")


def measure(spec: SweepSpec, executor: Executor, chunk_size: int | None = None
            ) -> dict[str, float]:
    from engagerl.sweep import run_sweep

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as d:
        cpu0 = _cpu_seconds()
        t0 = time.perf_counter()
        report = run_sweep(spec, Path(d) / "out", executor=executor, chunk_size=chunk_size,
                           progress=False)
        wall = time.perf_counter() - t0
        cpu = _cpu_seconds() - cpu0
    workers = getattr(executor, "workers", 1)
    return {"settings": report.new_settings, "steps": report.agent_steps, "wall": wall,
            "rate": report.agent_steps / wall, "engine": report.engine_seconds,
            "cpu_share": cpu / (wall * workers)}


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the local worker pools).

    CPU time / (wall time x workers) near 100 % means the workers had their cores to
    themselves; much less means other processes shared the machine.
    """
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20000,
                    help="settings per measurement (default 20000 = 1e8 agent-steps)")
    ap.add_argument("--full", action="store_true",
                    help="also time the full 10^6-sample meta random search (2 workers)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask measurements")
    ap.add_argument("--chunk-size", type=int, default=None,
                    help="settings per chunk (default: the sweep default, 2000)")
    args = ap.parse_args(argv)

    import numba

    from engagerl.engine import warm_up
    from engagerl.sweep.executors import DaskExecutor, InProcessExecutor, LocalExecutor
    from engagerl.sweep.spec import load_spec, with_overrides

    warm_up("meta")  # compile or load every kernel before timing anything
    base = load_spec("meta-random")
    spec = with_overrides(base, samples=args.samples)
    cores = os.cpu_count() or 1
    print(f"# sweep benchmark: meta-random, first {args.samples} samples x 1 run x "
          f"{spec.steps} steps ({spec.agent_steps:.3g} agent-steps per measurement); "
          f"{cores} cores; numba {numba.__version__} ({numba.threading_layer()} threads); "
          f"load average at start {_load()}", flush=True)

    rows: list[tuple[str, dict[str, float]]] = []
    rows.append(("local, 1 worker (in-process)", measure(spec, InProcessExecutor(),
                                                         args.chunk_size)))
    print(f"  done: {rows[-1][0]}", file=sys.stderr, flush=True)
    for n in range(2, cores + 1):
        rows.append((f"local, {n} worker processes", measure(spec, LocalExecutor(n),
                                                             args.chunk_size)))
        print(f"  done: {rows[-1][0]}", file=sys.stderr, flush=True)

    dask_rows: list[tuple[str, dict[str, float]]] = []
    if not args.no_dask:
        from distributed import LocalCluster

        for n in range(1, cores + 1):
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address=None, silence_logs=50) as c:
                ex = DaskExecutor(c.scheduler_address, min_workers=n)
                # warm the workers (import, kernel cache) so that startup is not timed
                ex.client.run(_warm)
                dask_rows.append((f"Dask LocalCluster, {n} worker(s)",
                                  measure(spec, ex, args.chunk_size)))
            print(f"  done: {dask_rows[-1][0]}", file=sys.stderr, flush=True)

    print()
    print(f"| {'executor':34s} | {'wall s':>7s} | {'agent-steps/s':>13s} | "
          f"{'efficiency':>10s} | {'CPU share':>9s} |")
    print(f"|{'-' * 36}|{'-' * 9}|{'-' * 15}|{'-' * 12}|{'-' * 11}|")
    for group in (rows, dask_rows):
        if not group:
            continue
        r1 = group[0][1]["rate"]
        for k, (label, m) in enumerate(group):
            eff = m["rate"] / ((k + 1) * r1)
            share = f"{m['cpu_share']:9.0%}" if group is rows else f"{'n/a':>9s}"
            print(f"| {label:34s} | {m['wall']:7.1f} | {m['rate']:13.3g} | {eff:10.0%} | "
                  f"{share} |")
    best = max(m["rate"] for _, m in rows + dask_rows)
    full_steps = base.agent_steps
    print()
    print(f"10^6-sample meta random search ({full_steps:.3g} agent-steps): "
          f"extrapolated from the best measured rate ({best:.3g} steps/s): "
          f"{full_steps / best / 60:.1f} min (EXTRAPOLATION, not measured)")
    if args.full:
        m = measure(base, LocalExecutor(cores), args.chunk_size)
        print(f"10^6-sample meta random search, MEASURED with {cores} local workers: "
              f"{m['wall'] / 60:.1f} min ({m['rate']:.3g} agent-steps/s, CPU share "
              f"{m['cpu_share']:.0%})")
    print(f"load average at end {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
