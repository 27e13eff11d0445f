"""Speed against an earlier commit: `engagerl bench` of both trees, alternated model by model.

    python benchmarks/bench_against.py d67cb74 --sizes 1000,10000 [--models meta,fixed]
    python benchmarks/bench_against.py --tree /path/to/old/checkout

Checks the commit out into a temporary git worktree (removed afterwards; or uses the
checkout given with --tree, whose Numba cache is then warm), then for each
model runs ``engagerl bench --json`` once in the old tree and once in this one, one after the
other, so that both see the same machine state; repeated ``--rounds`` times, best of each.
Prints agent-steps/s per model and batch size for both and their ratio, with the load
average. Both trees use this interpreter's installed dependencies; the old tree's package is
put first on ``PYTHONPATH``, and its Numba cache lives in its own worktree. A quiet machine
matters: under load from other processes figures drop by half.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def bench(tree: Path, model: str, sizes: str) -> dict[int, float]:
    """agent-steps/s by batch size of `engagerl bench` for one model, run from `tree`."""
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    code = ("import sys; from engagerl.cli import main; "
            f"sys.argv = ['engagerl', 'bench', '--json', '--no-progress', '--models', {model!r}, "
            f"'--sizes', {sizes!r}]; main()")
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    rows = json.loads(out.strip().splitlines()[-1])
    return {int(r["runs"]): float(r["agent_steps_per_second"]) for r in rows
            if r["steps"] != "online"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("commit", nargs="?", help="the earlier commit (any git revision)")
    ap.add_argument("--tree", type=Path, default=None,
                    help="an existing checkout of the earlier code instead of a commit")
    ap.add_argument("--models", default=None, help="comma-separated (default: every model)")
    ap.add_argument("--sizes", default="1000,10000", help="batch sizes R (default 1000,10000)")
    ap.add_argument("--rounds", type=int, default=1, help="alternations, best of (default 1)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from engagerl.models import MODELS

    models = args.models.split(",") if args.models else list(MODELS)
    sizes = [int(s) for s in args.sizes.split(",")]
    if (args.tree is None) == (args.commit is None):
        ap.error("give either a commit or --tree DIR")
    if args.tree is not None:
        if not (args.tree / "src" / "engagerl").is_dir():
            ap.error(f"--tree {args.tree}: no src/engagerl there")
        table(args.tree, str(args.tree), models, sizes, args.rounds)
        return
    rev = subprocess.run(["git", "rev-parse", "--short", args.commit], cwd=ROOT,
                         capture_output=True, text=True)
    if rev.returncode != 0:
        ap.error(f"{args.commit!r} is not a commit of this repository")
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "worktree", "add", "--detach", str(old), rev.stdout.strip()],
                       cwd=ROOT, check=True, capture_output=True)
        try:
            table(old, rev.stdout.strip(), models, sizes, args.rounds)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                           capture_output=True)


def table(old: Path, label: str, models: list[str], sizes: list[int], rounds: int) -> None:
    """Print the before/after table, the trees alternated model by model."""
    print(f"agent-steps/s, `engagerl bench`, best of {rounds}; before = {label}, "
          f"after = this tree")
    head = f"{'model':<20}{'R':>8}{'before':>11}{'after':>11}{'after/before':>14}  load"
    print(head)
    print("-" * len(head), flush=True)
    csv = ",".join(str(r) for r in sizes)
    for m in models:
        best: dict[str, dict[int, float]] = {"old": {}, "new": {}}
        for _ in range(rounds):
            for key, tree in (("old", old), ("new", ROOT)):
                for R, v in bench(tree, m, csv).items():
                    best[key][R] = max(best[key].get(R, 0.0), v)
        for R in sizes:
            b, a = best["old"][R], best["new"][R]
            print(f"{m:<20}{R:>8}{b:>11.3g}{a:>11.3g}{a / b:>13.2f}x"
                  f"{os.getloadavg()[0]:>6.1f}", flush=True)

if __name__ == "__main__":
    main()
