"""Settings of the head-pose experiments (seed paper, Section III.B) as data.

An experiment configuration names everything the paper leaves open: the agent's parameters,
the simulated person and the estimator (task settings), and the protocol (when the perturbation
starts, which trials the metrics look at). The named configurations are in
:mod:`engagerl.experiments.configs`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from engagerl.engine import AgentOptions
from engagerl.errors import UsageError
from engagerl.models import DEFAULTS, S_META1, S_META2, check_params, get_model
from engagerl.spec import AgentSpec
from engagerl.task import TaskConfig

DEFAULT_NOISE_LEVELS: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)
"""Head-pose measurement noise sigma_n (degrees) of the Fig. 6 sweep (the paper shows no axis)."""

# Task settings an experiment may set (the person, the estimator, the sampling of the
# parameter). The schedule is the protocol's, and the reward always comes from head pose.
PERSON_SETTINGS: tuple[str, ...] = tuple(
    f.name for f in fields(TaskConfig)
    if f.name not in ("a_star", "mu_star", "schedule", "blocks", "block_length", "reward_source")
)


META_SIGMA_RULES: tuple[str, ...] = ("level", "eq8")
RECOVERY_READINGS: tuple[str, ...] = ("nine", "pre-level", "estimate")
"""Readings of Table IV's "90 % of its maximal value": e >= 9 (0.9 e_max); e >= 90 % of the
run's own engagement before the perturbation; the estimate e_hat >= 9."""


def _frozen(m: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(m))


