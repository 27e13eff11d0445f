"""What durability costs: session-log appends, agent-state saves and loads, catch-up.

    python benchmarks/bench_durable.py [--steps 1000] [--save-every 5] [--dir DIR] [--model meta]

Prints one table of latencies (median, 99th percentile, maximum, in milliseconds) for one
``meta`` agent (preset tcds-best) stepping in a loop with a fake reward:

* ``learn``: :meth:`OnlineAgent.learn` alone;
* ``append``: :func:`agent_record` + :meth:`SessionLog.append` (one write, fdatasync);
* ``save``: :meth:`OnlineAgent.save` (JSON, atomic, file and directory fsynced);
* ``load``: :meth:`OnlineAgent.load` of that file;
* ``catch_up``: per step, learning again from a log of ``--steps`` rows.

``--save-every 0`` measures the appends alone (a save's fsyncs slow the appends next to it).
``--dir`` chooses the file system (default: a temporary directory beside the working
directory, so the figures are those of the disk the project lives on).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from engagerl.agent import OnlineAgent
from engagerl.sessionlog import SessionLog, agent_record, catch_up, read_session_log


def _row(name: str, seconds: list[float]) -> str:
    ms = np.asarray(seconds) * 1e3
    return (f"| {name} | {len(ms)} | {np.median(ms):.3f} | {np.percentile(ms, 99):.3f} | "
            f"{ms.max():.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dir", default=None)
    ap.add_argument("--model", default="meta")
    ap.add_argument("--save-every", type=int, default=5,
                    help="save (and load) the state every N steps; 0: never (appends alone)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir or ".", prefix=".bench-durable-") as d:
        agent = OnlineAgent(args.model, preset="tcds-best", seed=0)
        agent.act()
        learn, append, save, load = [], [], [], []
        with SessionLog(Path(d) / "session.csv") as log:
            log.append(agent_record(agent, None, None))
            for t in range(args.steps):
                executed = agent.decision
                r = 0.3 * np.sin(0.1 * t)
                t0 = time.perf_counter()
                agent.learn(r)
                t1 = time.perf_counter()
                log.append(agent_record(agent, executed, r))
                t2 = time.perf_counter()
                learn.append(t1 - t0)
                append.append(t2 - t1)
                if args.save_every and t % args.save_every == 0:
                    t3 = time.perf_counter()
                    agent.save(Path(d) / "agent.json")
                    t4 = time.perf_counter()
                    OnlineAgent.load(Path(d) / "agent.json")
                    save.append(t4 - t3)
                    load.append(time.perf_counter() - t4)
        rows = read_session_log(Path(d) / "session.csv")
        fresh = OnlineAgent(args.model, preset="tcds-best", seed=0)
        t0 = time.perf_counter()
        n = catch_up(fresh, rows)
        per_step = (time.perf_counter() - t0) / n
    where = args.dir or "the working directory"
    print(f"model {args.model}, {args.steps} steps, a save every {args.save_every or 'never'}, "
          f"files in {where}")
    print("| operation | calls | median ms | p99 ms | max ms |")
    print("|---|---|---|---|---|")
    for name, xs in (("learn", learn), ("append", append), ("save", save), ("load", load)):
        if xs:
            print(_row(name, xs))
    print(f"| catch_up (per step, {n} steps) | 1 | {per_step * 1e3:.3f} | | |")


if __name__ == "__main__":
    main()
