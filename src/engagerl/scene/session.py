"""The online agent in the scene: sessions of the reproduction's protocols, and Tables I-IV.

A session runs :class:`engagerl.agent.OnlineAgent` in a loop with :class:`~engagerl.scene.sim.
Interaction`: decide, execute the gesture in the scene, read the head, reward, learn. The
protocols and the named experiment configurations are the reproduction's
(:mod:`engagerl.experiments`): ``step`` (mu* steps every ``step_period`` trials), ``impulse``
(mu* doubled for D trials after ``onset``) and ``noise`` (a ``noise_duration``-trial impulse under a
given measurement noise sigma_n).

Random streams: the agent and the person have separate seeds, both derived from the session's
seed and run number (:func:`run_seeds`), so run i of a batch is the same whatever else is run.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engagerl.agent import Decision, OnlineAgent
from engagerl.errors import UsageError
from engagerl.experiments.protocols import (
    TRACE_KEYS,
    ImpulseResult,
    impulse_schedule,
    protocol_seed,
    step_schedule,
)
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.limits import check_memory
from engagerl.metrics import PerturbationWindow, perturbation_metrics
from engagerl.scene.sim import Interaction, SceneSettings, TrialRecord
from engagerl.task import TaskConfig

PROTOCOLS = ("step", "impulse", "noise")

TRIAL_COLUMNS = ("trial", "prev_action", "prev_param", "reward", "engagement", "e_hat",
                 "a_star", "mu_star", "msd", "h_hat", "beta", "sigma", "action", "param")
"""Columns of ``trials.csv``. Row 0 is the state before the first trial (``prev_*``: the first
decision, reward 0); row t >= 1 is trial t: ``prev_action``/``prev_param`` the decision executed
at trial t, ``reward`` its reward, ``engagement``/``e_hat`` after it, ``action``/``param`` the
next decision. ``prev_action, prev_param, reward`` are what ``engagerl replay --log`` reads."""


def run_seeds(seed: int, run: int) -> tuple[int, int]:
    """(agent seed, person seed) of run ``run``: independent streams from one session seed."""
    agent, person = np.random.SeedSequence([int(seed), int(run)]).generate_state(2, np.uint64)
    return int(agent) >> 1, int(person) >> 1


TRIAL_BYTES = 1024
"""Memory one trial of a session takes (its schedule entries, its row of the session's columns
as Python floats and as the written arrays: about 0.6 KiB), for the size check."""


def protocol_schedule(exp: HeadposeExperiment, protocol: str, *, trials: int | None = None,
                      duration: int | None = None) -> np.ndarray:
    """mu* of each trial for a protocol of the experiment (the reproduction's schedules)."""
    if protocol not in PROTOCOLS:
        raise UsageError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    if trials is not None and trials < 1:
        raise UsageError("--trials must be >= 1")
    if trials is not None:  # by arithmetic, before a schedule, a scene or a row is made
        check_memory(trials * TRIAL_BYTES, f"--trials {trials}", hint="run fewer trials")
    if protocol == "step":
        n = trials or exp.step_period * exp.step_count
        count = max(2, math.ceil(n / exp.step_period))
        return step_schedule(exp.step_period, count, exp.mu_base, exp.mu_perturbed)[:n]
    d = exp.noise_duration if protocol == "noise" else (
        duration if duration is not None else max(exp.figure_durations))
    if d < 1:
        raise UsageError("--duration must be >= 1 trial")
    n = trials or exp.trials
    if exp.onset + d > n:
        raise UsageError(f"the {protocol} protocol perturbs trials {exp.onset + 1}.."
                         f"{exp.onset + d}; --trials {n} is too few (give at least "
                         f"{exp.onset + d})")
    return impulse_schedule(n, exp.onset, d, exp.mu_base, exp.mu_perturbed)


def agent_params(model: str, exp: HeadposeExperiment) -> dict[str, float]:
    """The experiment's parameters that the model reads."""
    return dict(exp.agent_spec(model=model).params)


def make_agent(model: str, exp: HeadposeExperiment, task: TaskConfig, seed: int) -> OnlineAgent:
    """The experiment's agent (its parameters and sigma rule) for the task's action space."""
    return OnlineAgent(exp.agent_spec(task, model=model, seed=seed))


@dataclass
class SceneRun:
    """One run in the scene: the agent, the interaction, and the rows recorded so far."""

    agent: OnlineAgent
    interaction: Interaction
    rows: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in TRIAL_COLUMNS})
    _next: Decision | None = field(default=None, repr=False)

    @classmethod
    def start(cls, model: str, exp: HeadposeExperiment, task: TaskConfig,
              settings: SceneSettings, *, seed: int, run: int = 0) -> SceneRun:
        agent_seed, person_seed = run_seeds(seed, run)
        inter = Interaction(task, settings, seed=person_seed)
        agent = make_agent(model, exp, inter.task, agent_seed)
        s = cls(agent, inter)
        d = agent.act()
        s._record(0, d.action, d.param, 0.0, inter.engagement, inter.estimator.e_hat,
                  *inter.optimum(1), math.nan, math.nan, agent.beta, agent.sigma, d.action,
                  d.param)
        s._next = d
        return s

    def _record(self, *values: float) -> None:
        for c, v in zip(TRIAL_COLUMNS, values, strict=True):
            self.rows[c].append(v)

    @property
    def trials_done(self) -> int:
        return self.interaction.t

    def step(self, on_frame: Callable[[int], None] | None = None, frame_every: int = 0
             ) -> TrialRecord:
        """One trial: execute the pending decision, learn from its reward, decide again."""
        d = self._next
        assert d is not None, "start a session with SceneRun.start"
        rec = self.interaction.trial(d.action, d.param, on_frame, frame_every)
        nd = self.agent.learn(rec.reward)
        self._record(rec.trial, rec.action, rec.param, rec.reward, rec.engagement, rec.e_hat,
                     rec.a_star, rec.mu_star, rec.msd, rec.h_hat, self.agent.beta,
                     self.agent.sigma, nd.action, nd.param)
        self._next = nd
        return rec

    @property
    def pending(self) -> tuple[int, float]:
        """The decision the next trial executes (action 1-based, theta)."""
        assert self._next is not None, "start a session with SceneRun.start"
        return self._next.action, self._next.param

    def columns(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for c, v in self.rows.items():
            a = np.asarray(v)
            if c in ("trial", "prev_action", "a_star", "action"):
                a = a.astype(np.int64)
            out[c] = a
        return out

    def fork(self) -> SceneRun:
        """An independent copy (the same person, agent and scene state from here on)."""
        return copy.deepcopy(self)


def trace_of(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A session's columns as one run of the engine's trace layout (``T + 1`` values).

    ``engagement[t]``/``e_hat[t]``: after trial t (0: initial); ``param[t]``, ``beta[t]``,
    ``sigma[t]``: the decision taken after trial t, executed at trial t + 1.
    """
    return {"engagement": columns["engagement"], "e_hat": columns["e_hat"],
            "param": columns["param"], "beta": columns["beta"], "sigma": columns["sigma"]}


def _impulse_run(model: str, exp: HeadposeExperiment, durations: Sequence[int], seed: int,
                 run: int, settings: SceneSettings, sigma_n: float | None
                 ) -> dict[int, dict[str, np.ndarray]]:
    """Run ``run`` of :func:`scene_impulses`: its trace for every duration (common numbers).

    Everything random in it comes from the (seed, run) streams of :func:`run_seeds`, so its
    result is the same in whichever process, and after whichever other runs, it is computed.
    """
    mu0 = impulse_schedule(exp.trials, exp.onset, 0, exp.mu_base, exp.mu_perturbed)
    warm = SceneRun.start(model, exp, exp.task(mu0, sigma_n=sigma_n), settings, seed=seed,
                         run=run)
    for _ in range(exp.onset):
        warm.step()
    out: dict[int, dict[str, np.ndarray]] = {}
    for d in durations:
        mu = impulse_schedule(exp.trials, exp.onset, d, exp.mu_base, exp.mu_perturbed)
        branch = warm.fork()
        branch.interaction.set_schedule(exp.task(mu, sigma_n=sigma_n))
        while branch.trials_done < exp.trials:
            branch.step()
        out[d] = trace_of(branch.columns())
    return out


def _runs_in_workers(job: Callable[..., Any], args: tuple[Any, ...], runs: int, workers: int
                     ) -> Iterator[tuple[int, Any]]:
    """(run, job(*args, run)) for every run, in the order they finish, from worker processes.

    Spawned processes (the OpenMP layer of numba is not fork-safe), one thread each. Ctrl-C
    (or SIGTERM, which ``engagerl`` turns into the same unwinding) stops the workers at once.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from engagerl.workers import stop_pool, worker_init

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=worker_init, initargs=(os.getpid(),))
    graceful = False
    todo = iter(range(runs))
    pending: dict[Any, int] = {}

    def fill() -> None:  # two runs queued per worker: memory and a stop stay bounded by that
        for r in todo:
            pending[pool.submit(job, *args, r)] = r
            if len(pending) >= 2 * workers:
                break

    try:
        fill()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=lambda f: pending[f]):
                r = pending.pop(f)
                try:
                    res = f.result()
                except BrokenProcessPool:
                    raise UsageError(f"a scene worker process died during run {r} (out of "
                                     "memory? killed?); try fewer --workers") from None
                yield r, res
            fill()
        graceful = True
    finally:
        stop_pool(pool, graceful=graceful)


