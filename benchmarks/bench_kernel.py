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
    args = ap.parse_args()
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
