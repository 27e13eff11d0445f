"""The protocols of the seed paper: schedules of mu*, and the batched runs behind each artefact.

* step changes of mu* every ``step_period`` trials, 5 -> 10 -> 5 ... (Figs. 2-3);
* an impulse: mu* = 10 for D trials after ``onset`` trials at 5 (Fig. 4, Tables I-IV, Fig. 5);
* the noise sweep: a 1-trial impulse under each head-pose noise level sigma_n (Fig. 6);
* the TCDS task of Section III.A for three models (Fig. 1).

Random numbers: each protocol draws from its own seed (derived from the user's seed and the
protocol's name); within a protocol every condition (each duration, each noise level) reuses the
same seed and run ids, so the conditions are compared on common random numbers: run i of D = 1
and run i of D = 10 are the same person and agent up to the perturbation.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from engagerl.engine import SimResult, simulate
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.metrics import (
    E_MAX,
    RECOVERY_FRACTION,
    PerturbationWindow,
    perturbation_metrics,
    trials_to_recover,
)
from engagerl.models import preset_params
from engagerl.task import TaskConfig

TRACE_KEYS = ("engagement", "e_hat", "param", "beta", "sigma")


def protocol_seed(seed: int, protocol: str) -> int:
    """A seed of its own for each protocol, derived from the user's seed."""
    return (int(seed) * 1_000_003 + zlib.crc32(protocol.encode())) % 2**63


# ---------------------------------------------------------------------------------------
# Schedules (one mu* per trial; trial t is element t - 1).
def impulse_schedule(trials: int, onset: int, duration: int, base: float, level: float
                     ) -> np.ndarray:
    """mu* = level on trials onset+1 .. onset+duration, base elsewhere."""
    if onset < 0 or duration < 0 or onset + duration > trials:
        raise ValueError(f"an impulse of {duration} trials after {onset} does not fit in "
                         f"{trials} trials")
    mu = np.full(trials, float(base))
    mu[onset: onset + duration] = level
    return mu


def step_schedule(period: int, count: int, base: float, level: float) -> np.ndarray:
    """mu* = base, level, base, ... for ``count`` periods of ``period`` trials."""
    return np.repeat(np.where(np.arange(count) % 2 == 0, float(base), float(level)), period)


# ---------------------------------------------------------------------------------------
# Runs.
@dataclass
class TraceStats:
    """Mean and standard deviation over runs of each traced quantity (for the figures)."""

    mean: dict[str, np.ndarray]
    std: dict[str, np.ndarray]

    @classmethod
    def of(cls, trace: Mapping[str, np.ndarray]) -> TraceStats:
        mean = {k: trace[k].mean(axis=0) for k in TRACE_KEYS}
        std = {k: (trace[k].std(axis=0, ddof=1) if trace[k].shape[0] > 1
                   else np.zeros(trace[k].shape[1])) for k in TRACE_KEYS}
        return cls(mean, std)


class _TraceView:
    """Per-trial summaries of a result's ``trace``, computed once (``_stats`` caches them)."""

    trace: dict[str, np.ndarray]
    _stats: TraceStats | None

    @property
    def stats(self) -> TraceStats:
        if self._stats is None:
            self._stats = TraceStats.of(self.trace)
        return self._stats

    @property
    def engagement(self) -> np.ndarray:
        return self.trace["engagement"]


@dataclass
class ImpulseResult(_TraceView):
    """One impulse condition: per-run metrics and traces (runs x (trials + 1))."""

    duration: int
    sigma_n: float
    mu_star: np.ndarray
    metrics: dict[str, np.ndarray]
    trace: dict[str, np.ndarray]
    _stats: TraceStats | None = field(default=None, repr=False)

    def subset(self, runs: slice) -> ImpulseResult:
        """The same condition restricted to some runs (one agent of a calibration batch)."""
        return ImpulseResult(self.duration, self.sigma_n, self.mu_star,
                             {k: v[runs] for k, v in self.metrics.items()},
                             {k: v[runs] for k, v in self.trace.items()})


def simulate_headpose(exp: HeadposeExperiment, mu_star: np.ndarray, *, runs: int, seed: int,
                      sigma_n: float | None = None,
                      params: Mapping[str, object] | None = None,
                      run_ids: np.ndarray | None = None) -> SimResult:
    """Runs of the experiment's model on the head-pose task with the given mu* schedule."""
    task = exp.task(mu_star, sigma_n=sigma_n)
    return simulate(exp.model, params if params is not None else exp.params(), runs=runs,
                    seed=seed, task=task, trace=True, run_ids=run_ids,
                    agent=exp.agent_options())


