"""Fitting the open settings of the head-pose experiments to the paper's Tables I-IV.

``engagerl calibrate`` runs this module: a random search over a declared space of open settings
(person, estimator, agent, protocol; :data:`SEARCH_SPACE`), then an evolutionary refinement of the
best candidates with more runs. Every candidate is scored by :func:`~engagerl.experiments.tables.
score_means` on the means of the 40 table cells (Tables I-IV x durations 1..10): how many lie inside
the paper's interquartile range, and a smooth loss outside it. Those cells (and the claims below)
are the fit's targets: a reproduction scored on them is scored on what was fitted, whatever its
seed. The seeds of the search are not the reproduction's, so only its random streams are new
(``engagerl reproduce --seeds`` shows how much of a score is the seed).

The paper's claims about the head-pose experiments (C4-C8, and C9h: claim C9 read on the step
changes of Fig. 3; :mod:`~engagerl.experiments.claims`) are checked on every candidate too: a
candidate gains ``CLAIM_WEIGHT`` points per claim that holds, beside one point per table mean
inside the IQR, so that a fit of the tables that loses the paper's qualitative findings does not
win.

Meta-learning stays on. The agent's meta-learning is searched in coordinates that keep it active
(:data:`META_COORDINATES`): ``tau1``, the ratio ``tau_ratio = tau2 / tau1`` in [2, 100] (with tau2
= 1 the long-term average equals the short-term one and m1 never moves; with tau2 close to tau1
they barely differ), ``meta_drive = mu * tau2`` (r_long and m1 both start at 0 and m1 moves by mu
(r_short - r_long) with r_long already updated, which is (tau2 - 1) times r_long's step, so ``m1 =
mu * (tau2 - 1) * r_long`` exactly and beta = 2 + meta_drive (1 - 1/tau2) r_long, about 2 +
meta_drive * r_long for tau2 >> 1) and ``sigma_drive = gain * mu * tau2`` (sigma about 20 / (1 + 19
exp(sigma_drive * r_long)) in the same sense), each over a range where a change of the long-term
reward of a few tenths moves beta and sigma visibly. With the seed paper's Eq. 8 read literally
(``rule.meta_sigma = 'eq8'``: sigma from the trend mu (r_short - r_long) rather than from the
accumulated m1), ``sigma_drive = gain * mu`` (sigma = 20 / (1 + 19 exp(sigma_drive * (r_short -
r_long)))). The final selection prefers validated candidates on which C9h holds
(:attr:`Evaluated.meta_active`).

Candidates that share their person and protocol settings are evaluated in one batched call (the
agent's parameters vary per run), on common random numbers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.experiments.claims import ClaimCheck, headpose_claims
from engagerl.experiments.protocols import run_impulses, run_noise_sweep, run_steps
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.experiments.tables import METRIC_KEYS, TableScore, score_means
from engagerl.io import atomic_open, write_csv_atomic
from engagerl.models import DEFAULTS

CLAIM_WEIGHT = 4
"""points per head-pose claim that holds (a table cell inside the IQR scores 1)"""
SHORTFALL_WEIGHT = 5.0
"""weight of the claims' shortfalls beside the tables' loss"""
NOISE_LEVELS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
"""noise levels of the sweep behind claim C8 during the calibration (fewer than Fig. 6)"""

Candidate = dict[str, Any]
"""Flat settings: ``person.<TaskConfig field>``, ``agent.<parameter>``, ``protocol.<field>``."""


@dataclass(frozen=True)
class Dimension:
    """One open setting and the values the search may give it."""

    name: str
    kind: str
    """'log' or 'linear' (a float in [low, high]), 'choice' (one of ``choices``)"""
    low: float = 0.0
    high: float = 0.0
    choices: tuple[Any, ...] = ()
    why: str = ""

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "choice":
            return self.choices[int(rng.integers(len(self.choices)))]
        if self.kind == "log":
            return float(np.exp(rng.uniform(np.log(self.low), np.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def mutate(self, value: Any, rng: np.random.Generator, scale: float) -> Any:
        if self.kind == "choice":
            return self.draw(rng) if rng.random() < 0.5 * scale else value
        if self.kind == "log":
            x = float(value) * math.exp(scale * rng.normal())
        else:
            x = float(value) + scale * (self.high - self.low) * rng.normal()
        return float(min(max(x, self.low), self.high))

    @property
    def group(self) -> str:
        return self.name.split(".", 1)[0]


SEARCH_SPACE: tuple[Dimension, ...] = (
    # The person and the estimator (docs/model.md#open-choices: no published code).
    Dimension("person.width", "log", 0.8, 5.0,
              why="width w of H: the first reading takes sigma* = 10 as a variance (w = sqrt(10))"),
    Dimension("person.hp_width", "log", 0.8, 6.0, why="the estimator's width for MSD/k -> H"),
    Dimension("person.hp_k", "log", 0.4, 4.0, why="head-yaw spread per unit of parameter error"),
    Dimension("person.hp_noise_correction", "choice", choices=(False, True),
              why="subtract the known measurement variance from MSD^2"),
    Dimension("person.hp_msd_reference", "choice", choices=("cube", "mean"),
              why="MSD about the pointed cube or about the samples' mean"),
    Dimension("person.sampling", "choice", choices=("continuous", "grid"),
              why="parameter drawn from a Gaussian or on the original's grid of step 5"),
    # The agent (the paper gives none of its values for these experiments).
    Dimension("agent.gamma", "linear", 0.5, 0.99),
    Dimension("agent.alpha_c", "log", 0.03, 0.9),
    Dimension("agent.alpha_a", "log", 0.02, 2.0),
    # How the meta-learned sigma reads the reward averages (HeadposeExperiment.meta_sigma).
    Dimension("rule.meta_sigma", "choice", choices=("level", "eq8"),
              why="sigma from the accumulated m1 (TCDS code) or from the trend (Eq. 8 as "
                  "printed in the seed paper)"),
    # Meta-learning in coordinates that keep it active (META_COORDINATES; module docstring).
    Dimension("agent.tau1", "log", 1.0, 50.0, why="short-term reward average time constant"),
    Dimension("agent.tau_ratio", "log", 2.0, 100.0,
              why="tau2 / tau1: the long-term average must be clearly slower than the short"),
    Dimension("agent.meta_drive", "log", 0.2, 20.0,
              why="mu * tau2: beta = 2 + meta_drive (1 - 1/tau2) r_long"),
    Dimension("agent.sigma_drive", "log", 1.0, 100.0,
              why="gain * mu * tau2: sigma = 20 / (1 + 19 exp(sigma_drive (1 - 1/tau2) r_long))"),
    # The protocol (the paper gives neither the onset nor the metric window).
    Dimension("protocol.onset", "choice", choices=(100, 200, 300, 500),
              why="trials of learning before the perturbation"),
    Dimension("protocol.window", "choice", choices=(30, 40, 50, 60, 75, 100),
              why="trials from the perturbation's onset that the metrics read"),
)


META_COORDINATES: tuple[str, ...] = ("tau_ratio", "meta_drive", "sigma_drive")
"""Search coordinates of the agent that are not parameters themselves; :func:`agent_params`
turns them into tau2, mu and gain."""


def agent_params(cand: Mapping[str, Any], meta_sigma: str | None = None) -> dict[str, float]:
    """The agent parameters a candidate sets (``agent.*`` keys, meta coordinates resolved).

    ``tau2 = tau1 * tau_ratio``, ``mu = meta_drive / tau2``; ``gain`` is such that
    ``sigma_drive`` is the factor of the sigma sigmoid's reward signal: ``gain * mu * tau2``
    (on r_long) for the 'level' rule, ``gain * mu`` (on r_short - r_long) for 'eq8'.
    ``meta_sigma`` defaults to the candidate's ``rule.meta_sigma``, else 'level'.
    """
    rule = meta_sigma or str(cand.get("rule.meta_sigma", "level"))
    out: dict[str, float] = {}
    coords: dict[str, float] = {}
    for key, value in cand.items():
        group, _, name = key.partition(".")
        if group != "agent":
            continue
        if name in META_COORDINATES:
            coords[name] = float(value)
        else:
            out[name] = float(value)
    if coords:
        if set(coords) != set(META_COORDINATES):
            raise KeyError(f"the meta coordinates come together: {', '.join(META_COORDINATES)}")
        tau1 = out.get("tau1", DEFAULTS["tau1"])
        out["tau2"] = tau1 * coords["tau_ratio"]
        out["mu"] = coords["meta_drive"] / out["tau2"]
        out["gain"] = (coords["sigma_drive"] / coords["meta_drive"] if rule == "level"
                       else coords["sigma_drive"] / out["mu"])
    return out


def meta_coordinates(params: Mapping[str, float], meta_sigma: str) -> dict[str, float]:
    """The inverse of :func:`agent_params`: the meta coordinates of tau1, tau2, mu and gain."""
    return {"tau_ratio": params["tau2"] / params["tau1"],
            "meta_drive": params["mu"] * params["tau2"],
            "sigma_drive": params["gain"] * params["mu"]
            * (params["tau2"] if meta_sigma == "level" else 1.0)}


def find_dimension(space: Sequence[Dimension], name: str) -> Dimension:
    for d in space:
        if d.name == name:
            return d
    raise KeyError(name)


def apply(base: HeadposeExperiment, cand: Mapping[str, Any], name: str | None = None
          ) -> HeadposeExperiment:
    """The experiment ``base`` with a candidate's settings."""
    agent = agent_params(cand, str(cand.get("rule.meta_sigma", base.meta_sigma)))
    person: dict[str, Any] = {}
    protocol: dict[str, Any] = {}
    for key, value in cand.items():
        group, _, setting = key.partition(".")
        if group != "agent":
            {"person": person, "protocol": protocol, "rule": protocol}[group][setting] = value
    exp = base.with_changes(agent=agent, person=person, **protocol)
    return exp.with_changes(name=name) if name else exp


