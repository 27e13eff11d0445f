"""The seven models of the TCDS 2018 code, each a choice of three rules.

A model is a row of (values rule, beta rule, sigma rule) over the shared learners
(Q-learning, critic, actor, KTD-Q, reward running averages); SPEC.md A.3.
The rules are integer codes that the kernel (:mod:`engagerl.kernel`) switches on.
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
# Parameters: one definition of each default (SPEC.md A.3, "Defaults of the original").
# The order is the column order of the per-run parameter matrix the kernel reads.
PARAM_DOCS: dict[str, tuple[float, str]] = {
    "beta": (50.0, "softmax inverse temperature (fixed-beta models)"),
    "gamma": (0.99, "discount factor"),
    "alpha_q": (0.4, "Q-learning rate"),
    "alpha_c": (0.5, "critic learning rate"),
    "alpha_a": (0.2, "actor learning rate"),
    "sigma": (18.8, "Gaussian exploration width (model fixed)"),
    "gain": (100.0, "sigmoid gain g of the sigma rules"),
    "bonus": (10.0, "exploration bonus b on the uncertainty"),
    "eta": (0.005, "KTD-Q process noise: P <- P (1 + eta)"),
    "kappa": (0.01, "KTD-Q sigma-point spread"),
    "var_obs": (0.07, "KTD-Q observation variance"),
    "tau1": (100.0, "short-term reward average time constant"),
    "tau2": (1000.0, "long-term reward average time constant"),
    "mu": (0.5, "meta-learning rate"),
}
PARAM_NAMES: tuple[str, ...] = tuple(PARAM_DOCS)
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}
DEFAULTS: dict[str, float] = {n: v for n, (v, _) in PARAM_DOCS.items()}
N_PARAMS = len(PARAM_NAMES)

# Values rules: what the softmax is taken over.
V_Q, V_KALMAN_BONUS, V_Q_SIGMA2, V_KALMAN_UNCERTAINTY = 0, 1, 2, 3
# Beta rules.
B_FIXED, B_META1, B_META2 = 0, 1, 2
# Sigma rules (for the chosen action a).
S_FIXED, S_KALMAN, S_SIGMA2Q, S_SIGMA2Q_META1, S_META1, S_META2 = 0, 1, 2, 3, 4, 5


@dataclass(frozen=True)
class Model:
    """A model as three rules; ``number`` is its index (1..7) in the original code."""

    name: str
    number: int
    values_rule: int
    beta_rule: int
    sigma_rule: int
    uses: tuple[str, ...]  # parameters that change its behaviour
    description: str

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
    )
}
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

PRESETS = ("default", "tcds-best")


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
    """The full parameter dictionary given by a results row's vector p1..p10 (SPEC.md A.3)."""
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
    if preset != "tcds-best":
        raise UsageError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    return params_from_row(m.name, stored_results()[m.name])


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


def check_params(params: dict[str, float]) -> None:
    """Reject values outside the ranges where the equations make sense."""
    for name in ("gamma", "alpha_q", "alpha_c", "alpha_a", "kappa"):
        if name in params and params[name] < 0:
            raise UsageError(f"{name}={params[name]} must be >= 0")
    for name in ("tau1", "tau2"):
        if name in params and params[name] <= 0:
            raise UsageError(f"{name}={params[name]} must be > 0 (it divides the reward error)")
    if params.get("sigma", 1.0) <= 0:
        raise UsageError(f"sigma={params['sigma']} must be > 0")
    if params.get("var_obs", 1.0) < 0:
        raise UsageError(f"var_obs={params['var_obs']} must be >= 0")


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
    if not np.all(np.isfinite(mat)):
        bad = [PARAM_NAMES[j] for j in range(N_PARAMS) if not np.all(np.isfinite(mat[:, j]))]
        raise UsageError(f"non-finite values for parameter(s): {', '.join(bad)}")
    for name in PARAM_NAMES:
        col = mat[:, PARAM_INDEX[name]]
        check_params({name: float(col.min())})
    return mat
