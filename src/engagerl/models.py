"""The seven models of the TCDS 2018 code, each a choice of three rules.

A model is a row of (values rule, beta rule, sigma rule) over the shared learners
(Q-learning, critic, actor, KTD-Q, reward running averages); docs/model.md#models.
The rules are integer codes that the kernel (:mod:`engagerl.kernels`) switches on.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources

import numpy as np

from engagerl.errors import UsageError

# ---------------------------------------------------------------------------
# Parameters: one definition of each default and of each valid range (docs/model.md#models).
# The order is the column order of the per-run parameter matrix the kernel reads.
INF = math.inf


@dataclass(frozen=True)
class ParamDoc:
    """A parameter's default, its valid range [low, high] (an end is excluded where
    ``low_open``/``high_open``) and what it means; the range says where the equation makes
    sense, and every entry point (CLI, sweep files, ``simulate``, ``OnlineAgent``) checks it."""

    default: float
    low: float
    high: float
    doc: str
    low_open: bool = False
    high_open: bool = False

    def range_text(self) -> str:
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open or self.high == INF else "]"
        return f"{lo}{self.low:g}, {'inf' if self.high == INF else f'{self.high:g}'}{hi}"

    def contains(self, x: float) -> bool:
        above = x > self.low if self.low_open else x >= self.low
        below = x < self.high if self.high_open else x <= self.high
        return above and below


PARAM_DOCS: dict[str, ParamDoc] = {
    "beta": ParamDoc(50.0, 0.0, INF, "softmax inverse temperature (fixed-beta models)"),
    "gamma": ParamDoc(0.99, 0.0, 1.0, "discount factor"),
    "alpha_q": ParamDoc(0.4, 0.0, 1.0, "Q-learning rate (a delta rule: above 1 it overshoots)"),
    "alpha_c": ParamDoc(0.5, 0.0, 1.0, "critic learning rate (a delta rule)"),
    # The actor's step is alpha_a * delta * (theta - ACT): no convex combination, so no bound
    # of 1 (the calibrated-meta-off fit uses 1.4).
    "alpha_a": ParamDoc(0.2, 0.0, INF, "actor learning rate"),
    "sigma": ParamDoc(18.8, 0.0, INF, "Gaussian exploration width (model fixed)",
                      low_open=True),
    "gain": ParamDoc(100.0, 0.0, INF, "sigmoid gain g of the sigma rules"),
    "bonus": ParamDoc(10.0, 0.0, INF, "exploration bonus b on the uncertainty"),
    "eta": ParamDoc(0.005, 0.0, INF, "KTD-Q process noise: P <- P (1 + eta)"),
    "kappa": ParamDoc(0.01, 0.0, INF, "KTD-Q sigma-point spread"),
    "var_obs": ParamDoc(0.07, 0.0, INF, "KTD-Q observation variance"),
    "tau1": ParamDoc(100.0, 0.0, INF, "short-term reward average time constant",
                     low_open=True),
    "tau2": ParamDoc(1000.0, 0.0, INF, "long-term reward average time constant",
                     low_open=True),
    "mu": ParamDoc(0.5, 0.0, INF, "meta-learning rate"),
    # The baselines' parameters (docs/baselines.md), after the original's so that the columns
    # above keep their indices.
    "eps0": ParamDoc(1.0, 0.0, 1.0, "epsilon-greedy: initial exploration probability eps_0"),
    "eps_decay": ParamDoc(0.999, 0.0, 1.0, "epsilon-greedy: decay d per step, "
                          "eps_t = max(eps_min, eps_0 d^t)", low_open=True),
    "eps_min": ParamDoc(0.01, 0.0, 1.0, "epsilon-greedy: floor eps_min of the exploration "
                        "probability"),
    "bandit_discount": ParamDoc(0.99, 0.0, 1.0, "D-UCB, D-TS: discount of the arm statistics "
                                "(gamma of Garivier & Moulines 2011)", low_open=True),
    "ucb_c": ParamDoc(0.5, 0.0, INF, "D-UCB, SW-UCB: padding coefficient c of the index "
                      "mean + c sqrt(log n / N) (c = 2 B sqrt(xi))"),
    "window": ParamDoc(200.0, 1.0, 1e6, "SW-UCB: window tau, the last tau steps feed the "
                       "arm statistics (integer part)"),
    "ts_scale": ParamDoc(0.3, 0.0, INF, "D-TS: posterior scale s, arm j's sample "
                         "~ N(S_j / (N_j + 1), s^2 / (N_j + 1))"),
}
PARAM_NAMES: tuple[str, ...] = tuple(PARAM_DOCS)
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}
DEFAULTS: dict[str, float] = {n: d.default for n, d in PARAM_DOCS.items()}
N_PARAMS = len(PARAM_NAMES)

# Values rules: what the softmax is taken over.
V_Q, V_KALMAN_BONUS, V_Q_SIGMA2, V_KALMAN_UNCERTAINTY = 0, 1, 2, 3
# Beta rules.
B_FIXED, B_META1, B_META2 = 0, 1, 2
# Sigma rules (for the chosen action a). S_ARM_VAR: from the chosen arm's reward variance in
# the bandit statistics; S_EPSILON: no Gaussian (epsilon-greedy draws uniformly when exploring
# and takes the actor's mean otherwise).
S_FIXED, S_KALMAN, S_SIGMA2Q, S_SIGMA2Q_META1, S_META1, S_META2 = 0, 1, 2, 3, 4, 5
S_ARM_VAR, S_EPSILON = 6, 7
# Selection rules: how the discrete action is chosen (docs/baselines.md). The seven models of
# the original draw it from the softmax; the baselines use the others.
SEL_SOFTMAX, SEL_EPSILON, SEL_DUCB, SEL_SWUCB, SEL_DTS = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Model:
    """A model as a row of rules: (values, beta, sigma) and the selection rule.

    ``number`` is its index (1..7) in the original code, 8 and above for the baselines
    added here (docs/baselines.md), whose selection rule is not the softmax.
    """

    name: str
    number: int
    values_rule: int
    beta_rule: int
    sigma_rule: int
    uses: tuple[str, ...]  # parameters that change its behaviour
    description: str
    select_rule: int = SEL_SOFTMAX

    @property
    def needs_arm_stats(self) -> bool:
        """Per-arm reward statistics (discounted, or over a window for SW-UCB)."""
        return self.select_rule in (SEL_DUCB, SEL_SWUCB, SEL_DTS) or self.sigma_rule == S_ARM_VAR

    @property
    def needs_sigma2q(self) -> bool:
        return self.values_rule == V_Q_SIGMA2 or self.sigma_rule in (S_SIGMA2Q, S_SIGMA2Q_META1)

    @property
    def needs_m1(self) -> bool:
        return self.beta_rule == B_META1 or self.sigma_rule in (S_META1, S_SIGMA2Q_META1)

    @property
    def needs_m2(self) -> bool:
        return self.beta_rule == B_META2 or self.sigma_rule == S_META2

    @property
    def needs_kalman(self) -> bool:
        return self.values_rule in (V_KALMAN_BONUS, V_KALMAN_UNCERTAINTY) or (
            self.sigma_rule == S_KALMAN
        )


_LEARN = ("gamma", "alpha_c", "alpha_a")
_KAL = ("gain", "bonus", "eta", "kappa", "var_obs")
_META = ("tau1", "tau2", "mu", "gain")
_DUCB = ("bandit_discount", "ucb_c")
_SWUCB = ("window", "ucb_c")

MODELS: dict[str, Model] = {
    m.name: m
    for m in (
        Model("fixed", 1, V_Q, B_FIXED, S_FIXED, ("beta", *_LEARN, "sigma", "alpha_q"),
              "Q-learning softmax with fixed beta and fixed sigma (no active exploration)"),
        Model("kalman-ql", 2, V_KALMAN_BONUS, B_FIXED, S_KALMAN, ("beta", *_LEARN, *_KAL),
              "KTD-Q values plus an uncertainty bonus; sigma from the Kalman variance"),
        Model("sigma2q", 3, V_Q_SIGMA2, B_FIXED, S_SIGMA2Q,
              ("beta", *_LEARN, "alpha_q", "gain", "bonus"),
              "Q plus a bonus on the running TD-error variance; sigma from that variance"),
        Model("hybrid", 4, V_Q_SIGMA2, B_META1, S_SIGMA2Q_META1,
              (*_LEARN, "alpha_q", "bonus", *_META),
              "sigma2q values with meta-learned beta; sigma = variance term + meta term"),
        Model("meta", 5, V_Q, B_META1, S_META1, (*_LEARN, "alpha_q", *_META),
              "the paper's algorithm: beta and sigma meta-learned from r_short - r_long"),
        Model("meta-2", 6, V_Q, B_META2, S_META2, (*_LEARN, "alpha_q", *_META),
              "meta-learning variant 2: r_short compared with a direct tau2 average of r"),
        Model("kalman-uncertainty", 7, V_KALMAN_UNCERTAINTY, B_FIXED, S_KALMAN,
              ("beta", *_LEARN, *_KAL),
              "softmax over the Kalman variances alone (pure uncertainty seeking)"),
        # Baselines (docs/baselines.md): the same learners, another way to explore.
        Model("eps-greedy", 8, V_Q, B_FIXED, S_EPSILON,
              (*_LEARN, "alpha_q", "eps0", "eps_decay", "eps_min"),
              "epsilon-greedy over Q with a decaying epsilon; uniform parameter when exploring, "
              "the actor's mean otherwise ([6] of the seed paper)",
              SEL_EPSILON),
        Model("d-ucb", 9, V_Q, B_FIXED, S_FIXED, (*_LEARN, "sigma", *_DUCB),
              "discounted UCB over the actions (Garivier & Moulines 2011); fixed Gaussian sigma",
              SEL_DUCB),
        Model("d-ucb-var", 10, V_Q, B_FIXED, S_ARM_VAR, (*_LEARN, "gain", *_DUCB),
              "discounted UCB; sigma from the chosen arm's discounted reward variance",
              SEL_DUCB),
        Model("sw-ucb", 11, V_Q, B_FIXED, S_FIXED, (*_LEARN, "sigma", *_SWUCB),
              "sliding-window UCB over the actions (Garivier & Moulines 2011); fixed sigma",
              SEL_SWUCB),
        Model("sw-ucb-var", 12, V_Q, B_FIXED, S_ARM_VAR, (*_LEARN, "gain", *_SWUCB),
              "sliding-window UCB; sigma from the chosen arm's reward variance in the window",
              SEL_SWUCB),
        Model("d-ts", 13, V_Q, B_FIXED, S_FIXED,
              (*_LEARN, "sigma", "bandit_discount", "ts_scale"),
              "discounted Thompson sampling with Gaussian arm posteriors (after Raj & "
              "Kalyani 2017); fixed sigma", SEL_DTS),
    )
}
ORIGINAL_MODELS: tuple[str, ...] = tuple(m.name for m in MODELS.values() if m.number <= 7)
"""The seven models of the original code (the others are the baselines of docs/baselines.md)."""
BASELINES: tuple[str, ...] = tuple(m.name for m in MODELS.values() if m.number > 7)
MODEL_BY_NUMBER: dict[int, Model] = {m.number: m for m in MODELS.values()}


def get_model(name: str) -> Model:
    try:
        return MODELS[name]
    except KeyError:
        raise UsageError(
            f"unknown model {name!r}; valid models: {', '.join(MODELS)}"
        ) from None


# ---------------------------------------------------------------------------
# Presets. `tcds-best` is bestModels100.csv of the original (shipped in engagerl/data).
_PVEC_NAMES: dict[int, tuple[str | None, ...]] = {
    1: ("beta", "gamma", "alpha_c", "alpha_a", "sigma", "alpha_q"),
    2: ("beta", "gamma", "alpha_c", "alpha_a", "gain", "bonus", "eta", "kappa", "var_obs"),
    3: ("beta", "gamma", "alpha_c", "alpha_a", "gain", "bonus"),
    4: ("beta", "gamma", "alpha_c", "alpha_a", "gain", "bonus", "tau1", "tau2", "mu"),
    # p1 (beta) and p5 (a filter rate) are unused by models 5 and 6; gain stays 100.
    5: (None, "gamma", "alpha_c", "alpha_a", None, "tau1", "tau2", "mu"),
    6: (None, "gamma", "alpha_c", "alpha_a", None, "tau1", "tau2", "mu"),
}
_PVEC_NAMES[7] = _PVEC_NAMES[2]

PRESETS = ("default", "tcds-best", "tuned", "tuned-headpose")
TUNED_FILES = {"tuned": "data/tuned.json", "tuned-headpose": "data/tuned-headpose.json"}
"""The `tuned` presets: every model's best setting of the fair random search of
docs/baselines.md (the same budget for each) on the TCDS task (`tuned`) and on the head-pose
step protocol (`tuned-headpose`), each with the command that found it."""


def parse_results(text: str) -> dict[str, dict[str, float]]:
    """Rows of a results table of the original (bestModels100.csv, bestModels.csv) by model name.

    Each row: the model number, its parameter vector p1..p10 and its statistics.
    """
    out: dict[str, dict[str, float]] = {}
    for row in csv.DictReader(text.splitlines()):
        model = MODEL_BY_NUMBER[int(row.pop("model"))]
        out[model.name] = {k: float(v) for k, v in row.items()}
    return out


def stored_results() -> dict[str, dict[str, float]]:
    """Rows of bestModels100.csv keyed by model name (parameters p1..p10 and statistics)."""
    text = resources.files("engagerl").joinpath("data/bestModels100.csv").read_text()
    return parse_results(text)


def params_from_row(model: str, row: Mapping[str, float]) -> dict[str, float]:
    """The full parameter dictionary of a results row's p1..p10 (docs/model.md#the-seven-models)."""
    m = get_model(model)
    params = dict(DEFAULTS)
    for i, name in enumerate(_PVEC_NAMES[m.number]):
        if name is not None:
            params[name] = float(row[f"p{i + 1}"])
    return params


