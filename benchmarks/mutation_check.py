"""Mutation check: does the default test run catch a wrong number?

Each mutation is one small change of the source (a sign, a constant, a rate swapped for
another, an absolute value dropped, an index shifted by one). For each, this script copies the
project (its tracked and non-ignored files, never the caches) to a fresh temporary directory,
applies the change there, and runs the default test run in the copy

    pytest -x -q -m 'not slow'

with ``PYTHONPATH`` pointing at the copy's ``src`` and ``NUMBA_CACHE_DIR`` inside the copy, so
the mutant is compiled from scratch and nothing outside the copy is touched. A mutation is
*caught* when that run fails. The unmutated copy is run first: it must pass, or the check
stops. The test files that pin numbers run first (``FIRST``), so a caught mutant usually
stops within seconds of its compilation; only a mutant that survives them needs the rest of
the default run. The unmutated copy must pass the pinning tests; before the first whole default
run of a mutant, the unmutated copy's whole default run is made too (``--full-baseline``: at the
start), and the tests that already fail there (work in progress elsewhere) are deselected from
then on and listed in the output.

    python benchmarks/mutation_check.py                 # every mutation (about 1-2 min each)
    python benchmarks/mutation_check.py --list
    python benchmarks/mutation_check.py --only sigma-eq8-sign,actor-sign
    python benchmarks/mutation_check.py --no-baseline   # skip the unmutated run
    python benchmarks/mutation_check.py --source HEAD   # the committed tree, not the work

Exit status 0 when every mutation is caught, 1 when one is missed, 2 on a usage error or a
mutation whose target text is no longer in the source (the list must follow the code).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST = ("tests/test_rules.py", "tests/test_reproduce_pins.py", "tests/test_claims.py",
         "tests/test_metrics.py", "tests/test_exactness.py")
PYTEST = ("-x", "-q", "-m", "not slow", "-p", "no:cacheprovider")
EXTRA: list[str] = []  # --pytest-arg (e.g. --ignore of a test file that is work in progress)


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    what: str


MUTATIONS: tuple[Mutation, ...] = (
    Mutation("sigma-eq8-sign", "src/engagerl/kernels/rules.py",
             "x = gain * mu * (r_short - (r_long if rule == S_META1 else r_hat))",
             "x = -gain * mu * (r_short - (r_long if rule == S_META1 else r_hat))",
             "Eq. 8 sigma rule: sign of the trend flipped"),
    Mutation("sigma-level-sign", "src/engagerl/kernels/rules.py",
             "x = gain * (m1 if rule == S_META1 else m2)",
             "x = -gain * (m1 if rule == S_META1 else m2)",
             "TCDS 'level' sigma rule: sign of m1 flipped"),
    Mutation("eta1-for-eta2", "src/engagerl/task.py",
             "return e + eta1 * h * (e_max - e)",
             "return e + eta2 * h * (e_max - e)",
             "engagement dynamics: re-engagement at the forgetting rate eta2"),
    Mutation("eta2-for-eta1", "src/engagerl/task.py",
             "return e - eta2 * h * (e_min - e)",
             "return e - eta1 * h * (e_min - e)",
             "engagement dynamics: disengagement at the re-engagement rate eta1"),
    Mutation("reward-lambda", "src/engagerl/task.py",
             "(1.0 - lam) * (e - centre) / half + lam * 2.0 * (e - e_prev)",
             "lam * (e - centre) / half + (1.0 - lam) * 2.0 * (e - e_prev)",
             "reward: lambda and 1 - lambda swapped"),
    Mutation("engagement-mad-abs", "src/engagerl/metrics.py",
             "np.mean(np.abs(np.asarray(e, dtype=np.float64) - e_max), axis=-1)",
             "np.mean(np.asarray(e, dtype=np.float64) - e_max, axis=-1)",
             "Table I: absolute value of the engagement MAD dropped"),
    Mutation("param-mad-abs", "src/engagerl/metrics.py",
             "np.mean(np.abs(np.asarray(theta, dtype=np.float64) - optimum), axis=-1)",
             "np.mean(np.asarray(theta, dtype=np.float64) - optimum, axis=-1)",
             "Table II: absolute value of the parameter MAD dropped"),
    Mutation("recovery-threshold", "src/engagerl/metrics.py",
             "RECOVERY_FRACTION = 0.9", "RECOVERY_FRACTION = 0.85",
             "Table IV: recovery to 85 % instead of 90 %"),
    Mutation("metric-window-shift", "src/engagerl/metrics.py",
             "e_win = e[..., win.onset + 1: win.last + 1]",
             "e_win = e[..., win.onset: win.last]",
             "Tables I, III: metric window one trial early"),
    Mutation("quartile-convention", "src/engagerl/metrics.py",
             'PERCENTILE_METHOD: Literal["hazen"] = "hazen"',
             'PERCENTILE_METHOD: Literal["hazen"] = "linear"  # type: ignore[assignment]',
             "quartiles: NumPy's default instead of MATLAB's prctile"),
    Mutation("softmax-temperature", "src/engagerl/kernels/scalar.py",
             "x = vexp(min(beta * v, LOGIT_CAP))",
             "x = vexp(min(0.5 * beta * v, LOGIT_CAP))",
             "softmax (Eq. 3): temperature doubled"),
    Mutation("actor-sign", "src/engagerl/kernels/rules.py",
             "return alpha_a * delta * err", "return -alpha_a * delta * err",
             "actor (Eq. 6): update sign flipped"),
    Mutation("critic-gamma", "src/engagerl/kernels/rules.py",
             "r + gamma * v_n - v_s", "r + v_n - v_s",
             "critic (Eq. 5): discount dropped"),
    Mutation("beta-offset", "src/engagerl/kernels/rules.py",
             "return max(0.0, m + 2.0)", "return max(0.0, m + 1.0)",
             "beta rule (Eq. 8): offset 1 instead of 2"),
    Mutation("r-long-tau", "src/engagerl/kernels/rules.py",
             "r_long += (r_short - r_long) / tau2", "r_long += (r_short - r_long) / tau1",
             "long-term reward average (Eq. 7) at the short time constant"),
    Mutation("sigmoid-ratio", "src/engagerl/kernels/rules.py",
             "SIGMOID_RATIO = 19.0", "SIGMOID_RATIO = 9.0",
             "sigma sigmoid: sigma_0 = 2 instead of 1"),
    Mutation("sigma-floor", "src/engagerl/kernels/rules.py",
             "SIGMA_FLOOR = 0.1", "SIGMA_FLOOR = 0.01", "sigma floored at 0.01"),
    Mutation("headpose-spread", "src/engagerl/kernels/headpose.py",
             "spread = k * abs(theta - mu_star) if a == a_star",
             "spread = 0.5 * k * abs(theta - mu_star) if a == a_star",
             "head-pose observations: half the yaw spread per unit of error"),
    Mutation("noise-correction", "src/engagerl/kernels/headpose.py",
             "msd2 = max(0.0, msd2 - sigma_n * sigma_n)",
             "msd2 = max(0.0, msd2 - 0.5 * sigma_n * sigma_n)",
             "estimator: half the measurement variance subtracted"),
    Mutation("estimator-width", "src/engagerl/kernels/headpose.py",
             "return 2.0 * (math.exp(-d2 / (2.0 * width * width)) - 0.5)",
             "return 2.0 * (math.exp(-d2 / (width * width)) - 0.5)",
             "estimator: implied H with width / sqrt(2)"),
    Mutation("reengagement-width", "src/engagerl/task.py",
             "return 2.0 * (math.exp(-(d * d) / (2.0 * width * width)) - 0.5)",
             "return 2.0 * (math.exp(-(d * d) / (width * width)) - 0.5)",
             "person: H with width / sqrt(2)"),
    Mutation("claim-c4-window", "src/engagerl/experiments/claims.py",
             "ABOUT_15_TRIALS = 20", "ABOUT_15_TRIALS = 45",
             "claim C4: 'about 15 trials' read as 45"),
)


def project_files(root: Path) -> list[str]:
    """Tracked and untracked-but-not-ignored files (what a clean checkout plus work holds)."""
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=root,
                         check=True, capture_output=True).stdout.decode()
    return [p for p in out.split("\0") if p and (root / p).is_file()]


def copy_tree(root: Path, files: list[str], dest: Path) -> None:
    for rel in files:
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)


def apply(dest: Path, m: Mutation) -> None:
    path = dest / m.path
    text = path.read_text()
    n = text.count(m.old)
    if n != 1:
        raise LookupError(f"mutation {m.name}: {m.path} holds its target text {n} times "
                          f"(expected once): {m.old!r}")
    path.write_text(text.replace(m.old, m.new))


def _pytest(dest: Path, targets: list[str], timeout: float, *, stop_at_first: bool = True
            ) -> tuple[int, list[str], float]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(dest / "src")
    env["NUMBA_CACHE_DIR"] = str(dest / ".numba-cache")
    env.pop("PYTEST_ADDOPTS", None)
    opts = [a for a in PYTEST if stop_at_first or a != "-x"]
    t0 = time.perf_counter()
    # A session of its own, so that a timeout ends the run with every process it started.
    proc = subprocess.Popen([sys.executable, "-m", "pytest", *opts, *EXTRA, *targets],
                            cwd=dest, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return -1, [f"timed out after {timeout:.0f} s"], time.perf_counter() - t0
    return proc.returncode, out.splitlines(), time.perf_counter() - t0


def _first_failure(lines: list[str], rc: int) -> str:
    failed = [ln.split(" ", 2)[1] for ln in lines if ln.startswith(("FAILED ", "ERROR "))]
    return failed[0] if failed else (lines[-1] if lines else f"exit {rc}")


def run_tests(dest: Path, timeout: float, baseline: Callable[[], None]) -> tuple[bool, str, float]:
    """(failed, first failing test or last line, seconds) of the default run in ``dest``.

    The pinning test files (``FIRST``, all part of the default run) go first; only when they
    pass is the rest of the default run needed to decide, and then ``baseline()`` first
    deselects what fails without any mutation.
    """
    first = [t for t in FIRST if (dest / t).is_file()]
    rc, lines, seconds = _pytest(dest, first, timeout)
    if rc == -1:
        return False, lines[0], seconds
    if rc != 0:
        return True, _first_failure(lines, rc), seconds
    baseline()
    rc, lines, sec = _pytest(dest, [], timeout)
    seconds += sec
    if rc == -1:
        return False, lines[0], seconds
    if rc != 0:
        return True, _first_failure(lines, rc), seconds
    return False, lines[-1] if lines else "", seconds


def baseline_failures(dest: Path, timeout: float) -> tuple[list[str] | None, float]:
    """The default run of the unmutated copy, to the end: the ids of the tests that fail
    (None if it timed out)."""
    rc, lines, sec = _pytest(dest, [], timeout, stop_at_first=False)
    if rc == -1:
        return None, sec
    failed = [ln.split(" ", 2)[1] for ln in lines if ln.startswith(("FAILED ", "ERROR "))]
    if rc != 0 and not failed:
        raise RuntimeError("the unmutated copy's test run failed without a failing test:\n"
                           + "\n".join(lines[-20:]))
    return failed, sec


def check_imports_copy(dest: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(dest / "src"))
    out = subprocess.run([sys.executable, "-c", "import engagerl; print(engagerl.__file__)"],
                         cwd=dest, env=env, capture_output=True, text=True, check=True)
    if not Path(out.stdout.strip()).resolve().is_relative_to(dest.resolve()):
        raise RuntimeError(f"the copy imports engagerl from {out.stdout.strip()}, not {dest}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="comma-separated mutation names")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated runs")
    ap.add_argument("--full-baseline", action="store_true",
                    help="run the unmutated copy's whole default run at the start (otherwise "
                         "only when a mutant survives the pinning tests)")
    ap.add_argument("--timeout", type=float, default=1200.0,
                    help="seconds per test run (default 1200)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copies")
    ap.add_argument("--pytest-arg", action="append", default=[], metavar="ARG",
                    help="an extra pytest argument for every run, e.g. "
                         "--pytest-arg=--ignore=tests/test_x.py (say so when you report)")
    ap.add_argument("--source", default="worktree", metavar="REF",
                    help="what to copy: 'worktree' (tracked and non-ignored files as they are "
                         "now, the default) or a git revision such as HEAD (its committed "
                         "files)")
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTATIONS:
            print(f"{m.name:22s} {m.path:36s} {m.what}")
        return 0
    EXTRA[:] = args.pytest_arg
    chosen = list(MUTATIONS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - {m.name for m in MUTATIONS})
        if unknown:
            print(f"unknown mutation(s) {', '.join(unknown)}; see --list", file=sys.stderr)
            return 2
        chosen = [m for m in MUTATIONS if m.name in names]
    base = Path(tempfile.mkdtemp(prefix="engagerl-mutants-"))
    if args.source == "worktree":
        files = project_files(ROOT)

        def fresh(dest: Path) -> None:
            copy_tree(ROOT, files, dest)
    else:
        archive = base / "source.tar"
        try:
            subprocess.run(["git", "archive", "-o", str(archive), args.source], cwd=ROOT,
                           check=True, capture_output=True)
        except subprocess.CalledProcessError as exc:
            print(f"--source {args.source}: {exc.stderr.decode().strip()}", file=sys.stderr)
            return 2

        def fresh(dest: Path) -> None:
            dest.mkdir(parents=True)
            shutil.unpack_archive(archive, dest, format="tar")

    rows: list[tuple[str, str, str, float]] = []
    try:
        state: dict[str, bool] = {"full_baseline": False}

        def full_baseline() -> None:
            """Once, before the first full default run of a mutant: which tests fail without
            any mutation (work in progress elsewhere); they are deselected from then on."""
            if state["full_baseline"] or args.no_baseline:
                return
            state["full_baseline"] = True
            dest = base / "baseline-full"
            fresh(dest)
            broken, sec = baseline_failures(dest, args.timeout)
            if broken is None:
                raise RuntimeError(f"the unmutated copy's default run timed out ({sec:.0f} s)")
            print(f"baseline (no mutation), whole default run: {len(broken)} test(s) fail "
                  f"already in {sec:.0f} s" + (f", deselected from now on: {', '.join(broken)}"
                                                if broken else ""), flush=True)
            for t in broken:
                EXTRA.append(f"--deselect={t}" if "::" in t else f"--ignore={t}")
            if not args.keep:
                shutil.rmtree(dest)

        if not args.no_baseline:
            dest = base / "baseline"
            fresh(dest)
            check_imports_copy(dest)
            rc, lines, sec = _pytest(dest, [t for t in FIRST if (dest / t).is_file()],
                                     args.timeout)
            if rc != 0:
                print("baseline (no mutation): the pinning tests fail "
                      f"({_first_failure(lines, rc)}); the unmutated copy must pass them first",
                      file=sys.stderr)
                return 2
            print(f"baseline (no mutation): the pinning tests pass in {sec:.0f} s", flush=True)
            if args.full_baseline:
                full_baseline()
            if not args.keep:
                shutil.rmtree(dest)
        for m in chosen:
            dest = base / m.name
            fresh(dest)
            try:
                apply(dest, m)
            except LookupError as exc:
                print(exc, file=sys.stderr)
                return 2
            failed, detail, sec = run_tests(dest, args.timeout, full_baseline)
            verdict = "caught" if failed else "MISSED"
            rows.append((m.name, verdict, detail, sec))
            print(f"{m.name:22s} {verdict:7s} {sec:6.0f} s  {detail}", flush=True)
            if not args.keep:
                shutil.rmtree(dest)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    print()
    print("| mutation | what | result | first failing test |")
    print("|---|---|---|---|")
    what = {m.name: m.what for m in MUTATIONS}
    for name, verdict, detail, _ in rows:
        print(f"| `{name}` | {what[name]} | {verdict} | `{detail}` |")
    missed = [r[0] for r in rows if r[1] != "caught"]
    print(f"\n{len(rows) - len(missed)}/{len(rows)} mutations caught"
          + (f"; missed: {', '.join(missed)}" if missed else ""))
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