def candidate_of(exp: HeadposeExperiment, space: Sequence[Dimension]) -> Candidate:
    """The values the experiment gives to each dimension of the space.

    Numeric values are clamped to the dimension's range: the start of a search is the base
    configuration projected into the space (spec-first-try has tau2 < tau1, for example,
    which the space excludes).
    """
    out: Candidate = {}
    params = exp.params()
    task = exp.task([exp.mu_base])
    coords = meta_coordinates(params, exp.meta_sigma)
    for d in space:
        group, _, setting = d.name.partition(".")
        if group == "agent":
            x = coords[setting] if setting in coords else params[setting]
            out[d.name] = float(min(max(x, d.low), d.high))
        elif group == "person":
            out[d.name] = getattr(task, setting)
        else:
            out[d.name] = getattr(exp, setting)
    return out


@dataclass
class Evaluated:
    """One scored candidate."""

    stage: str
    candidate: Candidate
    runs: int
    seed: int
    means: dict[str, list[float]]
    score: TableScore
    claims: list[ClaimCheck]

    @property
    def meta_active(self) -> bool:
        """Claim C9h holds: beta falls and sigma rises after the step changes of Fig. 3."""
        return any(c.id == "C9h" and c.passed for c in self.claims)

    def selection_key(self) -> tuple[bool, float, float]:
        """Candidates whose meta-learning visibly acts first, then by :meth:`key`."""
        return (not self.meta_active, *self.key())

    @property
    def claims_passed(self) -> int:
        return sum(c.passed for c in self.claims)

    @property
    def points(self) -> int:
        return self.score.hits + CLAIM_WEIGHT * self.claims_passed

    @property
    def objective(self) -> float:
        return self.score.loss + SHORTFALL_WEIGHT * sum(c.shortfall for c in self.claims)

    def key(self) -> tuple[float, float]:
        """Ranking: most points (table means inside the IQR, claims held), then the loss."""
        return (-self.points, self.objective)

    def row(self) -> dict[str, Any]:
        r: dict[str, Any] = {"stage": self.stage, "runs": self.runs, "seed": self.seed,
                             "points": self.points, "hits": self.score.hits,
                             "claims": self.claims_passed, "loss": self.score.loss,
                             "objective": self.objective, "distance": self.score.distance}
        r.update(self.score.per_table())
        r.update({c.id: int(c.passed) for c in self.claims})
        r.update({k: (str(v) if isinstance(v, bool) else v) for k, v in self.candidate.items()})
        r.update({f"agent.{k}": v for k, v in agent_params(self.candidate).items()
                  if f"agent.{k}" not in r})
        return r