def scene_impulses(exp: HeadposeExperiment, durations: Sequence[int], *, runs: int, seed: int,
                   settings: SceneSettings, model: str | None = None,
                   sigma_n: float | None = None, protocol: str = "impulse",
                   progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
                   workers: int = 1) -> dict[int, ImpulseResult]:
    """Each impulse duration in the scene on common random numbers (Tables I-IV's metrics).

    As in :func:`engagerl.experiments.protocols.run_impulses`, every duration reuses each
    run's seeds, so the ``onset`` trials before the perturbation are the same for all
    durations: each run plays them once and is then forked (state, random streams and scene
    copied) into one continuation per duration. The result equals running every duration from
    the start.

    ``workers`` > 1 runs the runs in that many worker processes; each run depends only on
    (seed, run), and the traces are stacked in run order, so the result is the same bit for
    bit whatever the number of workers. ``progress`` wraps the runs as they finish.
    """
    model = model or exp.model
    if workers < 1:
        raise UsageError(f"--workers={workers} must be >= 1")
    s = protocol_seed(seed, protocol)
    mu0 = impulse_schedule(exp.trials, exp.onset, 0, exp.mu_base, exp.mu_perturbed)
    base_task = exp.task(mu0, sigma_n=sigma_n)
    ds = list(durations)
    by_run: dict[int, dict[int, dict[str, np.ndarray]]] = {}

    def finished() -> Iterator[int]:
        if workers == 1 or runs == 1:
            for r in range(runs):
                by_run[r] = _impulse_run(model, exp, ds, s, r, settings, sigma_n)
                yield r
        else:
            job = functools.partial(_impulse_run_at, (model, _plain(exp), ds, s, settings,
                                                      sigma_n))
            for r, res in _runs_in_workers(job, (), runs, min(workers, runs)):
                by_run[r] = res
                yield r

    it: Iterable[int] = finished()
    if progress is not None:
        it = progress(it)
    for _ in it:
        pass
    out: dict[int, ImpulseResult] = {}
    for d in ds:
        mu = impulse_schedule(exp.trials, exp.onset, d, exp.mu_base, exp.mu_perturbed)
        trace = {k: np.vstack([by_run[r][d][k] for r in range(runs)]) for k in TRACE_KEYS}
        win = PerturbationWindow(exp.onset, d, exp.window)
        met = perturbation_metrics(trace["engagement"], trace["param"], win, exp.mu_base)
        noise = float(base_task.sigma_n)
        out[d] = ImpulseResult(d, noise, mu, met, trace)
    return out


def _plain(exp: HeadposeExperiment) -> dict[str, Any]:
    """The experiment's fields as picklable data (its mappings are read-only proxies)."""
    out = {f.name: getattr(exp, f.name) for f in dataclasses.fields(exp)}
    out["agent"], out["person"] = dict(exp.agent), dict(exp.person)
    return out


def _impulse_run_at(args: tuple[Any, ...], run: int) -> dict[int, dict[str, np.ndarray]]:
    """A worker process's job: run ``run`` of :func:`scene_impulses`."""
    model, exp, ds, s, settings, sigma_n = args
    return _impulse_run(model, HeadposeExperiment(**exp), ds, s, run, settings, sigma_n)
