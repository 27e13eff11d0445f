"""Kernel throughput and memory: prints tables (run: python benchmarks/bench_kernel.py).

1. agent-steps/s of every model at R = 1, 1000, 100000 (engagerl bench), and the online
   agent's time per robot step; the baselines (docs/baselines.md) against their target of
   10^7 agent-steps/s on 2 threads;
2. peak memory of a batch against the number of steps (each case in a fresh process):
   without a trace it must not grow with T;
3. with --compare (default: meta at R = 1000, 10000, 100000, best of 2; about 3 minutes):
   the two batched paths (scalar and lockstep, docs in engagerl.kernels.lockstep; the lockstep
   path also in its opt-in float32 precision, "lockstep f32") and the JAX
   reference of `meta` (benchmarks/jax_meta.py: vmap over runs, lax.scan over steps,
   float32 and float64, the runs split over one XLA CPU device per core), alternated in
   one process, with each path's mean engagement and the load average beside each row.
   The JAX columns need the optional extra `bench` (pip install -e '.[bench]'); XLA_FLAGS
   defaults to --xla_cpu_prefer_vector_width=512 and one host device per CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

CHILD = """
import json, resource, sys
from engagerl.engine import simulate, warm_up
from engagerl.models import preset_params
from engagerl.task import TaskConfig
R, T = int(sys.argv[1]), int(sys.argv[2])
warm_up("meta")
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
simulate("meta", preset_params("meta", "tcds-best"), runs=R,
         task=TaskConfig(blocks=max(1, T // 1000), block_length=min(T, 1000)))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"R": R, "T": T, "extra_mib": (peak - base) / 1024}))
"""


CPU_CHILD = """
import json, sys, time
from engagerl.engine import simulate, warm_up
from engagerl.models import best_preset, preset_params
from engagerl.task import TaskConfig
model, R = sys.argv[1], int(sys.argv[2])
task = TaskConfig(block_length=1000, blocks=5)
p = preset_params(model, best_preset(model))
warm_up(model, task)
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


def compare_table(models: list[str], sizes: list[int], repeats: int, jax_ok: bool) -> str:
    """Best-of-`repeats` agent-steps/s per path, the paths alternated within each repeat.

    JAX is compiled for each R before the timed calls (the compile is never timed) and each
    timed call waits for its result (block_until_ready). The JAX reference draws from the
    kernel's streams, so with the same seed its float64 runs are mostly the kernel's very
    runs (tests/test_bench_jax.py); the float32 runs share only the uniforms' top bits.
    """
    from engagerl.engine import (
        TCDS_FEATURES,
        AgentOptions,
        option_vector,
        simulate,
        sparse_features,
    )
    from engagerl.kernels import layout
    from engagerl.kernels.lockstep import softmax as lockstep_softmax
    from engagerl.models import best_preset, get_model, preset_params
    from engagerl.task import TaskConfig

    task = TaskConfig()
    head = (f"{'model':<12}{'R':>8}{'scalar':>11}{'lockstep':>11}{'lockstep f32':>14}"
            f"{'JAX f32':>11}{'JAX f64':>11}   mean engagement (scalar / lockstep / lockstep "
            f"f32 / JAX f32 / f64)   load")
    lines = [head, "-" * len(head)]
    print(head, flush=True)
    jaxes: dict[str, Any] = {}
    if jax_ok:
        import jax

        jax.config.update("jax_enable_x64", True)
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from jax_meta import make_meta

        ndev = jax.local_device_count()
        for dt in ("float32", "float64"):
            jaxes[dt] = {d: make_meta(preset_params("meta", "tcds-best"), task, TCDS_FEATURES,
                                      dt, devices=d) for d in {1, ndev}}
    for m in models:
        p = preset_params(m, best_preset(m))
        paths = ["scalar"]
        opts = option_vector(get_model(m), task, AgentOptions())
        if lockstep_softmax.supports(opts, task.n_actions, len(sparse_features(TCDS_FEATURES)[0])):
            paths.append("lockstep")
            if not opts[layout.O_KALMAN]:  # float32: the softmax models' lockstep path
                paths.append("lockstep f32")

        def run(be: str, m: str = m, p: dict[str, float] = p, **kw: Any) -> Any:
            if be == "lockstep f32":
                return simulate(m, p, task=task, backend="lockstep", precision="float32", **kw)
            return simulate(m, p, task=task, backend=be, **kw)

        for be in paths:
            run(be, runs=20)
        for R in sizes:
            best: dict[str, float] = {}
            means: dict[str, float] = {}
            fns = {}
            if m == "meta":
                for dt, by_dev in jaxes.items():
                    fns[dt] = by_dev[max(d for d in by_dev if R % d == 0)]
                    fns[dt].compile(R)
            for rep in range(repeats):
                for be in paths:
                    res = run(be, runs=R, seed=1 + rep)
                    best[be] = max(best.get(be, 0.0), res.agent_steps_per_second)
                    means[be] = float(res.mean_engagement.mean())
                for dt, fn in fns.items():
                    t0 = time.perf_counter()
                    out = fn(1 + rep, R).block_until_ready()
                    rate = R * task.steps / (time.perf_counter() - t0)
                    best[dt] = max(best.get(dt, 0.0), rate)
                    means[dt] = float(out.mean())

            def cell(k: str, best: dict[str, float] = best, w: int = 11) -> str:
                return f"{best[k]:>{w}.3g}" if k in best else f"{'-':>{w}}"

            eng = " / ".join(f"{means[k]:.3f}" for k in ("scalar", "lockstep", "lockstep f32",
                                                         "float32", "float64") if k in means)
            lines.append(f"{m:<12}{R:>8}{cell('scalar')}{cell('lockstep')}"
                         f"{cell('lockstep f32', w=14)}{cell('float32')}{cell('float64')}   "
                         f"{eng:<66}{os.getloadavg()[0]:>5.1f}")
            print(lines[-1], flush=True)
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--models", default=None,
                    help="comma-separated (default: every model; with --compare: meta)")
    ap.add_argument("--sizes", default=None,
                    help="runs per batch (default 1,1000,100000; with --compare 1000,10000,100000)")
    ap.add_argument("--memory-runs", type=int, default=10_000)
    ap.add_argument("--compare", action="store_true",
                    help="only the scalar / lockstep / JAX table (agent-steps/s)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="best of how many passes, with --compare (default 2)")
    ap.add_argument("--cpu", action="store_true",
                    help="only the one-thread agent-steps per CPU-second table (R = 1000)")
    args = ap.parse_args()
    if args.cpu:
        from engagerl.models import MODELS

        print(cpu_table(args.models.split(",") if args.models else list(MODELS), 1000))
        return
    if args.compare:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_prefer_vector_width=512 "
                              f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
        try:
            import jax  # noqa: F401

            jax_ok = True
        except ImportError:
            print("jax is not installed (pip install -e '.[bench]'): JAX columns left out")
            jax_ok = False
        from engagerl.models import MODELS

        models = args.models.split(",") if args.models else ["meta"]
        sizes = [int(s) for s in (args.sizes or "1000,10000,100000").split(",")]
        repeats = args.repeats or 2
        ndev = ""
        if jax_ok:
            import jax

            ndev = f"; JAX {jax.__version__}, {jax.local_device_count()} XLA CPU devices"
        print(f"threads: {os.environ.get('NUMBA_NUM_THREADS', 'all')}; "
              f"XLA_FLAGS={os.environ['XLA_FLAGS']}{ndev}; agent-steps/s, best of {repeats}, "
              "alternated", flush=True)
        t0 = time.perf_counter()
        compare_table(models, sizes, repeats, jax_ok)
        print(f"({time.perf_counter() - t0:.0f} s)")
        return
    from engagerl.bench import format_table, run_bench

    rows = run_bench(models=args.models.split(",") if args.models else None,
                     sizes=[int(s) for s in (args.sizes or "1,1000,100000").split(",")])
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