def evaluate_group(base: HeadposeExperiment, shared: Mapping[str, Any],
                   agents: Sequence[Mapping[str, Any]], *, runs: int, seed: int
                   ) -> list[tuple[dict[str, list[float]], TableScore, list[ClaimCheck]]]:
    """Score several agents that share person and protocol settings, in one batch per condition.

    Every agent sees the same run ids (common random numbers across candidates).
    """
    exp = apply(base, shared)
    n = len(agents)
    defaults = exp.params()
    resolved = [agent_params(a, exp.meta_sigma) for a in agents]
    params: dict[str, object] = {}
    for name in defaults:
        values = np.array([float(a.get(name, defaults[name])) for a in resolved])
        params[name] = np.repeat(values, runs)
    run_ids = np.tile(np.arange(runs, dtype=np.uint64), n)
    total = n * runs
    imp = run_impulses(exp, exp.durations, runs=total, seed=seed, params=params,
                       run_ids=run_ids, protocol="calibration")
    steps = run_steps(exp, runs=total, seed=seed, params=params, run_ids=run_ids,
                      protocol="calibration-steps")
    sweep = run_noise_sweep(exp, NOISE_LEVELS, runs=total, seed=seed, params=params,
                            run_ids=run_ids)
    out = []
    for j in range(n):
        sl = slice(j * runs, (j + 1) * runs)
        imp_j = {d: r.subset(sl) for d, r in imp.items()}
        means = {k: [float(imp_j[d].metrics[k].mean()) for d in exp.durations]
                 for k in METRIC_KEYS}
        checks = headpose_claims(steps.subset(sl), imp_j,
                                 {s: r.subset(sl) for s, r in sweep.items()}, exp)
        out.append((means, score_means(means, exp.durations), checks))
    return out