def preset_params(model: str, preset: str = "default") -> dict[str, float]:
    """The full parameter dictionary of `model` under `preset`."""
    m = get_model(model)
    params = dict(DEFAULTS)
    if preset == "default":
        return params
    if preset in TUNED_FILES:
        table = tuned_presets(preset)
        if m.name not in table:
            raise UsageError(f"model {m.name} has no {preset!r} preset (models with one: "
                             f"{', '.join(table) or 'none'}); see docs/baselines.md")
        params.update(table[m.name])
        return params
    if preset != "tcds-best":
        raise UsageError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    if m.number not in _PVEC_NAMES:
        raise UsageError(f"model {m.name} is not in the original's results, so it has no "
                         "'tcds-best' preset; use --preset tuned or default")
    return params_from_row(m.name, stored_results()[m.name])


def tuned_presets(preset: str = "tuned") -> dict[str, dict[str, float]]:
    """A `tuned` preset of each model: {model: {parameter: value}} (engagerl/data)."""
    import json

    path = resources.files("engagerl").joinpath(TUNED_FILES[preset])
    if not path.is_file():
        return {}
    text = path.read_text()
    data = json.loads(text)
    return {name: {k: float(v) for k, v in entry["params"].items()}
            for name, entry in data["models"].items()}


def best_preset(model: str) -> str:
    """The preset to run a model at its best: `tcds-best` for the original's models (their
    rows of bestModels100.csv), `tuned` for the baselines."""
    return "tcds-best" if get_model(model).number in _PVEC_NAMES else "tuned"


