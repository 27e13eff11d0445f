"""Kernel throughput and memory: prints tables (run: python benchmarks/bench_kernel.py).

1. agent-steps/s of every model at R = 1, 1000, 100000 (engagerl bench), and the online
   agent's time per robot step; the baselines (docs/baselines.md) against their target of
   10^7 agent-steps/s on 2 threads;
2. peak memory of a batch against the number of steps (each case in a fresh process):
   without a trace it must not grow with T.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = """
import json, resource, sys
from engagerl.engine import simulate
from engagerl.models import preset_params
from engagerl.task import TaskConfig
R, T = int(sys.argv[1]), int(sys.argv[2])
simulate("meta", {}, runs=2, task=TaskConfig(blocks=1, block_length=10))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
simulate("meta", preset_params("meta", "tcds-best"), runs=R,
         task=TaskConfig(blocks=max(1, T // 1000), block_length=min(T, 1000)))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"R": R, "T": T, "extra_mib": (peak - base) / 1024}))
"""


CPU_CHILD = """
import json, sys, time
from engagerl.engine import simulate
from engagerl.models import best_preset, preset_params
from engagerl.task import TaskConfig
model, R = sys.argv[1], int(sys.argv[2])
task = TaskConfig(block_length=1000, blocks=5)
p = preset_params(model, best_preset(model))
simulate(model, p, runs=2, task=task)
best = 0.0
for _ in range(3):
    c0 = time.process_time()
    simulate(model, p, runs=R, task=task, seed=1)
    best = max(best, R * task.steps / (time.process_time() - c0))
print(json.dumps({"model": model, "per_cpu_second": best}))
"""


def cpu_table(models: list[str], R: int) -> str:
    """Agent-steps per CPU-second on one thread (fresh process per model, best of 3): steadier
    than wall-clock rates when other processes share the machine."""
    import os

    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    lines = [f"{'model':<20}{'agent-steps per CPU-second (1 thread)':>40}", "-" * 60]
    for m in models:
        out = subprocess.run([sys.executable, "-c", CPU_CHILD, m, str(R)], check=True,
                             capture_output=True, text=True, env=env).stdout
        row = json.loads(out.strip().splitlines()[-1])
        lines.append(f"{m:<20}{row['per_cpu_second']:>40.3g}")
    return "\n".join(lines)


def memory_table(R: int) -> str:
    lines = [f"{'R':>8}{'steps T':>10}{'extra peak RSS (MiB)':>24}", "-" * 42]
    for T in (1000, 10_000, 100_000):
        out = subprocess.run([sys.executable, "-c", CHILD, str(R), str(T)], check=True,
                             capture_output=True, text=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        lines.append(f"{row['R']:>8}{row['T']:>10}{row['extra_mib']:>24.1f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--models", default=None)
    ap.add_argument("--sizes", default="1,1000,100000")
    ap.add_argument("--memory-runs", type=int, default=10_000)
    ap.add_argument("--cpu", action="store_true",
                    help="only the one-thread agent-steps per CPU-second table (R = 1000)")
    args = ap.parse_args()
    if args.cpu:
        from engagerl.models import MODELS

        print(cpu_table(args.models.split(",") if args.models else list(MODELS), 1000))
        return
    from engagerl.bench import format_table, run_bench

    rows = run_bench(models=args.models.split(",") if args.models else None,
                     sizes=[int(s) for s in args.sizes.split(",")])
    print(format_table(rows))
    from engagerl.models import BASELINES

    for m in BASELINES:
        batched = [float(r["agent_steps_per_second"]) for r in rows  # type: ignore[arg-type]
                   if r["model"] == m and r["steps"] != "online" and int(r["runs"]) >= 1000]
        if batched:
            best = max(batched)
            print(f"baseline {m:<12} best batched {best:.3g} agent-steps/s: "
                  f"{'meets' if best >= 1e7 else 'BELOW'} the 1e7 target")
    print()
    print("memory against steps (meta, no trace), each in a fresh process:")
    print(memory_table(args.memory_runs))


if __name__ == "__main__":
    main()
