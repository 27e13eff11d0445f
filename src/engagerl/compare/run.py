"""Every agent on every protocol: scores, intervals, P(meta beats X), tables, figures.

Scores (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"): each run of
an agent on a protocol gives one score, its mean engagement over the run (0..10; for the
impulse and noise protocols, the mean over the protocol's conditions, which share their random
numbers). Per protocol and agent: the mean, the interquartile mean (IQM, the mean of the middle
50 % of the runs) with a 95 % percentile-bootstrap interval, and the probability of improvement
P(meta > X) = P(a random run of meta scores above a random run of X, ties counting 1/2), with
a 95 % bootstrap interval over both agents' runs. The aggregate over protocols is the IQM of all
scores with a stratified bootstrap (runs resampled within each protocol). The intervals come
from :func:`scipy.stats.bootstrap` (rliable, the reference implementation, does not import with
this project's pandas 3).

Agents: the kernel models at their ``tuned`` preset on the TCDS protocol and at their
``tuned-headpose`` preset on the head-pose protocols (``engagerl tune``: the same budget for
each; on head pose the learners are held at the ``calibrated`` configuration's values and the
other parameters searched), every one with the TCDS code's sigma rule (``meta_sigma='level'``).
The person and estimator are those of the named configuration (``calibrated``). The deep agents
(extra ``deep``) run every protocol too, with their own budget (``deep_runs`` runs per
condition, each learning from scratch, with the hyperparameters tuned on the TCDS task).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from engagerl.engine import simulate
from engagerl.errors import UsageError
from engagerl.experiments.protocols import (
    impulse_schedule,
    protocol_seed,
    run_impulses,
    run_noise_sweep,
    run_steps,
    step_schedule,
)
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.models import DEFAULTS, MODELS, get_model, preset_params
from engagerl.task import TaskConfig

PROTOCOLS: tuple[str, ...] = ("tcds", "headpose-step", "headpose-impulse", "headpose-noise")
REFERENCE = "meta"
CONFIDENCE = 0.95
N_BOOT = 2000
TABLE_METRICS = ("engagement_mad", "param_mad", "max_deviation", "trials_to_90")
CSV_COLUMNS = ("protocol", "agent", "runs", "mean", "std", "iqm", "iqm_ci_low", "iqm_ci_high",
               "p_meta_beats", "p_ci_low", "p_ci_high", "seconds")


@dataclass(frozen=True)
class CompareSettings:
    """What a comparison runs (constructors only store; :func:`run_compare` checks)."""

    agents: tuple[str, ...]
    protocols: tuple[str, ...] = PROTOCOLS
    runs: int = 100
    """runs per agent and protocol (kernel agents)"""
    seed: int = 0
    quick: bool = False
    """a smoke version: 2 TCDS blocks, 3 impulse durations, 3 noise levels"""
    config: str = "calibrated"
    """the head-pose experiment configuration (engagerl.experiments.configs)"""
    deep_runs: int = 3
    """runs per deep agent (each learns from scratch; minutes per run)"""


@dataclass
class AgentResult:
    """One agent on one protocol: per-run scores, a curve for the figure, Table I-IV rows."""

    protocol: str
    agent: str
    scores: np.ndarray
    curve: np.ndarray
    """engagement per step (runs x steps) of one representative condition"""
    seconds: float
    tables: dict[str, list[dict[str, float]]] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# Statistics.
def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % (scipy.stats.trim_mean, 25 % a side)."""
    from scipy import stats

    return np.asarray(stats.trim_mean(x, 0.25, axis=axis))


