"""Wall-clock time of the deep baselines per 10^5 online decisions (one CPU thread).

    python benchmarks/bench_deep.py                  # 10^4 decisions per agent, scaled to 10^5
    python benchmarks/bench_deep.py --steps 100000   # the full 10^5 (SAC: several minutes)

Each agent learns online on the TCDS task (preset ``tuned``, as ``engagerl.deep.run_online``
runs it: one gradient step per decision for SAC and MP-DQN, one PPO update per rollout), for
``--steps`` decisions in one run; the time per 10^5 decisions is the measured time scaled
linearly (training cost per decision is constant once the replay buffer is full). The
``env only`` row is the environment stepped with random actions, the floor under every agent.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=10_000, help="decisions per agent (10^4)")
    p.add_argument("--agents", default="ppo,sac,pdqn", help="comma-separated deep agents")
    p.add_argument("--task", default="tcds", choices=("tcds", "headpose"),
                   help="TCDS task (true engagement) or head-pose reward")
    args = p.parse_args()

    import torch

    from engagerl.deep import DEEP_AGENTS, run_online
    from engagerl.deep.online import make_task_env

    torch.set_num_threads(1)
    blocks = max(1, math.ceil(args.steps / 1000))
    task = {"blocks": blocks}
    if args.task == "headpose":
        task["reward_source"] = "headpose"
    agents = [a for a in args.agents.split(",") if a]
    for a in agents:
        if a not in DEEP_AGENTS:
            raise SystemExit(f"unknown deep agent {a!r}; valid: {', '.join(DEEP_AGENTS)}")

    rows = []
    env = make_task_env(task)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        env.step((int(rng.integers(6)), np.array([rng.uniform(-100, 100)], dtype=np.float32)))
    rows.append(("env only", time.perf_counter() - t0, math.nan))
    for a in agents:
        t0 = time.perf_counter()
        e = run_online(a, task, steps=args.steps, runs=1, seed=0)
        rows.append((a, time.perf_counter() - t0, float(e.mean())))

    print(f"deep baselines, task {args.task}, {args.steps} decisions per agent, 1 torch thread, "
          f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs")
    print(f"{'agent':10s} {'seconds':>9s} {'s per 1e5':>10s} {'decisions/s':>12s} "
          f"{'mean engagement':>16s}")
    print("-" * 61)
    for name, sec, eng in rows:
        per = sec * 1e5 / args.steps
        print(f"{name:10s} {sec:9.2f} {per:10.1f} {args.steps / sec:12.0f} "
              f"{'' if math.isnan(eng) else f'{eng:.3f}':>16s}")
    if args.steps != 100_000:
        print(f"(s per 1e5: measured over {args.steps} decisions, scaled linearly)")


if __name__ == "__main__":
    main()
