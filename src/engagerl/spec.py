"""One agent configuration, :class:`AgentSpec`: what :class:`~engagerl.agent.OnlineAgent` is
built from, what its state file carries, what a served session is created with.

Every face spells the agent's options through this one class: ``OnlineAgent(model, params,
preset=..., seed=..., ...)`` builds an :class:`AgentSpec` from its keywords (the same names,
the same defaults), the state file (``docs/robot.md``, "State files", version 2) stores
:meth:`AgentSpec.to_dict`, and ``POST /sessions`` of ``engagerl serve`` takes its fields
(:mod:`engagerl.serve.app` checks at import that it takes every one). The field docs below are
the help text of those faces (:func:`field_docs`).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import numbers
import textwrap
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from engagerl.engine import SIGMA2Q_INIT, AgentOptions, option_vector
from engagerl.errors import UsageError
from engagerl.kernels.rng import check_seed
from engagerl.models import PRESETS, check_params, get_model, preset_params, to_float
from engagerl.task import MAX_ACTIONS, SAMPLING, TaskConfig

_TASK = TaskConfig()  # the task's defaults: the agent's action space is the TCDS task's
_OPTIONS = AgentOptions()

ACTION_SPACE = ("n_actions", "sampling", "param_min", "param_max", "grid_step")
"""The fields an :class:`AgentSpec` shares with :class:`~engagerl.task.TaskConfig`: the
agent's action space (:meth:`AgentSpec.with_task` copies them from a task)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, by field name, on one line each (the
    string literal after the field, as the house writes them; ``""`` for a field without
    one). These are the help texts of the CLI and the server for :class:`AgentSpec` and
    :class:`~engagerl.headpose.estimator.HeadposeConfig`."""
    names = {f.name for f in fields(cls)}
    out = dict.fromkeys(sorted(names), "")
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (a frozen install): the names alone
        return out
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and node.target.id in names and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            out[node.target.id] = " ".join(after.value.value.split())
    return out


@dataclass(frozen=True)
class AgentSpec:
    """Everything an online agent is built from, each option once with its default.

    >>> spec = AgentSpec("meta", preset="tcds-best", seed=1)
    >>> OnlineAgent(spec)  # the same agent as OnlineAgent("meta", preset="tcds-best", seed=1)

    Checked when made: a mistake raises :class:`~engagerl.errors.UsageError` with one line
    that names the field and what is valid. :meth:`to_dict` / :meth:`from_dict` give it as
    JSON (the state file's ``spec``, a served session's ``session.json``).
    """

    model: str = "meta"
    """the model: one of engagerl.models.MODELS (`engagerl run --help` lists them)"""
    params: Mapping[str, float] = field(default_factory=dict)
    """parameter values that differ from the preset, by name; only parameters the model reads
    (each within its range of models.PARAM_DOCS)"""
    preset: str = "default"
    """the parameter preset the params start from: default, tcds-best, tuned, tuned-headpose"""
    seed: int = 0
    """seed of the agent's random stream, in [0, 2^64)"""
    n_actions: int = _TASK.n_actions
    """number of discrete actions, 1..16"""
    n_features: int | None = None
    """length of the state feature vector (None: the single state of the TCDS task, 5
    features); the learners are linear in the features"""
    sampling: str = _TASK.sampling
    """how the continuous parameter is drawn: 'grid' (the original's grid of param_min to
    param_max by grid_step) or 'continuous' (a Gaussian clipped to the range)"""
    param_min: float = _TASK.param_min
    """lowest value of the continuous parameter"""
    param_max: float = _TASK.param_max
    """highest value of the continuous parameter"""
    grid_step: float = _TASK.grid_step
    """spacing of the parameter's grid (> 0, at most param_max - param_min)"""
    cacla: bool = _OPTIONS.cacla
    """the actor learns only when the TD error is positive (CACLA) instead of on every TD
    error (the original)"""
    sigma2q_init: float = SIGMA2Q_INIT
    """initial running variance of each action's TD errors (>= 0; 1 as in the published code,
    0 as in the code that logged experiment41)"""
    sigma_trend: bool = _OPTIONS.sigma_trend
    """models meta and meta-2: sigma from the trend of the reward averages (r_short - r_long),
    the seed paper's Eq. 8 as printed, instead of the TCDS code's accumulated m1"""

    def __post_init__(self) -> None:
        # Normalised copies (a caller's dict changed later does not change the spec; 4 and
        # 4.0 are one value), then every rule, each once.
        set_ = functools.partial(object.__setattr__, self)
        if not isinstance(self.model, str):
            raise UsageError(f"model={self.model!r} must be a model name")
        set_("model", get_model(self.model).name)
        if not isinstance(self.params, Mapping):
            raise UsageError(f"params={self.params!r} must map parameter names to numbers")
        set_("params", {str(k): to_float(str(k), v) for k, v in self.params.items()})
        if not isinstance(self.preset, str) or self.preset not in PRESETS:
            raise UsageError(f"unknown preset {self.preset!r}; valid presets: "
                             f"{', '.join(PRESETS)}")
        set_("seed", check_seed(self.seed))
        set_("n_actions", _whole("n_actions", self.n_actions, 1, MAX_ACTIONS))
        if self.n_features is not None:
            set_("n_features", _whole("n_features", self.n_features, 1, None))
        if self.sampling not in SAMPLING:
            raise UsageError(f"sampling={self.sampling!r}; valid: {', '.join(SAMPLING)}")
        for name in ("param_min", "param_max", "grid_step", "sigma2q_init"):
            set_(name, _number(name, getattr(self, name)))
        if not self.param_min < self.param_max:
            raise UsageError(f"param_min={self.param_min:g} must be below "
                             f"param_max={self.param_max:g}")
        if not 0.0 < self.grid_step <= self.param_max - self.param_min:
            raise UsageError(f"grid_step={self.grid_step:g} must lie in (0, param_max - "
                             f"param_min] = (0, {self.param_max - self.param_min:g}]")
        if self.sigma2q_init < 0.0:
            raise UsageError(f"sigma2q_init={self.sigma2q_init:g} must be >= 0 (a variance)")
        for name in ("cacla", "sigma_trend"):
            set_(name, _flag(name, getattr(self, name)))
        self.full_params()  # the parameters' names and ranges
        option_vector(get_model(self.model), self.task(), self.options())  # sigma_trend

    # -- what the agent is built from -------------------------------------------------------
    def full_params(self) -> dict[str, float]:
        """Every parameter by name: the preset's values with :attr:`params` over them."""
        model = get_model(self.model)
        full = preset_params(model.name, self.preset)
        for k in self.params:
            if k not in full:
                raise UsageError(f"unknown parameter {k!r}; valid: {', '.join(full)}")
        full.update(self.params)
        check_params({k: full[k] for k in self.params}, model)  # names the model uses
        check_params(full)
        return full

    def task(self) -> TaskConfig:
        """The task of one online step: this action space, one block (the optimum is the
        caller's business)."""
        return TaskConfig(n_actions=self.n_actions, schedule=((1, 0.0),),
                          sampling=self.sampling, param_min=self.param_min,
                          param_max=self.param_max, grid_step=self.grid_step,
                          cube_yaws=(0.0,) * max(self.n_actions, 6))

    def options(self) -> AgentOptions:
        """The learners' options in the batched engine's terms."""
        return AgentOptions(cacla=self.cacla, sigma2q_init=self.sigma2q_init,
                            sigma_trend=self.sigma_trend)

    def with_task(self, task: TaskConfig) -> AgentSpec:
        """This spec with the action space (:data:`ACTION_SPACE`) of ``task``."""
        return dataclasses.replace(self, **{n: getattr(task, n) for n in ACTION_SPACE})

    # -- as data ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The spec as a JSON-ready dict, every field by name (floats exact through repr)."""
        return {f.name: (dict(self.params) if f.name == "params" else getattr(self, f.name))
                for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AgentSpec:
        """The spec of a :meth:`to_dict` (a field left out takes its default); an unknown key
        is refused with one line naming the valid ones."""
        if not isinstance(d, Mapping):
            raise UsageError(f"an agent spec must be an object of its fields, not {d!r}"[:200])
        unknown = sorted(set(d) - set(spec_fields()))
        if unknown:
            raise UsageError(f"unknown agent setting(s) {', '.join(map(repr, unknown))}; "
                             f"valid: {', '.join(spec_fields())}")
        return cls(**d)


def spec_fields() -> tuple[str, ...]:
    """The names of :class:`AgentSpec`'s fields, in order."""
    return tuple(f.name for f in fields(AgentSpec))


def _whole(name: str, x: object, lo: int, hi: int | None) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise UsageError(f"{name}={x!r} must be a whole number")
    n = int(x)
    if n < lo or (hi is not None and n > hi):
        raise UsageError(f"{name}={n} must lie in {lo}..{hi}" if hi is not None else
                         f"{name}={n} must be >= {lo}")
    return n


def _number(name: str, x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(float(x)):
        raise UsageError(f"{name}={x!r} must be a finite number")
    return float(x)


def _flag(name: str, x: object) -> bool:
    if isinstance(x, bool):
        return x
    if type(x).__name__ == "bool_":  # numpy's
        return bool(x)
    raise UsageError(f"{name}={x!r} must be true or false")
