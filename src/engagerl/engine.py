"""Python face of the batched engine: :func:`simulate`, :func:`replay_log`, :func:`drive`."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from engagerl.errors import UsageError
from engagerl.kernels import layout, scalar
from engagerl.kernels.lockstep import bandits as lockstep_bandits
from engagerl.kernels.lockstep import ktd as lockstep_ktd
from engagerl.kernels.lockstep import rows
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.kernels.rng import check_seed
from engagerl.limits import check_memory
from engagerl.models import (
    N_PARAMS,
    S_META1,
    S_META2,
    Model,
    get_model,
    param_matrix,
)
from engagerl.task import TaskConfig

TCDS_FEATURES: tuple[float, ...] = (0.0, 1.0, 1.0, 0.0, 0.0)

TRACE_FIELDS = ("engagement", "e_hat", "reward", "action", "param", "beta", "sigma")
REPLAY_COLUMNS: tuple[str, ...] = (
    *(f"q{j}" for j in range(1, 7)), *(f"act{j}" for j in range(1, 7)), "V", "delta",
    *(f"pa{j}" for j in range(1, 7)), "sigma", "r_short", "r_mid", "meta",
    *(f"kalman_v{j}" for j in range(1, 7)), *(f"kalman_cov{j}" for j in range(1, 7)),
    "beta", "r_hat", "meta2", "rpe_q", *(f"sigma2q{j}" for j in range(1, 7)),
    "ll_action", "ll_param",
)
# sigma^2_Q starts at 1, as in the published code (BBrobot.m); docs/model.md#sigma2q. The older
# code that logged experiment41.csv started it at 0 (its sigma2q column is 0.4 delta^2 at
# each action's first use); AgentOptions(sigma2q_init=0.0) gives that variant.
SIGMA2Q_INIT = 1.0
# Agent-steps per kernel call of `simulate` (about 0.5 s on one core).
SLICE_STEPS = 5_000_000
BACKENDS = ("auto", "scalar", "lockstep")
"""Batched paths of :func:`simulate`: ``scalar`` one run at a time
(:func:`engagerl.kernels.scalar.run_agent`, every model); ``lockstep`` blocks of runs
together (:mod:`engagerl.kernels.lockstep`, vectorised across runs; the models and tasks
:func:`engagerl.kernels.lockstep.softmax.supports` accepts, and the bandit baselines by
:mod:`engagerl.kernels.lockstep.bandits`); ``auto`` (the default, and what sweeps use)
whichever is faster for the batch: the lockstep path where it applies, except a slice of
fewer than :data:`SCALAR_BELOW` runs of a softmax model in float64, which the scalar path
computes, as it does small batches while the lockstep kernel is not yet compiled
(:data:`COLD_SCALAR_STEPS`). In float64 the two give the same bits (every path takes its
exponentials from :func:`engagerl.kernels.vmath.vexp`; tests/test_kernel_lockstep.py
compares their traces), so the choice never changes a result."""

SCALAR_BELOW = 8
"""Under ``auto``, fewer runs than this of fixed, sigma2q, hybrid, meta or meta-2 (float64)
take the scalar path: a lockstep block narrower than a vector computes its lanes one at a
time, with the block's own overheads on top (2-core machine, 2 threads, R = 1 to 7: the
scalar path 1.1-1.2x faster for meta and fixed; at R = 8 in one 8-lane block, meta 1.9x
faster than the scalar path and fixed even with it, at R = 12 fixed 1.4x). The Kalman
models and the baselines stay on the lockstep path, which is faster for them at every
size."""

COLD_SCALAR_STEPS = 200_000_000
"""Under ``auto``, while the lockstep kernel of the softmax or the Kalman models is not
compiled (in this process or in Numba's on-disk cache), their batches take the scalar path,
in float64, until this many agent-steps have run there in the process: on the 2-core
machine the softmax block loop takes about 140 s to compile, the Kalman one about 110 s and
the scalar loop about 40 s (``benchmarks/cold_start.py``), and the scalar path runs `meta`
at about 1.3e7 agent-steps/s against the lockstep path's 4e7, so below about 2e9
agent-steps the scalar path finishes first. The paths give the same bits, so the choice
never changes a result; :func:`warm_up` compiles every path of a model."""

_cold_steps = [0]  # agent-steps sent to the scalar path because a lockstep kernel was cold


def kernel_ready(disp: object, precision: str = "float64") -> bool:
    """Whether calling the jitted function `disp` would not compile: it has a compiled
    version in this process, or (for the softmax block loop, one for `precision`) in Numba's
    on-disk cache, whose index Numba drops when the source changes."""
    def fits(sig: tuple[object, ...]) -> bool:
        return disp is not lockstep_softmax._block_loop or str(sig[-1]) == f"class({precision})"

    if any(fits(sig) for sig in getattr(disp, "signatures", ())):
        return True
    try:  # Numba's cache index: (signature, this CPU's codegen, source stamp) -> file
        index = disp._cache._cache_file._load_index()  # type: ignore[attr-defined]
        here = disp.targetctx.codegen().magic_tuple()  # type: ignore[attr-defined]
    except Exception:  # no cache, or an unreadable one: a call compiles
        return False
    return any(key[1] == here and fits(key[0]) for key in index)


def warm_up(model: str, task: TaskConfig | None = None, agent: AgentOptions | None = None,
            precision: str = "float64") -> None:
    """Compile (or load from the cache) every kernel :func:`simulate` may run for `model` on
    `task` in `precision`, so that nothing compiles inside a later timing."""
    task = task or TaskConfig(blocks=1, block_length=10)
    if precision == "float64":
        simulate(model, {}, runs=1, task=task, agent=agent, backend="scalar")
    opts = option_vector(get_model(model), task, agent or AgentOptions())
    n_features = len(sparse_features((agent or AgentOptions()).features)[0])
    if (lockstep_bandits.supports(opts, task.n_actions, n_features)
            or lockstep_softmax.supports(opts, task.n_actions, n_features)):
        simulate(model, {}, runs=SCALAR_BELOW, task=task, agent=agent, backend="lockstep",
                 precision=precision)


# The time of a 16-lane block against an 8-lane one (meta, 2 threads: 3.2e7 agent-steps/s
# in 8-lane blocks at R = 16, 4.2e7 in 16-lane blocks at R = 32): in units of 8 lanes.
_BLOCK_TIME = {16: 3, 8: 2}


def block_lanes(runs: int, threads: int, vector: bool = True) -> int:
    """Lanes per lockstep block for a batch of ``runs`` on ``threads`` threads.

    With ``vector`` (the kernels whose lane loops are vector code: lockstep and
    lockstep_ktd), 8 or 16, whichever finishes the batch sooner (blocks of a width that is
    not a multiple of the vector's compute the rest lane by lane; a short last block is
    padded); batches of fewer than 8 runs, and the bandit kernels (``vector=False``,
    mostly lane by lane), split the runs evenly over the threads, up to
    ``rows.LANES`` (a lone run is not computed 16 times). A run's result does not depend
    on it."""
    threads = max(1, threads)
    if not vector or runs < 8:
        return max(1, min(rows.LANES, -(-runs // threads)))

    def span(lanes: int) -> int:  # the batch's time, in rounds of blocks over the threads
        blocks = -(-runs // lanes)
        return -(-blocks // threads) * _BLOCK_TIME[lanes]

    return min(_BLOCK_TIME, key=span)  # 16 first: it wins a tie


@dataclass(frozen=True)
class AgentOptions:
    """Options of the learners that are not per-run parameters."""

    cacla: bool = False
    """actor learns only when delta > 0 (CACLA) instead of on every delta (the original)"""
    sigma2q_init: float = SIGMA2Q_INIT
    features: tuple[float, ...] = TCDS_FEATURES
    """the state feature vector of the single-state tasks"""
    sigma_trend: bool = False
    """meta-learned sigma (models meta, meta-2) from the trend mu (r_short - r_long), as the
    seed paper's Eq. 8 prints it, instead of the accumulated m1 of the TCDS code"""


@dataclass
class SimResult:
    model: str
    runs: int
    steps: int
    mean_engagement: np.ndarray
    mean_reward: np.ndarray
    seconds: float
    trace: dict[str, np.ndarray] | None = field(default=None, repr=False)

    @property
    def agent_steps_per_second(self) -> float:
        return self.runs * self.steps / self.seconds if self.seconds > 0 else float("inf")

    def summary(self) -> dict[str, object]:
        e, r = self.mean_engagement, self.mean_reward
        return {
            "model": self.model,
            "runs": self.runs,
            "steps": self.steps,
            "mean_engagement": float(e.mean()),
            "std_engagement": float(e.std(ddof=1)) if self.runs > 1 else 0.0,
            "mean_reward": float(r.mean()),
            "std_reward": float(r.std(ddof=1)) if self.runs > 1 else 0.0,
            "seconds": self.seconds,
            "agent_steps_per_second": self.agent_steps_per_second,
        }


def sparse_features(features: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)):
        raise UsageError("the feature vector must be a non-empty 1-D sequence of finite numbers")
    idx = np.flatnonzero(f)
    if idx.size == 0:  # an all-zero state: keep one (zero) feature so the learners have a size
        idx = np.array([0])
    return idx.astype(np.int64), f[idx].copy()