def _bootstrap(data: tuple[np.ndarray, ...], statistic: Callable[..., Any], seed: int,
               vectorized: bool) -> tuple[float, float]:
    from scipy import stats

    if any(d.size < 2 for d in data):  # one run: no interval (reported as n/a)
        return math.nan, math.nan
    if all(np.all(d == d.flat[0]) for d in data):  # constant: a zero-width interval
        v = float(statistic(*data)) if not vectorized else float(statistic(*data, axis=-1))
        return v, v
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap(data, statistic, confidence_level=CONFIDENCE, n_resamples=N_BOOT,
                              method="percentile", rng=np.random.default_rng(seed),
                              vectorized=vectorized)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def iqm_interval(x: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the IQM of one agent's runs."""
    return _bootstrap((np.asarray(x, dtype=np.float64),), iqm, seed, True)


def stratified_iqm_interval(groups: Sequence[np.ndarray], seed: int = 0) -> tuple[float, float]:
    """IQM of all scores, 95 % interval with runs resampled within each group (protocol)."""
    def stat(*xs: np.ndarray) -> float:
        return float(iqm(np.concatenate(xs)))

    return _bootstrap(tuple(np.asarray(g, dtype=np.float64) for g in groups), stat, seed, False)


def prob_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) for a random run of each, ties counting 1/2 (the Mann-Whitney U / (n m))."""
    x = np.sort(np.asarray(x, dtype=np.float64))
    y = np.sort(np.asarray(y, dtype=np.float64))
    below = np.searchsorted(y, x, side="left")
    at_or_below = np.searchsorted(y, x, side="right")
    return float((below + 0.5 * (at_or_below - below)).sum() / (x.size * y.size))


def _mean_improvement(*xs: np.ndarray) -> float:
    """Mean over protocols of P(X_k > Y_k): the first half of ``xs`` are X_1.., then Y_1.."""
    k = len(xs) // 2
    return float(np.mean([prob_improvement(xs[i], xs[k + i]) for i in range(k)]))


def prob_improvement_interval(x: np.ndarray, y: np.ndarray, seed: int = 0
                              ) -> tuple[float, float]:
    """95 % bootstrap interval of P(X > Y), each agent's runs resampled on their own."""
    return _bootstrap((np.asarray(x, np.float64), np.asarray(y, np.float64)),
                      prob_improvement, seed, False)


# ---------------------------------------------------------------------------------------
# Agents on protocols.
def preset_for(protocol: str) -> str:
    return "tuned" if protocol == "tcds" else "tuned-headpose"


def kernel_params(agent: str, protocol: str) -> dict[str, float]:
    """An agent's parameters on a protocol: its tuned preset for that task."""
    m = get_model(agent)
    params = preset_params(agent, preset_for(protocol))
    return {k: (v if k in m.uses else DEFAULTS[k]) for k, v in params.items()}


def _experiment(settings: CompareSettings) -> HeadposeExperiment:
    from engagerl.experiments.configs import get_config

    exp = get_config(settings.config)
    if settings.quick:
        exp = exp.with_changes(durations=(1, 5, 10), noise_levels=(0.0, 2.0, 5.0))
    return exp


def _for_agent(exp: HeadposeExperiment, agent: str) -> HeadposeExperiment:
    # The tuning ran every model with the TCDS code's sigma rule (the sweeps have no other).
    return exp.with_changes(model=agent, meta_sigma="level")


def tcds_task(settings: CompareSettings) -> TaskConfig:
    return TaskConfig(blocks=2) if settings.quick else TaskConfig()


def _table_rows(impulses: Mapping[int, Any], seed: int) -> dict[str, list[dict[str, float]]]:
    from engagerl.experiments.tables import measured_tables

    tables = measured_tables(impulses, seed=seed, n_resamples=N_BOOT)
    out: dict[str, list[dict[str, float]]] = {}
    for key, rows in tables.items():
        out[key] = [{"duration": r.duration, **r.summary.as_dict(), "censored": r.censored}
                    for r in rows]
    return out


def _deep_headpose(agent: str, protocol: str, settings: CompareSettings,
                   exp: HeadposeExperiment) -> AgentResult:
    """A deep agent on a head-pose protocol: each condition (the step schedule; each impulse
    duration; each noise level) is ``deep_runs`` runs learning from scratch on the head-pose
    environment, the conditions on common seeds; scored as the kernel agents are (the mean
    engagement after each trial, averaged over the conditions)."""
    from engagerl.deep import run_online

    t0 = time.perf_counter()
    conditions: list[tuple[np.ndarray, float | None]]
    if protocol == "headpose-step":
        conditions = [(step_schedule(exp.step_period, exp.step_count, exp.mu_base,
                                     exp.mu_perturbed), None)]
    elif protocol == "headpose-impulse":
        conditions = [(impulse_schedule(exp.trials, exp.onset, d, exp.mu_base,
                                        exp.mu_perturbed), None) for d in exp.durations]
    elif protocol == "headpose-noise":
        mu = impulse_schedule(exp.trials, exp.onset, exp.noise_duration, exp.mu_base,
                              exp.mu_perturbed)
        conditions = [(mu, float(level)) for level in exp.noise_levels]
    else:
        raise UsageError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    seed = protocol_seed(settings.seed, f"compare-{protocol}")
    per_condition = []
    for mu, sigma_n in conditions:
        e = run_online(agent, exp.task_settings(mu, sigma_n=sigma_n), steps=len(mu),
                       runs=settings.deep_runs, seed=seed)
        per_condition.append(e)
    scores = np.mean([e.mean(axis=1) for e in per_condition], axis=0)
    # The curve of the last condition (the longest impulse, the largest noise), as the kernel
    # agents' results show.
    return AgentResult(protocol, agent, scores, per_condition[-1], time.perf_counter() - t0)