def recovery_reading(reading: str, engagement: np.ndarray, e_hat: np.ndarray,
                     win: PerturbationWindow) -> tuple[np.ndarray, np.ndarray]:
    """Table IV under another reading of "recover to 90 % of its maximal value" (trials after
    the perturbation's last trial, censored runs): 'pre-level' (the real e back at 90 % of the
    run's own e after trial ``onset``, the last unperturbed one) or 'estimate' (the robot's
    estimate e_hat back at 0.9 e_max)."""
    if reading == "estimate":
        return trials_to_recover(e_hat[..., win.end: win.last + 1], RECOVERY_FRACTION * E_MAX)
    if reading == "pre-level":
        # e >= 0.9 e_pre, read as e / e_pre >= 0.9 (e_pre > 0: engagement starts above 0 and
        # the dynamics only approach 0)
        pre = np.maximum(engagement[..., win.onset: win.onset + 1], 1e-300)
        return trials_to_recover(engagement[..., win.end: win.last + 1] / pre,
                                 RECOVERY_FRACTION)
    raise ValueError(f"unknown recovery reading {reading!r}")


def run_impulses(exp: HeadposeExperiment, durations: Sequence[int], *, runs: int, seed: int,
                 sigma_n: float | None = None, params: Mapping[str, object] | None = None,
                 run_ids: np.ndarray | None = None, protocol: str = "impulse"
                 ) -> dict[int, ImpulseResult]:
    """Each impulse duration on common random numbers; the metrics of Tables I-IV per run.

    ``params`` (one value or one per run) and ``run_ids`` let a calibration batch several
    agents in one call.
    """
    s = protocol_seed(seed, protocol)
    out: dict[int, ImpulseResult] = {}
    for d in durations:
        mu = impulse_schedule(exp.trials, exp.onset, d, exp.mu_base, exp.mu_perturbed)
        res = simulate_headpose(exp, mu, runs=runs, seed=s, sigma_n=sigma_n, params=params,
                                run_ids=run_ids)
        assert res.trace is not None
        win = PerturbationWindow(exp.onset, d, exp.window)
        met = perturbation_metrics(res.trace["engagement"], res.trace["param"], win, exp.mu_base)
        if exp.recovery != "nine":
            met["trials_to_90"], met["censored"] = recovery_reading(
                exp.recovery, res.trace["engagement"], res.trace["e_hat"], win)
        noise = float(exp.task(mu[:1], sigma_n=sigma_n).sigma_n)
        out[d] = ImpulseResult(d, noise, mu, met, {k: res.trace[k] for k in TRACE_KEYS})
    return out


def run_noise_sweep(exp: HeadposeExperiment, levels: Sequence[float], *, runs: int, seed: int,
                    params: Mapping[str, object] | None = None,
                    run_ids: np.ndarray | None = None) -> dict[float, ImpulseResult]:
    """A ``noise_duration``-trial impulse under each measurement noise level (Fig. 6)."""
    out: dict[float, ImpulseResult] = {}
    for level in levels:
        res = run_impulses(exp, [exp.noise_duration], runs=runs, seed=seed, sigma_n=level,
                           params=params, run_ids=run_ids, protocol="noise")
        out[float(level)] = res[exp.noise_duration]
    return out


@dataclass
class StepResult(_TraceView):
    """The step-change protocol: the schedule and the per-run traces."""

    mu_star: np.ndarray
    trace: dict[str, np.ndarray]
    _stats: TraceStats | None = field(default=None, repr=False)


    @property
    def first_run(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.trace.items()}

    def subset(self, runs: slice) -> StepResult:
        return StepResult(self.mu_star, {k: v[runs] for k, v in self.trace.items()})


def run_steps(exp: HeadposeExperiment, *, runs: int, seed: int, count: int | None = None,
              protocol: str = "steps", params: Mapping[str, object] | None = None,
              run_ids: np.ndarray | None = None) -> StepResult:
    """Step changes of mu* every ``step_period`` trials (Fig. 3; Fig. 2 with count 2, 1 run)."""
    mu = step_schedule(exp.step_period, count or exp.step_count, exp.mu_base, exp.mu_perturbed)
    res = simulate_headpose(exp, mu, runs=runs, seed=protocol_seed(seed, protocol),
                            params=params, run_ids=run_ids)
    assert res.trace is not None
    return StepResult(mu, {k: res.trace[k] for k in TRACE_KEYS})


TCDS_MODELS = ("meta", "fixed", "kalman-ql")


@dataclass
class TcdsResult:
    """Fig. 1: the TCDS task for each model (preset ``tcds-best``)."""

    task: TaskConfig
    traces: dict[str, dict[str, np.ndarray]]
    stats: dict[str, TraceStats]


def run_tcds(*, runs: int, seed: int, models: Sequence[str] = TCDS_MODELS,
             task: TaskConfig | None = None, preset: str = "tcds-best") -> TcdsResult:
    """The models of Fig. 1 on the TCDS task of Section III.A (true engagement as reward)."""
    task = task or TaskConfig()
    traces: dict[str, dict[str, np.ndarray]] = {}
    stats: dict[str, TraceStats] = {}
    for m in models:
        res = simulate(m, preset_params(m, preset), runs=runs, seed=protocol_seed(seed, "tcds"),
                       task=task, trace=True)
        assert res.trace is not None
        traces[m] = res.trace
        stats[m] = TraceStats.of(res.trace)
    return TcdsResult(task, traces, stats)