def option_vector(model: Model, task: TaskConfig, agent: AgentOptions, kalman: bool | None = None
                  ) -> np.ndarray:
    if agent.sigma_trend and model.sigma_rule not in (S_META1, S_META2):
        raise UsageError(f"the sigma-trend rule applies to the models meta and meta-2 only; "
                         f"{model.name}'s sigma does not come from the meta-learning")
    opts = np.zeros(layout.N_OPTS, dtype=np.int64)
    opts[layout.O_VALUES] = model.values_rule
    opts[layout.O_BETA] = model.beta_rule
    opts[layout.O_SIGMA] = model.sigma_rule
    opts[layout.O_KALMAN] = model.needs_kalman if kalman is None else kalman
    opts[layout.O_CACLA] = agent.cacla
    opts[layout.O_CONTINUOUS] = task.sampling == "continuous"
    opts[layout.O_HEADPOSE] = task.reward_source == "headpose"
    everything = kalman is True  # a replay traces every learner
    opts[layout.O_NEED_S2Q] = everything or model.needs_sigma2q
    opts[layout.O_NEED_M1] = everything or model.needs_m1
    opts[layout.O_NEED_M2] = everything or model.needs_m2
    opts[layout.O_SIGMA_TREND] = agent.sigma_trend
    opts[layout.O_SELECT] = model.select_rule
    opts[layout.O_NEED_ARMS] = everything or model.needs_arm_stats
    return opts