def run_agent(agent: str, protocol: str, settings: CompareSettings,
              exp: HeadposeExperiment) -> AgentResult:
    """One agent on one protocol."""
    t0 = time.perf_counter()
    runs, seed = settings.runs, settings.seed
    if agent not in MODELS and protocol != "tcds":
        return _deep_headpose(agent, protocol, settings, exp)
    if agent not in MODELS:  # a deep agent on the TCDS task
        from engagerl.deep import run_online

        task = tcds_task(settings)
        kwargs = {"blocks": task.blocks}
        e = run_online(agent, kwargs, steps=task.steps, runs=settings.deep_runs,
                       seed=protocol_seed(seed, "compare-tcds"))
        # Scored as the kernel agents are: the mean over the starting engagement and the
        # engagement after each of the run's steps (5001 values).
        mean = (task.e0 + e.sum(axis=1)) / (e.shape[1] + 1)
        return AgentResult(protocol, agent, mean, e, time.perf_counter() - t0)
    if protocol == "tcds":
        res = simulate(agent, kernel_params(agent, protocol), runs=runs,
                       seed=protocol_seed(seed, "compare-tcds"), task=tcds_task(settings),
                       trace=True)
        assert res.trace is not None
        e = res.trace["engagement"]
        return AgentResult(protocol, agent, res.mean_engagement.copy(), e[:, 1:],
                           time.perf_counter() - t0)
    ea = _for_agent(exp, agent)
    params = kernel_params(agent, protocol)
    if protocol == "headpose-step":
        st = run_steps(ea, runs=runs, seed=seed, params=params, protocol="compare-steps")
        e = st.engagement[:, 1:]
        return AgentResult(protocol, agent, e.mean(axis=1), e, time.perf_counter() - t0)
    if protocol == "headpose-impulse":
        imp = run_impulses(ea, ea.durations, runs=runs, seed=seed, params=params,
                           protocol="compare-impulse")
        scores = np.mean([r.engagement[:, 1:].mean(axis=1) for r in imp.values()], axis=0)
        curve = imp[max(imp)].engagement[:, 1:]
        return AgentResult(protocol, agent, scores, curve, time.perf_counter() - t0,
                           _table_rows(imp, seed))
    if protocol == "headpose-noise":
        noise = run_noise_sweep(ea, ea.noise_levels, runs=runs, seed=seed, params=params)
        scores = np.mean([r.engagement[:, 1:].mean(axis=1) for r in noise.values()], axis=0)
        curve = noise[max(noise)].engagement[:, 1:]
        return AgentResult(protocol, agent, scores, curve, time.perf_counter() - t0)
    raise UsageError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")


# ---------------------------------------------------------------------------------------
# The whole comparison.
@dataclass
class Comparison:
    settings: CompareSettings
    results: dict[str, dict[str, AgentResult]]
    """protocol -> agent -> result"""
    seconds: float = 0.0

    def rows(self) -> list[dict[str, Any]]:
        """One row per protocol and agent, then the aggregate over protocols ('all')."""
        out: list[dict[str, Any]] = []
        seed = self.settings.seed
        for k, (protocol, by_agent) in enumerate(self.results.items()):
            ref = by_agent.get(REFERENCE)
            for j, (agent, r) in enumerate(by_agent.items()):
                lo, hi = iqm_interval(r.scores, seed + 1000 * k + j)
                p = plo = phi = math.nan
                if ref is not None and agent != REFERENCE:
                    p = prob_improvement(ref.scores, r.scores)
                    plo, phi = prob_improvement_interval(ref.scores, r.scores,
                                                         seed + 1000 * k + j + 500)
                out.append({"protocol": protocol, "agent": agent, "runs": r.scores.size,
                            "mean": float(r.scores.mean()),
                            "std": float(r.scores.std(ddof=1)) if r.scores.size > 1 else 0.0,
                            "iqm": float(iqm(r.scores)), "iqm_ci_low": lo, "iqm_ci_high": hi,
                            "p_meta_beats": p, "p_ci_low": plo, "p_ci_high": phi,
                            "seconds": r.seconds})
        if len(self.results) > 1:
            agents = [a for a in self.settings.agents
                      if all(a in by for by in self.results.values())]
            for j, agent in enumerate(agents):
                groups = [by[agent].scores for by in self.results.values()]
                allx = np.concatenate(groups)
                lo, hi = stratified_iqm_interval(groups, seed + 90_000 + j)
                p = plo = phi = math.nan
                if agent != REFERENCE and REFERENCE in agents:
                    refs = [by[REFERENCE].scores for by in self.results.values()]
                    p = float(np.mean([prob_improvement(a, b) for a, b in
                                       zip(refs, groups, strict=True)]))
                    plo, phi = _bootstrap((*refs, *groups), _mean_improvement,
                                          seed + 95_000 + j, False)
                out.append({"protocol": "all", "agent": agent, "runs": allx.size,
                            "mean": float(allx.mean()), "std": float(allx.std(ddof=1)),
                            "iqm": float(iqm(allx)), "iqm_ci_low": lo, "iqm_ci_high": hi,
                            "p_meta_beats": p, "p_ci_low": plo, "p_ci_high": phi,
                            "seconds": sum(by[agent].seconds for by in self.results.values())})
        return out