def split(cand: Mapping[str, Any]) -> tuple[Candidate, Candidate]:
    """(person and protocol settings, agent settings)."""
    shared = {k: v for k, v in cand.items() if not k.startswith("agent.")}
    agent = {k: v for k, v in cand.items() if k.startswith("agent.")}
    return shared, agent


@dataclass
class CalibrationResult:
    base: HeadposeExperiment
    space: tuple[Dimension, ...]
    evaluated: list[Evaluated] = field(default_factory=list)

    @property
    def best(self) -> Evaluated:
        """The best validated candidate (else the best refined one, else the best drawn).

        Within a stage, candidates whose meta-learning visibly acts (:attr:`Evaluated.
        meta_active`) come first; the others only when none of the stage's does.
        """
        for stage in ("validate", "refine"):
            pool = [e for e in self.evaluated if e.stage == stage or
                    (stage == "refine" and e.stage.startswith("gen"))]
            if pool:
                return min(pool, key=Evaluated.selection_key)
        return min(self.evaluated, key=Evaluated.selection_key)

    def best_experiment(self, name: str = "calibrated") -> HeadposeExperiment:
        return apply(self.base, self.best.candidate, name=name)


def calibrate(base: HeadposeExperiment, *, space: Sequence[Dimension] = SEARCH_SPACE,
              samples: int = 120, agents_per_sample: int = 8, runs: int = 50,
              generations: int = 12, children: int = 16, elite: int = 6,
              refine_runs: int = 100, validate: int = 8, validate_runs: int = 400,
              seed: int = 1000,
              progress: Callable[[int], None] | None = None) -> CalibrationResult:
    """Random search (``samples`` person/protocol draws x ``agents_per_sample`` agents, ``runs``
    runs each), then ``generations`` of refinement: the ``elite`` best start one lineage each,
    re-scored with ``refine_runs`` runs; each generation mutates every lineage's best into
    ``children // elite`` new candidates, which replace it when they score at least as well.
    Last, the ``validate`` best distinct candidates are re-scored with ``validate_runs`` runs on a
    fresh seed, and the best of those is the result (this tempers the luck of the selection).
    Seeds: ``seed`` (search), ``seed + 1`` (refinement), ``seed + 2`` (validation).
    """
    rng = np.random.default_rng(seed)
    space = tuple(space)
    result = CalibrationResult(base, space)
    tick = progress or (lambda n: None)
    start = candidate_of(base, space)

    def score(stage: str, shared: Candidate, agents: Sequence[Candidate], n_runs: int,
              s: int) -> list[Evaluated]:
        scored = evaluate_group(base, shared, agents, runs=n_runs, seed=s)
        out = [Evaluated(stage, {**shared, **a}, n_runs, s, m, sc, ch)
               for a, (m, sc, ch) in zip(agents, scored, strict=True)]
        result.evaluated.extend(out)
        tick(len(agents))
        return out

    # Stage 1: random search, the base configuration included.
    shared0, agent0 = split(start)
    score("random", shared0, [agent0], runs, seed)
    for _ in range(samples):
        shared = {d.name: d.draw(rng) for d in space if d.group != "agent"}
        agents = [{d.name: d.draw(rng) for d in space if d.group == "agent"}
                  for _ in range(agents_per_sample)]
        score("random", shared, agents, runs, seed)
    # Stage 2: refinement with more runs on another seed, one lineage per elite so that the
    # search keeps several basins instead of collapsing onto the luckiest draw of stage 1.
    rseed = seed + 1
    pool = sorted(result.evaluated, key=Evaluated.key)[:elite]
    lineages: list[Evaluated] = []
    for e in pool:
        shared, agent = split(e.candidate)
        lineages += score("refine", shared, [agent], refine_runs, rseed)
    per_lineage = max(1, children // max(len(lineages), 1))
    for g in range(generations):
        scale = 0.35 * (1.0 - g / max(generations, 1)) + 0.05
        for i, parent in enumerate(list(lineages)):
            for _ in range(per_lineage):
                child = {d.name: (d.mutate(parent.candidate[d.name], rng, scale)
                                  if rng.random() < 0.5 else parent.candidate[d.name])
                         for d in space}
                shared, agent = split(child)
                kid = score(f"gen{g + 1}", shared, [agent], refine_runs, rseed)[0]
                if kid.key() <= lineages[i].key():
                    lineages[i] = kid
    # Stage 3: the best of each lineage (then the next best distinct candidates), re-scored
    # with many runs on a fresh seed.
    seen: set[str] = set()
    finalists: list[Evaluated] = []
    ranked = sorted(lineages, key=Evaluated.key) + sorted(
        (e for e in result.evaluated if e.stage != "random"), key=Evaluated.key)
    for e in ranked:
        tag = json.dumps(e.candidate, sort_keys=True, default=str)
        if tag not in seen:
            seen.add(tag)
            finalists.append(e)
        if len(finalists) >= validate:
            break
    for e in finalists:
        shared, agent = split(e.candidate)
        score("validate", shared, [agent], validate_runs, seed + 2)
    return result


def total_evaluations(samples: int, agents_per_sample: int, generations: int, children: int,
                      elite: int, validate: int = 0) -> int:
    per_lineage = max(1, children // max(elite, 1))
    return (1 + samples * agents_per_sample + elite + generations * elite * per_lineage
            + validate)


def write_calibration(result: CalibrationResult, directory: Path) -> dict[str, Path]:
    """``candidates.csv`` (every scored candidate) and ``best.json``."""
    directory.mkdir(parents=True, exist_ok=True)
    rows = [e.row() for e in result.evaluated]
    names = list(rows[0])
    cols = {n: [r.get(n, "") for r in rows] for n in names}
    cand_path = directory / "candidates.csv"
    write_csv_atomic(cand_path, cols)
    best = result.best
    payload = {
        "score": {"hits": best.score.hits, "cells": best.score.cells,
                  "loss": best.score.loss, "distance": best.score.distance,
                  "per_table": best.score.per_table(),
                  "claims": {c.id: c.passed for c in best.claims},
                  "points": best.points, "objective": best.objective,
                  "meta_active": best.meta_active},
        "runs": best.runs, "seed": best.seed, "stage": best.stage,
        "candidate": best.candidate,
        "means": best.means,
        "experiment": result.best_experiment().describe(),
    }
    best_path = directory / "best.json"
    with atomic_open(best_path) as fh:
        json.dump(payload, fh, indent=2, default=str)
        fh.write("\n")
    return {"candidates": cand_path, "best": best_path}


def python_snippet(exp: HeadposeExperiment, candidate: Mapping[str, Any]) -> str:
    """The candidate as keyword arguments of :class:`HeadposeExperiment` (for configs.py)."""
    agent = agent_params(candidate, str(candidate.get("rule.meta_sigma", exp.meta_sigma)))
    person = {k.split(".", 1)[1]: v for k, v in candidate.items() if k.startswith("person.")}
    protocol = {k.split(".", 1)[1]: v for k, v in candidate.items()
                if k.startswith(("protocol.", "rule."))}

    def fmt(d: Mapping[str, Any]) -> str:
        return "{" + ", ".join(f"{k!r}: {_round(v)!r}" for k, v in d.items()) + "}"

    lines = [f"agent={fmt(agent)},", f"person={fmt(person)},"]
    lines += [f"{k}={v!r}," for k, v in protocol.items()]
    return "\n".join(lines)


def _round(v: Any) -> Any:
    if isinstance(v, float):
        return float(f"{v:.4g}")
    return v


def format_score(score: TableScore, claims: Sequence[ClaimCheck] = ()) -> str:
    per = ", ".join(f"{k} {v}/10" for k, v in score.per_table().items())
    text = (f"{score.hits}/{score.cells} table means inside the paper's IQR ({per}); "
            f"loss {score.loss:.3f}, normalised distance {score.distance:.3f}")
    if claims:
        held = [c.id for c in claims if c.passed]
        text += (f"; claims {len(held)}/{len(claims)} hold"
                 f" ({', '.join(held) if held else 'none'})")
    return text


def iter_dimensions(space: Iterable[Dimension]) -> Iterable[str]:
    for d in space:
        if d.kind == "choice":
            yield f"{d.name}: one of {', '.join(map(str, d.choices))}"
        else:
            yield f"{d.name}: {d.kind} in [{d.low:g}, {d.high:g}]"