def simulate(
    model: str,
    params: Mapping[str, object] | None = None,
    *,
    runs: int = 1,
    seed: int = 0,
    task: TaskConfig | None = None,
    run_ids: np.ndarray | None = None,
    trace: bool = False,
    agent: AgentOptions | None = None,
    progress: Callable[[int], None] | None = None,
    backend: str = "auto",
    precision: str = "float64",
) -> SimResult:
    """Run `runs` independent runs of `model` on `task`.

    ``params`` maps parameter names to a scalar or one value per run (missing names take
    their defaults). Run i uses the random streams of (seed, run_ids[i]); run_ids defaults
    to 0..runs-1, so a run's result never depends on the batch it is part of.
    With ``trace=True`` the result carries per-step arrays (runs x (steps + 1)).
    Parameter names and values are checked against their valid ranges (docs/model.md#models).
    ``progress``, if given, is called with the number of
    runs each slice completes. ``backend`` picks the batched path (:data:`BACKENDS`); in
    float64 the two give the same bits, and a run's result does not depend on the
    backend, batch, chunk or thread count.
    ``precision="float32"`` (opt-in, the lockstep path only: backend "lockstep", or "auto"
    where it picks that path) computes every lane in float32, faster, with statistics
    within sampling error of float64's but other runs (docs/sweeps.md#float32); the
    result's arrays are float64 in either precision.
    """
    m = get_model(model)
    task = task or TaskConfig()
    agent = agent or AgentOptions()
    seed = check_seed(seed)
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise UsageError(f"runs={runs!r} must be an integer >= 1")
    runs = int(runs)
    T = task.steps
    # Every array of the batch, by arithmetic, before any is made.
    check_memory(runs * (8.0 * N_PARAMS + 8 * 3) + 16.0 * T
                 + (8.0 * layout.N_TRACE * runs * (T + 1) if trace else 0.0),
                 f"{runs} runs x {T} steps" + (" with traces" if trace else ""),
                 "use fewer runs" + (", or trace=False" if trace else "")
                 + " (sweeps split large batches into chunks)")
    params = dict(params or {})
    pm = param_matrix(params, runs)  # checks names and ranges
    if run_ids is None:
        ids = np.arange(runs, dtype=np.uint64)
    else:
        ids = np.asarray(run_ids).astype(np.uint64)
        if ids.shape != (runs,):
            raise UsageError(f"run_ids must hold {runs} values")
    a_star, mu_star = task.schedule_arrays()
    s_idx, s_val = sparse_features(agent.features)
    opts = option_vector(m, task, agent)
    if backend not in BACKENDS:
        raise UsageError(f"backend={backend!r}; valid: {', '.join(BACKENDS)}")
    if precision not in lockstep_softmax.PRECISIONS:
        raise UsageError(f"precision={precision!r}; "
                         f"valid: {', '.join(lockstep_softmax.PRECISIONS)}")
    asked = backend
    bandits = lockstep_bandits.supports(opts, task.n_actions, len(s_idx))  # the baselines
    fits = bandits or lockstep_softmax.supports(opts, task.n_actions, len(s_idx))
    if backend == "auto":
        backend = "lockstep" if fits else "scalar"
    if backend == "lockstep" and not fits:
        raise UsageError(f"the lockstep backend does not cover {m.name} on this task (see "
                         f"engagerl.kernels.lockstep.softmax.supports, "
                         f"engagerl.kernels.lockstep.bandits.supports); "
                         f"use backend='auto' or 'scalar'")
    batch = None
    if backend == "lockstep":
        batch = (lockstep_bandits.simulate_bandits if bandits
                 else lockstep_ktd.simulate_lockstep_ktd if opts[layout.O_KALMAN]
                 else lockstep_softmax.simulate_lockstep)
    if precision != "float64":
        if asked == "scalar":
            raise UsageError(f"precision={precision!r} runs on the lockstep path only; use "
                             f"backend='lockstep' or 'auto' (the scalar path is float64)")
        if batch is not lockstep_softmax.simulate_lockstep:
            raise UsageError(f"precision={precision!r} covers fixed, sigma2q, hybrid, meta and "
                             f"meta-2 on the lockstep path, not {m.name} on this task; use "
                             f"precision='float64'")
        batch = functools.partial(lockstep_softmax.simulate_lockstep, precision=precision)
    out_e = np.empty(runs)
    out_r = np.empty(runs)
    tr = np.empty((layout.N_TRACE, runs, T + 1) if trace else (layout.N_TRACE, 0, 0))
    tv = task.vector()
    # Slices of about SLICE_STEPS agent-steps: Ctrl-C (and SIGTERM) are seen between slices,
    # within about a second, and progress can be reported. A run's numbers depend only on
    # (seed, run id), so slicing changes nothing in the results.
    width = max(1, SLICE_STEPS // max(T, 1))
    t0 = time.perf_counter()
    # auto: a small slice of a softmax model in float64 is faster on the scalar path, and so
    # is a small batch whose lockstep kernel would first have to compile (COLD_SCALAR_STEPS).
    small_to_scalar = (asked == "auto" and batch is lockstep_softmax.simulate_lockstep
                       and precision == "float64")
    cold = {lockstep_softmax.simulate_lockstep: lockstep_softmax._block_loop,
            lockstep_ktd.simulate_lockstep_ktd: lockstep_ktd.simulate_lockstep_ktd}.get(batch)
    if (asked == "auto" and precision == "float64" and cold is not None
            and _cold_steps[0] + runs * T <= COLD_SCALAR_STEPS and not kernel_ready(cold)):
        _cold_steps[0] += runs * T
        batch = None
    for lo in range(0, runs, width):
        hi = min(runs, lo + width)
        tr_slice = tr[:, lo:hi] if trace else tr
        if batch is not None and not (small_to_scalar and hi - lo < SCALAR_BELOW):
            batch(pm[lo:hi], ids[lo:hi], np.uint64(seed), opts, tv, a_star, mu_star, s_idx,
                  s_val, task.n_actions, float(agent.sigma2q_init), out_e[lo:hi],
                  out_r[lo:hi], tr_slice,
                  block_lanes(hi - lo, numba.get_num_threads(), vector=not bandits))
        else:
            scalar.simulate_batch(pm[lo:hi], ids[lo:hi], np.uint64(seed), opts, tv, a_star,
                                  mu_star, s_idx, s_val, len(agent.features), task.n_actions,
                                  float(agent.sigma2q_init), out_e[lo:hi], out_r[lo:hi],
                                  tr_slice)
        if progress is not None:
            progress(hi - lo)
    seconds = time.perf_counter() - t0
    traces = {name: tr[k] for k, name in enumerate(TRACE_FIELDS)} if trace else None
    return SimResult(m.name, runs, T, out_e, out_r, seconds, traces)


def replay_log(
    model: str,
    params: Mapping[str, float] | None,
    actions: np.ndarray,
    thetas: np.ndarray,
    rewards: np.ndarray,
    *,
    task: TaskConfig | None = None,
    agent: AgentOptions | None = None,
) -> dict[str, np.ndarray]:
    """Replay a recorded sequence; row t of each array: after learning from step t.

    ``actions`` are 1-based (as logged); element t is the decision executed at step t
    (element 0, the initial decision, is only used for its log-likelihood).
    Returns the trace columns of :data:`REPLAY_COLUMNS` (``ll_*`` in row t: the
    log-likelihood of the decision executed at step t + 1).
    """
    m = get_model(model)
    task = task or TaskConfig()
    agent = agent or AgentOptions()
    a = np.asarray(actions, dtype=np.int64) - 1
    if a.size and (a.min() < 0 or a.max() >= task.n_actions):
        raise UsageError(f"recorded actions must lie in 1..{task.n_actions}")
    th = np.asarray(thetas, dtype=np.float64)
    r = np.asarray(rewards, dtype=np.float64)
    if not (a.shape == th.shape == r.shape) or a.ndim != 1 or a.size < 1:
        raise UsageError("the recorded actions, parameters and rewards must be equal-length")
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(r))):
        raise UsageError("the recorded parameters and rewards must be finite")
    if task.n_actions > 6:
        raise UsageError("replay traces are laid out for at most 6 actions")
    pm = param_matrix(dict(params or {}), 1)[0]
    s_idx, s_val = sparse_features(agent.features)
    opts = option_vector(m, task, agent, kalman=True)
    out = np.full((a.size, layout.N_REPLAY), np.nan)
    W, vec, sc = scalar.new_state(len(agent.features), task.n_actions, task.grid().size,
                                  float(agent.sigma2q_init), scalar.window_slots(pm, opts))
    tv = task.vector()
    a_star, mu_star = task.schedule_arrays()
    hrng = np.zeros(2, dtype=np.uint64)
    scalar.run_agent(pm, opts, tv, s_idx, s_val, s_idx, s_val, a_star, mu_star, W, vec, sc,
                     hrng, tv.copy(), np.uint64(0), a.size - 1, scalar.REPLAY, a, th, r,
                     np.empty((layout.N_TRACE, 0, 0)), 0, out)
    return {name: out[:, k] for k, name in enumerate(REPLAY_COLUMNS)}


def drive(actions: np.ndarray, thetas: np.ndarray, *, task: TaskConfig | None = None,
          seed: int = 0, run: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Engagement and reward of the task driven by a recorded sequence of decisions."""
    task = task or TaskConfig()
    a = np.asarray(actions, dtype=np.int64) - 1
    th = np.asarray(thetas, dtype=np.float64)
    a_star, mu_star = task.schedule_arrays()
    if a.size - 1 > a_star.size:
        raise UsageError(f"the log has {a.size - 1} steps but the task only {a_star.size}")
    e = np.empty(a.size)
    r = np.empty(a.size)
    opts = option_vector(get_model("fixed"), task, AgentOptions())
    scalar.drive_task(opts, task.vector(), a, th, a_star, mu_star,
                      np.uint64(seed % 2**64), np.uint64(run), e, r)
    return e, r


__all__ = ["N_PARAMS", "AgentOptions", "SimResult", "drive", "replay_log", "simulate"]