def parse_kv(text: str | None, valid: dict[str, float] | tuple[str, ...], what: str
             ) -> dict[str, str]:
    """Split ``"k=v,k2=v2"`` and check the keys; values stay strings."""
    out: dict[str, str] = {}
    if not text:
        return out
    names = tuple(valid)
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise UsageError(f"malformed {what} {item!r}: expected name=value")
        key, value = (s.strip() for s in item.split("=", 1))
        if key not in names:
            raise UsageError(f"unknown {what} {key!r}; valid {what}s: {', '.join(names)}")
        if key in out:
            raise UsageError(f"{what} {key!r} is given twice ({key}={out[key]}, {key}={value}); "
                             "give it once")
        out[key] = value
    return out


def to_float(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f"{name}={value!r} is not a number") from None
    if not math.isfinite(x):
        raise UsageError(f"{name}={value!r} must be finite")
    return x


def check_params(params: Mapping[str, object], model: Model | str | None = None) -> None:
    """Refuse unknown names, non-finite values and values outside their valid range.

    Each value is a scalar or a per-run array. With `model` (for the parameters a user
    names: ``--params``, ``OnlineAgent(params=...)``, a sweep's axes), a parameter the model
    does not use is refused: it would silently do nothing.
    """
    m = get_model(model) if isinstance(model, str) else model
    for name, value in params.items():
        doc = PARAM_DOCS.get(name)
        if doc is None:
            raise UsageError(f"unknown parameter {name!r}; valid parameters: "
                             f"{', '.join(PARAM_NAMES)}")
        arr = np.asarray(value, dtype=np.float64) if not isinstance(value, np.ndarray) \
            else value.astype(np.float64, copy=False)
        if arr.size == 0:
            continue
        if not np.all(np.isfinite(arr)):
            raise UsageError(f"{name} must be finite")
        for x in (float(arr.min()), float(arr.max())):
            if not doc.contains(x):
                raise UsageError(f"{name}={x:g} is outside its valid range {doc.range_text()} "
                                 f"({doc.doc})")
        if m is not None and name not in m.uses:
            raise UsageError(f"model {m.name} does not use parameter {name!r} (it would have "
                             f"no effect); its parameters: {', '.join(m.uses)}")


def param_matrix(params: Mapping[str, object], runs: int) -> np.ndarray:
    """Per-run parameter matrix (runs x N_PARAMS); each value a scalar or a length-`runs` array."""
    mat = np.empty((runs, N_PARAMS), dtype=np.float64)
    for name, i in PARAM_INDEX.items():
        value = params.get(name, DEFAULTS[name])
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 0:
            mat[:, i] = float(arr)
        elif arr.shape == (runs,):
            mat[:, i] = arr
        else:
            raise UsageError(f"parameter {name}: expected a scalar or {runs} values, "
                             f"got shape {arr.shape}")
    unknown = sorted(set(params) - set(PARAM_INDEX))
    if unknown:
        raise UsageError(f"unknown parameter(s) {', '.join(map(repr, unknown))}; valid "
                         f"parameters: {', '.join(PARAM_NAMES)}")
    check_params({name: mat[:, i] for name, i in PARAM_INDEX.items()})
    return mat
