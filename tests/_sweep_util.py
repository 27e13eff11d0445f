"""Shared pieces of the sweep tests: small sweep files and a direct reference computation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from _fs import Tmpfs  # noqa: F401  (the sweep tests' faults)
from engagerl.engine import simulate
from engagerl.sweep import Plan, SweepSpec, load_results
from engagerl.sweep.spec import parse_spec_text

# 24 settings (2 x 3 grid x 4 random samples), 3 runs of 60 steps: a fraction of a second.
SMALL = """
[sweep]
model = "meta"
seed = 11
runs = 3

[task]
block_length = 30
blocks = 2

[params]
gain = 80

[grid]
gamma = [0.9, 0.97]
alpha_a = { start = 0.1, stop = 0.3, num = 3 }

[random]
samples = 4
tau1 = { low = 1, high = 100, log = true }
mu = [0, 1]
"""

# 160 settings x 10 runs x 1000 steps, chunks of 4: long enough (a few seconds) to be
# interrupted or to lose a worker in the middle.
LONG = """
[sweep]
model = "meta"
seed = 5
runs = 10
chunk_size = 4

[task]
block_length = 500
blocks = 2

[random]
samples = 160
gamma = [0.5, 1]
tau1 = { low = 1, high = 1000, log = true }
tau2 = { low = 1, high = 1000, log = true }
mu = [0, 1]
"""


def spec_of(text: str) -> SweepSpec:
    return parse_spec_text(text, source="test.toml", default_name="test")


def reference(spec: SweepSpec) -> tuple[np.ndarray, np.ndarray]:
    """Per-run engagement and reward of every setting, from one direct engine call."""
    plan = Plan(spec)
    n = plan.n_settings
    unit = plan.unit(0, n)
    res = simulate(spec.model, unit.run_params(), runs=n * spec.runs, seed=spec.seed,
                   task=spec.task, run_ids=unit.run_ids(), agent=unit.agent)
    return (res.mean_engagement.reshape(n, spec.runs), res.mean_reward.reshape(n, spec.runs))


def results(directory: str | Path):
    """The results table of a directory, with the per-run list columns when stored."""
    return load_results(directory, runs_columns=True)[1]


def assert_same_results(a, b) -> None:
    """Bit-for-bit equality of two results tables (NaN equal to NaN)."""
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for col in a.columns:
        if a[col].dtype == object:
            xa = np.stack(a[col].to_numpy())
            xb = np.stack(b[col].to_numpy())
        else:
            xa, xb = a[col].to_numpy(), b[col].to_numpy()
        np.testing.assert_array_equal(xa, xb, err_msg=col, strict=True)


def chunk_files(directory: str | Path) -> list[Path]:
    return sorted(Path(directory).glob("chunk-*.parquet"))


def temp_files(directory: str | Path) -> list[Path]:
    return sorted(Path(directory).glob(".*.tmp"))


# -- faults ---------------------------------------------------------------------------
def flip_bit(path: Path, bit: int) -> None:
    data = bytearray(path.read_bytes())
    data[bit // 8] ^= 1 << (bit % 8)
    path.write_bytes(bytes(data))


def children(pid: int) -> set[int]:
    """Pids of the live descendants of `pid` (from /proc)."""
    import os

    if not os.path.isdir("/proc/self"):
        import pytest

        pytest.skip("needs /proc to list processes")

    kids: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    stat = fh.read()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] != "Z":
                kids.setdefault(int(fields[1]), []).append(int(entry))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            if k not in out:
                out.add(k)
                todo.append(k)
    return out


def alive(pids: set[int]) -> set[int]:
    """Those of `pids` still running (a zombie has exited)."""
    out = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        if stat[stat.rindex(")") + 2] != "Z":
            out.add(p)
    return out


def bind_read_only(path: Path):
    """Make `path` read-only for real (a read-only bind mount on itself; needs root); returns
    the function that undoes it. Files already open stay open, as when a disk goes bad."""
    import subprocess

    for cmd in (["mount", "--bind", str(path), str(path)],
                ["mount", "-o", "remount,bind,ro", str(path)]):
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            import pytest

            pytest.skip(f"cannot make a read-only bind mount ({res.stderr.strip()})")
    return lambda: subprocess.run(["umount", str(path)], check=True)