def resolve_agents(names: Sequence[str] | None) -> tuple[str, ...]:
    """Check agent names; default: every kernel model. Deep agents need the extra."""
    from engagerl.deep import DEEP_AGENTS, missing

    if not names:
        return tuple(MODELS)
    valid = (*MODELS, *DEEP_AGENTS)
    bad = [n for n in names if n not in valid]
    if bad:
        raise UsageError(f"unknown agent(s) {', '.join(map(repr, bad))}; valid: "
                         f"{', '.join(valid)}")
    if len(set(names)) != len(names):
        raise UsageError("--agents names an agent twice")
    deep = [n for n in names if n in DEEP_AGENTS]
    reason = missing()
    if deep and reason is not None:
        raise UsageError(f"--agents {', '.join(deep)}: {reason}")
    return tuple(names)


QUICK_WARNING = ("a quick comparison (--quick: 2 TCDS blocks, 3 impulse durations, 3 noise "
                 "levels, 10 runs): a smoke test whose headline may differ from, even reverse, "
                 "the full comparison's; run without --quick for figures to quote")
"""Said on the terminal and in the report's first line: a quick run's ranking is not the full
one's (the TCDS ranking of meta against the bandits reversed in one such run)."""


def run_compare(settings: CompareSettings, *, progress: bool = False,
                note: Callable[[str], None] | None = None) -> Comparison:
    """Run every agent on every protocol (the reference `meta` first where it is named);
    ``note`` is told, once the settings are checked, that a quick run is only a smoke test."""
    if settings.runs < 2:
        raise UsageError(f"--runs={settings.runs}: the intervals need at least 2 runs")
    if settings.deep_runs < 1:
        raise UsageError("--deep-runs must be >= 1")
    bad = [p for p in settings.protocols if p not in PROTOCOLS]
    if bad or not settings.protocols:
        raise UsageError(f"unknown protocol(s) {', '.join(map(repr, bad))}; valid: "
                         f"{', '.join(PROTOCOLS)}")
    from engagerl.models import tuned_presets

    for preset in dict.fromkeys(preset_for(p) for p in settings.protocols):
        tuned = tuned_presets(preset)
        untuned = [a for a in settings.agents if a in MODELS and a not in tuned]
        if untuned:
            task = "tcds" if preset == "tuned" else "headpose"
            raise UsageError(f"no {preset!r} preset for {', '.join(untuned)}; run engagerl "
                             f"tune --task {task} --models {','.join(untuned)} first")
    exp = _experiment(settings)
    if settings.quick and note is not None:
        note(f"warning: {QUICK_WARNING}")
    jobs = [(p, a) for p in settings.protocols for a in settings.agents]
    t0 = time.perf_counter()
    results: dict[str, dict[str, AgentResult]] = {p: {} for p in settings.protocols}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="agent", desc="compare")
    try:
        for p, a in jobs:
            if bar is not None:
                bar.set_postfix_str(f"{p}: {a}")
            results[p][a] = run_agent(a, p, settings, exp)
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
    return Comparison(settings, results, time.perf_counter() - t0)


def settings_dict(settings: CompareSettings) -> dict[str, Any]:
    d = asdict(settings)
    d["agents"] = list(settings.agents)
    d["protocols"] = list(settings.protocols)
    return d


def manifest(cmp: Comparison, command: str) -> dict[str, Any]:
    """What was run: the settings, each agent's parameters, seeds and times."""
    import engagerl

    return {
        "command": command,
        "engagerl": engagerl.__version__,
        "settings": settings_dict(cmp.settings),
        "seconds": round(cmp.seconds, 2),
        "params": {p: {a: kernel_params(a, p) for a in cmp.settings.agents if a in MODELS}
                   for p in cmp.settings.protocols},
        "headpose_config": _experiment(cmp.settings).describe(),
    }


def to_json(obj: Any) -> str:
    return json.dumps(obj, indent=1, default=float)
