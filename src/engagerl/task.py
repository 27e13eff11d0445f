"""The simulated interaction task of TCDS 2018 (docs/model.md#task): engagement, reward, schedule.

The person's engagement ``e`` reacts to the robot's decision (a, theta):

* optimal action and H >= 0: ``e += eta1 * H * (e_max - e)``
* optimal action and H < 0:  ``e -= eta2 * H * (e_min - e)``
* any other action:          ``e += eta2 * (e_min - e)``

with ``H(theta) = 2 (exp(-(theta - mu*)^2 / (2 w^2)) - 0.5)`` (Section III.A of the seed paper),
and the reward ``r = (1 - lam) (e - c) / h + lam * 2 * (e - e_prev)`` with c, h the centre and
half-range of [e_min, e_max] (c = h = 5 in the original).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numba
import numpy as np

from engagerl.errors import UsageError
from engagerl.limits import check_memory

# Indices of the task vector read by the kernel.
T_ETA1, T_ETA2, T_WIDTH, T_E0, T_EMIN, T_EMAX, T_LAM, T_PMIN, T_PMAX, T_STEP = range(10)
T_SIGMA_N, T_HP_K, T_HP_NOBS, T_HP_WIDTH, T_HP_CORR, T_HP_WRONG = range(10, 16)
T_HP_MSD_REF, T_HP_MAP, T_HP_RDELTA = range(16, 19)
N_TASK = 19
MAX_ACTIONS = 16

SAMPLING = ("grid", "continuous")
REWARD_SOURCES = ("engagement", "headpose")
HP_MSD_REFERENCES = ("cube", "mean")  # engagerl.headpose.estimator.MSD_REFERENCES
HP_MAPS = ("dynamics", "instant")  # engagerl.headpose.estimator.ESTIMATE_MAPS
HP_REWARD_DELTAS = ("estimate", "true")


@dataclass(frozen=True)
class TaskConfig:
    """Every constant of the task, by name (defaults: the TCDS 2018 task).

    ``schedule`` lists (optimal action 1..6, mu*) per block; blocks cycle through it.
    ``a_star`` / ``mu_star``, when given, override the block schedule with one value per step
    (used by the perturbation protocols of the head-pose experiments).
    """

    eta1: float = 0.1
    """re-engagement rate"""
    eta2: float = 0.05
    """forgetting rate"""
    width: float = 10.0
    """width w of the re-engagement function H (a standard deviation)"""
    e0: float = 5.0
    """initial engagement"""
    e_min: float = 0.0
    e_max: float = 10.0
    lam: float = 0.7
    """weight of the engagement change in the reward"""
    block_length: int = 1000
    blocks: int = 5
    schedule: tuple[tuple[int, float], ...] = ((6, -50.0), (2, 50.0))
    """(optimal action 1..n_actions, mu*) of successive blocks, cycled"""
    n_actions: int = 6
    param_min: float = -100.0
    param_max: float = 100.0
    grid_step: float = 5.0
    sampling: str = "grid"
    """'grid' (the original: -100:5:100) or 'continuous' (Gaussian clipped to the range)"""
    reward_source: str = "engagement"
    """'engagement' (the true e, as in TCDS) or 'headpose' (the estimate from head-pose samples)"""
    # Head-pose observation and estimation (used when reward_source == 'headpose').
    sigma_n: float = 1.0
    """head-pose measurement noise (degrees)"""
    hp_k: float = 1.0
    """head-yaw spread per unit of parameter error (degrees per unit)"""
    hp_n_obs: int = 5
    """head-pose observations per trial"""
    hp_width: float = 10.0
    """width used by the estimator to turn MSD/k into H"""
    hp_noise_correction: bool = False
    """subtract sigma_n^2 from the mean squared deviation before inverting it"""
    hp_wrong_spread: float = 100.0
    """parameter error assumed when the robot points at a non-optimal cube"""
    hp_msd_reference: str = "cube"
    """MSD measured from the pointed cube's yaw ('cube') or the samples' own mean ('mean')"""
    hp_map: str = "dynamics"
    """e_hat from the engagement dynamics driven by the implied H ('dynamics') or read off
    it instantly ('instant')"""
    hp_reward_delta: str = "estimate"
    """the head-pose reward's change term: from the estimate, lam * 2 (e_hat - e_hat_prev)
    ('estimate'), or from the real engagement, lam * 2 (e - e_prev) ('true', simulation only:
    a robot does not know e); the level term is from e_hat either way"""
    cube_yaws: tuple[float, ...] = (-50.0, -30.0, -10.0, 10.0, 30.0, 50.0)
    """yaw (degrees) of each action's cube, as seen from the person"""
    a_star: tuple[int, ...] | None = field(default=None, repr=False)
    mu_star: tuple[float, ...] | None = field(default=None, repr=False)

    # -- derived ----------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        if self.a_star is not None:
            return len(self.a_star)
        return self.block_length * self.blocks

    def grid(self) -> np.ndarray:
        n = int(round((self.param_max - self.param_min) / self.grid_step)) + 1
        return self.param_min + self.grid_step * np.arange(n, dtype=np.float64)

    def schedule_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Optimal action (0-based) and mu* for each step 1..T (index t-1)."""
        if self.a_star is not None and self.mu_star is not None:
            return (np.asarray(self.a_star, dtype=np.int64) - 1,
                    np.asarray(self.mu_star, dtype=np.float64))
        t = np.arange(self.steps)
        block = (t // self.block_length) % len(self.schedule)
        acts = np.array([a for a, _ in self.schedule], dtype=np.int64) - 1
        mus = np.array([m for _, m in self.schedule], dtype=np.float64)
        return acts[block], mus[block]

    def vector(self) -> np.ndarray:
        v = np.zeros(N_TASK, dtype=np.float64)
        v[[T_ETA1, T_ETA2, T_WIDTH, T_E0, T_EMIN, T_EMAX, T_LAM, T_PMIN, T_PMAX, T_STEP]] = (
            self.eta1, self.eta2, self.width, self.e0, self.e_min, self.e_max, self.lam,
            self.param_min, self.param_max, self.grid_step)
        v[[T_SIGMA_N, T_HP_K, T_HP_NOBS, T_HP_WIDTH, T_HP_CORR, T_HP_WRONG]] = (
            self.sigma_n, self.hp_k, self.hp_n_obs, self.hp_width,
            1.0 if self.hp_noise_correction else 0.0, self.hp_wrong_spread)
        v[[T_HP_MSD_REF, T_HP_MAP, T_HP_RDELTA]] = (
            1.0 if self.hp_msd_reference == "mean" else 0.0,
            1.0 if self.hp_map == "instant" else 0.0,
            1.0 if self.hp_reward_delta == "true" else 0.0)
        return v

    def yaws(self) -> np.ndarray:
        out = np.zeros(MAX_ACTIONS, dtype=np.float64)
        out[: len(self.cube_yaws)] = self.cube_yaws
        return out

    # -- construction -----------------------------------------------------------------------
    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("eta1", "eta2", "width", "grid_step", "hp_k", "hp_width"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0):
                raise UsageError(f"task setting {name}={x} must be a positive finite number")
        for name in ("e0", "e_min", "e_max", "param_min", "param_max", "sigma_n",
                     "hp_wrong_spread"):
            if not math.isfinite(getattr(self, name)):
                raise UsageError(f"task setting {name} must be finite")
        if self.sigma_n < 0:
            raise UsageError(f"task setting sigma_n={self.sigma_n} must be >= 0")
        if not self.e_min < self.e_max:
            raise UsageError(f"task setting e_min={self.e_min} must be < e_max={self.e_max}")
        if not self.e_min <= self.e0 <= self.e_max:
            raise UsageError(f"task setting e0={self.e0} must lie in [e_min, e_max]")
        if not 0.0 <= self.lam <= 1.0:
            raise UsageError(f"task setting lam={self.lam} must lie in [0, 1]")
        if not self.param_min < self.param_max:
            raise UsageError("task setting param_min must be < param_max")
        if self.block_length < 1 or self.blocks < 1:
            raise UsageError("task settings block_length and blocks must be >= 1")
        if not self.grid_step <= self.param_max - self.param_min:
            raise UsageError(f"task setting grid_step={self.grid_step} must not exceed "
                             "param_max - param_min")
        # Sizes by arithmetic before any array is made: the per-step schedule (16 bytes a
        # step) and the parameter grid (8 bytes a point).
        n_grid = (self.param_max - self.param_min) / self.grid_step + 1
        check_memory(16.0 * self.steps + 8.0 * n_grid,
                     f"the task ({self.steps} steps, a grid of {n_grid:.0f} points)",
                     "lower block_length, blocks or the grid's resolution")
        if not 1 <= self.n_actions <= MAX_ACTIONS:
            raise UsageError(f"task setting n_actions={self.n_actions} must lie in "
                             f"1..{MAX_ACTIONS}")
        if self.hp_n_obs < 1:
            raise UsageError("task setting hp_n_obs must be >= 1")
        if self.hp_msd_reference not in HP_MSD_REFERENCES:
            raise UsageError(f"task setting hp_msd_reference={self.hp_msd_reference!r}; "
                             f"valid: {', '.join(HP_MSD_REFERENCES)}")
        if self.hp_msd_reference == "mean" and self.hp_n_obs < 2:
            raise UsageError("task setting hp_msd_reference='mean' needs hp_n_obs >= 2")
        if self.hp_map not in HP_MAPS:
            raise UsageError(f"task setting hp_map={self.hp_map!r}; valid: {', '.join(HP_MAPS)}")
        if self.hp_reward_delta not in HP_REWARD_DELTAS:
            raise UsageError(f"task setting hp_reward_delta={self.hp_reward_delta!r}; "
                             f"valid: {', '.join(HP_REWARD_DELTAS)}")
        if len(self.cube_yaws) < self.n_actions:
            raise UsageError(f"cube_yaws needs {self.n_actions} values (one per action)")
        if self.sampling not in SAMPLING:
            raise UsageError(f"task setting sampling={self.sampling!r}; "
                             f"valid: {', '.join(SAMPLING)}")
        if self.reward_source not in REWARD_SOURCES:
            raise UsageError(f"task setting reward_source={self.reward_source!r}; "
                             f"valid: {', '.join(REWARD_SOURCES)}")
        if not self.schedule:
            raise UsageError("task setting schedule needs at least one (action, mu*) block")
        for a, mu in self.schedule:
            if not 1 <= a <= self.n_actions or not math.isfinite(mu):
                raise UsageError(f"schedule entry {a}:{mu}: the action must lie in "
                                 f"1..{self.n_actions} and mu* be finite")
        if (self.a_star is None) != (self.mu_star is None):
            raise UsageError("a_star and mu_star must be given together")
        if self.a_star is not None and self.mu_star is not None:
            if len(self.a_star) != len(self.mu_star) or len(self.a_star) == 0:
                raise UsageError("a_star and mu_star must have the same, non-zero length")
            if min(self.a_star) < 1 or max(self.a_star) > self.n_actions:
                raise UsageError(f"a_star values must lie in 1..{self.n_actions}")

    def with_overrides(self, overrides: dict[str, str]) -> TaskConfig:
        """A copy with settings given as strings (from ``--task k=v,...``)."""
        kinds = {f.name: f.type for f in fields(self)}
        new: dict[str, object] = {}
        for key, text in overrides.items():
            if key not in kinds or key in ("a_star", "mu_star"):
                raise UsageError(f"unknown task setting {key!r}; "
                                 f"valid: {', '.join(task_setting_names())}")
            current = getattr(self, key)
            try:
                if key == "schedule":
                    new[key] = parse_schedule(text)
                elif key == "cube_yaws":
                    new[key] = tuple(float(x) for x in text.split("/"))
                elif isinstance(current, bool):
                    if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                        raise ValueError
                    new[key] = text.lower() in ("true", "1", "yes")
                elif isinstance(current, int):
                    new[key] = int(text)
                elif isinstance(current, float):
                    value = float(text)
                    if not math.isfinite(value):
                        raise UsageError(f"task setting {key}={text!r} must be finite")
                    new[key] = value
                else:
                    new[key] = text
            except ValueError:
                raise UsageError(f"task setting {key}={text!r} is malformed "
                                 f"(expected {type(current).__name__})") from None
        return replace(self, **new)  # type: ignore[arg-type]


def task_setting_names() -> list[str]:
    return [f.name for f in fields(TaskConfig) if f.name not in ("a_star", "mu_star")]


def parse_schedule(text: str) -> tuple[tuple[int, float], ...]:
    """``"6:-50/2:50"`` -> ((6, -50.0), (2, 50.0))."""
    out = []
    for part in text.split("/"):
        a, _, mu = part.partition(":")
        if not _:
            raise ValueError
        out.append((int(a), float(mu)))
    return tuple(out)


# ---------------------------------------------------------------------------
# The dynamics, as small jitted functions shared by every kernel.
@numba.njit(cache=True, inline="always")
def reengagement(theta: float, mu_star: float, width: float) -> float:
    """H(theta) = 2 (exp(-(theta - mu*)^2 / (2 w^2)) - 0.5); Section III.A of the seed paper."""
    d = theta - mu_star
    return 2.0 * (math.exp(-(d * d) / (2.0 * width * width)) - 0.5)


@numba.njit(cache=True, inline="always")
def engagement_step(e: float, optimal: bool, h: float, eta1: float, eta2: float,
                    e_min: float, e_max: float) -> float:
    """One engagement step (seed paper, Section III.A; docs/model.md#engagement-dynamics)."""
    if optimal:
        if h >= 0.0:
            return e + eta1 * h * (e_max - e)
        return e - eta2 * h * (e_min - e)
    return e + eta2 * (e_min - e)


@numba.njit(cache=True, inline="always")
def reward(e: float, e_prev: float, lam: float, e_min: float, e_max: float) -> float:
    """r = (1 - lam) (e - c) / h + lam * 2 (e - e_prev), c and h the centre and half-range."""
    half = 0.5 * (e_max - e_min)
    centre = e_min + half
    return (1.0 - lam) * (e - centre) / half + lam * 2.0 * (e - e_prev)


@numba.njit(cache=True, inline="always")
def reward_split(level: float, change: float, lam: float, e_min: float, e_max: float) -> float:
    """The reward with its level and change terms from different sources:
    ``(1 - lam) (level - c) / h + lam * 2 * change`` (``reward(e, p)`` is
    ``reward_split(e, e - p)``, to the bit)."""
    half = 0.5 * (e_max - e_min)
    centre = e_min + half
    return (1.0 - lam) * (level - centre) / half + lam * 2.0 * change