@dataclass(frozen=True)
class HeadposeExperiment:
    """One complete configuration of the head-pose experiments.

    ``agent`` overrides the model's default parameters (:data:`engagerl.models.DEFAULTS`);
    ``person`` overrides :class:`~engagerl.task.TaskConfig` settings (person, estimator,
    sampling); the remaining fields are the protocol. Trials are numbered from 1; a perturbation
    of D trials occupies trials ``onset + 1 .. onset + D`` and the metrics read trials
    ``onset + 1 .. onset + window``.
    """

    name: str
    description: str = ""
    fitted: tuple[str, ...] = ()
    """settings chosen by a calibration (``person.width``, ``agent.gamma``, ``protocol.window``)"""
    provenance: str = ""
    """how the settings were chosen: the command that selected them and its score"""
    model: str = "meta"
    meta_sigma: str = "level"
    """how the meta sigma reads the averages (docs/model.md#sigma-rules): 'level' (the TCDS code:
    sigma = G(g m1), m1 the accumulated mu (r_short - r_long)) or 'eq8' (the seed paper's Eq. 8
    as printed: sigma = G(g mu tau2 Delta r_long) = G(g mu (r_short - r_long)), the trend)"""
    agent: Mapping[str, float] = field(default_factory=dict)
    person: Mapping[str, Any] = field(default_factory=dict)
    optimal_action: int = 1
    """the expected discrete action (1-based); with one action, pointing is the only choice"""
    onset: int = 100
    """trials before the perturbation"""
    window: int = 100
    """trials in the metric window, from the perturbation's first trial"""
    mu_base: float = 5.0
    """optimal parameter outside perturbations (seed paper: 5)"""
    mu_perturbed: float = 10.0
    """optimal parameter during a perturbation (seed paper: doubled to 10)"""
    runs: int = 50
    """runs per condition (seed paper: 50)"""
    durations: tuple[int, ...] = tuple(range(1, 11))
    """impulse durations of Tables I-IV and Fig. 5"""
    figure_durations: tuple[int, ...] = (1, 2, 5, 10)
    """impulse durations shown in Fig. 4"""
    step_period: int = 100
    """trials between step changes (Figs. 2-3)"""
    step_count: int = 4
    """periods of the step-change protocol of Fig. 3 (mu*: 5, 10, 5, 10, ...)"""
    noise_levels: tuple[float, ...] = DEFAULT_NOISE_LEVELS
    noise_duration: int = 1
    """impulse duration of the noise sweep (seed paper: a single trial)"""
    recovery: str = "nine"
    """Table IV's recovery level: 'nine' (real e >= 9, 90 % of e_max), 'pre-level' (real e >=
    90 % of the run's e after trial ``onset``), 'estimate' (the estimate e_hat >= 9)"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "agent", _frozen(self.agent))
        object.__setattr__(self, "person", _frozen(self.person))
        self.validate()

    # -- checks ------------------------------------------------------------------------------
    def validate(self) -> None:
        get_model(self.model)
        if self.meta_sigma not in META_SIGMA_RULES:
            raise UsageError(f"meta_sigma={self.meta_sigma!r}; valid: "
                             f"{', '.join(META_SIGMA_RULES)}")
        bad = [k for k in self.agent if k not in DEFAULTS]
        if bad:
            raise UsageError(f"unknown agent parameter(s) {', '.join(bad)}; valid: "
                             f"{', '.join(DEFAULTS)}")
        check_params(self.params())
        bad = [k for k in self.person if k not in PERSON_SETTINGS]
        if bad:
            raise UsageError(f"unknown person/estimator setting(s) {', '.join(bad)}; valid: "
                             f"{', '.join(PERSON_SETTINGS)}")
        if self.onset < 1 or self.window < 1:
            raise UsageError("onset and window must be >= 1 trial")
        if self.runs < 1:
            raise UsageError("runs must be >= 1")
        if self.recovery not in RECOVERY_READINGS:
            raise UsageError(f"recovery={self.recovery!r}; valid: "
                             f"{', '.join(RECOVERY_READINGS)}")
        if not self.durations or min(self.durations) < 1 or max(self.durations) > self.window:
            raise UsageError(f"durations must lie in 1..window ({self.window})")
        if self.step_period < 1 or self.step_count < 2:
            raise UsageError("the step protocol needs step_period >= 1 and step_count >= 2")
        if not 1 <= self.noise_duration <= self.window:
            raise UsageError("noise_duration must lie in 1..window")
        if any(s < 0 for s in self.noise_levels):
            raise UsageError("noise levels must be >= 0")
        self.task(np.full(2, self.mu_base))  # the person settings must make a valid task

    # -- derived -----------------------------------------------------------------------------
    @property
    def trials(self) -> int:
        """Length of one impulse run: the warm-up, then the metric window."""
        return self.onset + self.window

    def agent_options(self) -> AgentOptions:
        """Options of the learners (not per-run parameters) the experiment's runs use."""
        return AgentOptions(sigma_trend=self.meta_sigma == "eq8")

    def agent_spec(self, task: TaskConfig | None = None, *, model: str | None = None,
                   seed: int = 0) -> AgentSpec:
        """The experiment's online agent (:class:`~engagerl.agent.OnlineAgent`'s spec) for
        ``task``'s action space (None: the spec's default one): the parameters of
        :meth:`params` that the model (default: the experiment's) reads, and the sigma rule
        of ``meta_sigma`` for the models whose sigma comes from the meta-learning."""
        m = get_model(self.model if model is None else model)
        spec = AgentSpec(m.name, {k: v for k, v in self.params().items() if k in m.uses},
                         seed=seed, sigma_trend=(self.meta_sigma == "eq8"
                                                 and m.sigma_rule in (S_META1, S_META2)))
        return spec if task is None else spec.with_task(task)

    def params(self) -> dict[str, float]:
        p = dict(DEFAULTS)
        p.update({k: float(v) for k, v in self.agent.items()})
        return p

    def task(self, mu_star: Sequence[float] | np.ndarray, sigma_n: float | None = None
             ) -> TaskConfig:
        """The head-pose task with a per-trial schedule of mu* (the action stays optimal)."""
        return TaskConfig(**self.task_settings(mu_star, sigma_n))

    def task_settings(self, mu_star: Sequence[float] | np.ndarray, sigma_n: float | None = None
                      ) -> dict[str, Any]:
        """:meth:`task` as :class:`TaskConfig` keyword arguments (for an environment)."""
        person = dict(self.person)
        n_actions = int(person.get("n_actions", 1))
        person["n_actions"] = n_actions
        if "cube_yaws" not in person and n_actions == 1:
            person["cube_yaws"] = (0.0,)
        if sigma_n is not None:
            person["sigma_n"] = float(sigma_n)
        mu = tuple(float(x) for x in np.asarray(mu_star, dtype=np.float64))
        if not 1 <= self.optimal_action <= n_actions:
            raise UsageError(f"optimal_action={self.optimal_action} must lie in 1..{n_actions}")
        return dict(reward_source="headpose", schedule=((self.optimal_action, self.mu_base),),
                    a_star=(self.optimal_action,) * len(mu), mu_star=mu, **person)

    def with_changes(self, *, agent: Mapping[str, float] | None = None,
                     person: Mapping[str, Any] | None = None, **protocol: Any
                     ) -> HeadposeExperiment:
        """A copy with some agent, person or protocol settings changed (merged, not replaced)."""
        new_agent = dict(self.agent)
        new_agent.update(agent or {})
        new_person = dict(self.person)
        new_person.update(person or {})
        return replace(self, agent=new_agent, person=new_person, **protocol)

    def describe(self) -> dict[str, Any]:
        """Every setting as plain data (for reports and JSON)."""
        out: dict[str, Any] = {"name": self.name, "model": self.model,
                               "agent": dict(self.agent), "person": dict(self.person)}
        for f in fields(self):
            if f.name not in ("name", "model", "agent", "person", "description", "provenance"):
                value = getattr(self, f.name)
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out
