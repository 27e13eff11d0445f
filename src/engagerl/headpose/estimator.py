"""Engagement estimated from head pose (seed paper, Section III.B; docs/model.md#head-pose-channel).

The paper gives the outline; every choice it leaves open is a named task setting
(:class:`engagerl.task.TaskConfig`, fields ``sigma_n``, ``hp_*``, ``cube_yaws``) and
``docs/reproduction.md`` states the values used and why.

Observation model (the simulated person and the head-pose tracker), one trial:

* the person's head yaw is drawn ``hp_n_obs`` times from a normal distribution centred on the
  yaw of the cube the robot points at, with standard deviation ``s = hp_k * |theta - mu*|``
  degrees ("proportional to the absolute difference between the action parameter executed by
  the robot and its optimal value"); when the robot points at a cube that is not the expected
  one the person is disengaged and ``s = hp_k * hp_wrong_spread``;
* the tracker adds Gaussian measurement noise of standard deviation ``sigma_n`` degrees.

Estimator (what the robot computes from the observations ``y_1..y_n``, relative to the pointed
cube's yaw):

* MSD, the "mean standard deviation" of the yaw: the root-mean-square deviation from the pointed
  cube (``hp_msd_reference='cube'``) or the sample standard deviation about the observations' own
  mean (``'mean'``);
* optionally (``hp_noise_correction``) the known measurement variance is subtracted:
  ``MSD^2 <- max(0, MSD^2 - sigma_n^2)``;
* ``d = MSD / hp_k`` is the parameter error that this spread implies, and
  ``H_hat = 2 (exp(-d^2 / (2 hp_width^2)) - 0.5)`` the re-engagement it implies (the person's H of
  Section III.A with the estimator's width);
* the estimate follows the person's own engagement dynamics driven by ``H_hat``
  (``hp_map='dynamics'``: ``e_hat += eta1 H_hat (e_max - e_hat)`` for ``H_hat >= 0``,
  ``e_hat -= eta2 H_hat (e_min - e_hat)`` otherwise), or is read off instantly
  (``hp_map='instant'``: ``e_hat = e_min + (e_max - e_min) (H_hat + 1) / 2``);
* the reward is the task's reward computed from ``e_hat`` in place of ``e``:
  ``r = (1 - lam) (e_hat - c) / h + lam * 2 (e_hat - e_hat_prev)``; with
  ``hp_reward_delta='true'`` (a reading, simulation only) its change term is the real
  engagement's, ``lam * 2 (e - e_prev)``.

:func:`engagerl.kernels.headpose.headpose_respond` is the jitted trial the kernel calls;
:class:`EngagementEstimator` is the same estimator for real yaw samples (degrees), for a robot
with a head-pose tracker, configured by :class:`HeadposeConfig` (the estimator's settings under
their own names, ``k`` for the task's ``hp_k``; :data:`engagerl.headpose.TASK_SETTINGS` maps
them), which a served session's ``"headpose"`` and ``engagerl estimate`` use too.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from engagerl.errors import UsageError
from engagerl.headpose import TASK_SETTINGS
from engagerl.kernels.headpose import estimate_step, implied_h
from engagerl.task import HP_MAPS, HP_MSD_REFERENCES, TaskConfig

MSD_REFERENCES = HP_MSD_REFERENCES
"""What the yaw deviation is measured from: the pointed cube, or the observations' mean."""
ESTIMATE_MAPS = HP_MAPS
"""How H_hat becomes e_hat: the person's engagement dynamics, or an instantaneous reading."""


# ---------------------------------------------------------------------------------------
# The estimator for real yaw samples.
def chi2_cdf(x: float, dof: int) -> float:
    """P(X <= x) for X ~ chi-square with a whole number `dof` of degrees of freedom.

    Exact through the regularised lower gamma function P(dof/2, x/2) and its recursion
    P(a + 1, y) = P(a, y) - y^a e^-y / Gamma(a + 1), started at P(1, y) = 1 - e^-y (even
    dof) or P(1/2, y) = erf(sqrt(y)) (odd dof); the terms are taken in logs, so large dof
    do not underflow. (Kept here so the estimator needs no SciPy on a robot.)
    """
    if dof < 1:
        raise ValueError("dof must be >= 1")
    if x <= 0.0:
        return 0.0
    y = 0.5 * x
    if dof % 2 == 0:
        a, p = 1.0, -math.expm1(-y)
    else:
        a, p = 0.5, math.erf(math.sqrt(y))
    log_y = math.log(y)
    while a < 0.5 * dof - 1e-9:
        p -= math.exp(a * log_y - y - math.lgamma(a + 1.0))
        a += 1.0
    return min(1.0, max(0.0, p))


@functools.lru_cache(maxsize=256)
def chi2_ppf(q: float, dof: int) -> float:
    """The `q` quantile of chi-square with `dof` degrees of freedom (bisection on
    :func:`chi2_cdf` to about 1e-12 relative). Cached: an estimator asks for the same two
    quantiles every trial."""
    if not 0.0 < q < 1.0:
        raise ValueError("q must lie in (0, 1)")
    lo, hi = 0.0, max(1.0, 2.0 * dof)
    while chi2_cdf(hi, dof) < q:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


_TASK = TaskConfig()  # the defaults: those of the task the reproduction is calibrated on

@dataclass(frozen=True)
class HeadposeConfig:
    """How a trial's head-yaw samples become the engagement estimate e_hat and the reward:
    the one configuration of :class:`EngagementEstimator`, of a served session's
    ``"headpose"`` and of ``engagerl estimate``.

    Each default is the task's (:class:`~engagerl.task.TaskConfig`, the setting named in
    :data:`TASK_SETTINGS`), on which the reproduction is calibrated; in particular ``width``
    is ``hp_width`` = 10 (an earlier estimator defaulted to sqrt(10), unlike the task and the
    server). :meth:`from_task` reads a task's settings."""

    sigma_n: float = _TASK.sigma_n
    """standard deviation of the tracker's measurement noise (degrees, >= 0)"""
    k: float = _TASK.hp_k
    """yaw spread per unit of parameter error (degrees per unit, > 0)"""
    width: float = _TASK.hp_width
    """width of the re-engagement function used to turn MSD / k into H_hat (> 0)"""
    noise_correction: bool = _TASK.hp_noise_correction
    """subtract sigma_n^2 from the squared MSD before inverting it"""
    msd_reference: str = _TASK.hp_msd_reference
    """'cube' (RMS deviation from the pointed object) or 'mean' (sample standard deviation)"""
    mapping: str = _TASK.hp_map
    """'dynamics' (engagement dynamics on H_hat) or 'instant' (e_hat read off H_hat)"""
    confidence: float = 0.95
    """confidence level of the estimate's interval, in (0, 1)"""
    eta1: float = _TASK.eta1
    """re-engagement rate of the estimate's dynamics, in [0, 1]"""
    eta2: float = _TASK.eta2
    """forgetting rate of the estimate's dynamics, in [0, 1]"""
    e0: float = _TASK.e0
    """initial estimate, in [e_min, e_max]"""
    e_min: float = _TASK.e_min
    """lowest engagement"""
    e_max: float = _TASK.e_max
    """highest engagement (> e_min)"""
    lam: float = _TASK.lam
    """weight of the change of e_hat in the reward computed from it, in [0, 1]"""

    def __post_init__(self) -> None:
        for f in fields(self):
            x = getattr(self, f.name)
            if f.type == "float" and (isinstance(x, bool) or not isinstance(x, (int, float))
                                      or not math.isfinite(x)):
                raise UsageError(f"head-pose setting {f.name}={x!r} must be a finite number")
            if f.type == "bool" and not isinstance(x, bool):
                raise UsageError(f"head-pose setting {f.name}={x!r} must be true or false")
        if not (self.k > 0 and self.width > 0 and self.sigma_n >= 0):
            raise UsageError("head-pose settings need k > 0, width > 0 and sigma_n >= 0")
        if self.msd_reference not in MSD_REFERENCES:
            raise UsageError(f"msd_reference={self.msd_reference!r}; valid: "
                             f"{', '.join(MSD_REFERENCES)}")
        if self.mapping not in ESTIMATE_MAPS:
            raise UsageError(f"mapping={self.mapping!r}; valid: {', '.join(ESTIMATE_MAPS)}")
        if not 0.0 < self.confidence < 1.0:
            raise UsageError("confidence must lie in (0, 1)")
        for name in ("eta1", "eta2", "lam"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UsageError(f"head-pose setting {name}={getattr(self, name)!r} must lie "
                                 "in [0, 1]")
        if not self.e_min < self.e_max:
            raise UsageError("head-pose settings need e_min < e_max")
        if not self.e_min <= self.e0 <= self.e_max:
            raise UsageError("head-pose settings need e_min <= e0 <= e_max")

    @classmethod
    def from_task(cls, task: TaskConfig, confidence: float = 0.95) -> HeadposeConfig:
        """The settings of ``task`` (each field from the task setting :data:`TASK_SETTINGS`
        names), with ``confidence`` for the interval."""
        if not isinstance(task, TaskConfig):
            raise UsageError("from_task needs a TaskConfig")
        return cls(confidence=confidence,
                   **{name: getattr(task, alias) for name, alias in TASK_SETTINGS.items()})


class EngagementEstimator:
    """Online engagement estimate from real head-yaw samples, for a robot's head-pose tracker.

    >>> est = EngagementEstimator(HeadposeConfig(k=1.0, sigma_n=1.0))
    >>> est = EngagementEstimator(k=1.0, sigma_n=1.0)   # the same: the config's fields
    >>> e_hat = est.update([1.0, -0.5, 0.2, 0.1, -1.2], target_yaw=0.0)

    Each :meth:`update` takes one trial's yaw samples (degrees) and the yaw of the object the
    robot points at, and returns the new estimate ``e_hat``. The configuration is
    :attr:`config`, a :class:`HeadposeConfig` (its fields read through: ``est.k`` is
    ``est.config.k``); keywords given beside it replace its fields. The learned state is
    ``e_hat`` and the last trial's ``msd``, ``h_hat`` and ``interval``.

    ``interval`` is a (low, high) range of the new estimate at ``confidence``: with n samples,
    ``n' MSD^2 / (s^2 + sigma_n^2)`` is chi-square with n' degrees of freedom (n' = n about the
    cube, n - 1 about the mean), which bounds the person's spread s and so H_hat; its width grows
    with the measurement noise.
    """

    def __init__(self, config: HeadposeConfig | None = None, *, sigma_n: float | None = None,
                 k: float | None = None, width: float | None = None,
                 noise_correction: bool | None = None, msd_reference: str | None = None,
                 mapping: str | None = None, confidence: float | None = None,
                 eta1: float | None = None, eta2: float | None = None, e0: float | None = None,
                 e_min: float | None = None, e_max: float | None = None,
                 lam: float | None = None) -> None:
        given: dict[str, Any] = {"sigma_n": sigma_n, "k": k, "width": width,
                                 "noise_correction": noise_correction,
                                 "msd_reference": msd_reference,
                                 "mapping": mapping, "confidence": confidence, "eta1": eta1,
                                 "eta2": eta2, "e0": e0, "e_min": e_min, "e_max": e_max,
                                 "lam": lam}
        base = HeadposeConfig() if config is None else config
        self.config = replace(base, **{n: v for n, v in given.items() if v is not None})
        """the estimator's settings"""
        self.e_hat = self.config.e0
        self.msd = math.nan
        self.h_hat = math.nan
        self.interval: tuple[float, float] = (math.nan, math.nan)

    def __getattr__(self, name: str) -> Any:
        # the settings read through to the config (called only for names not found otherwise)
        if name in _CONFIG_FIELDS:
            return getattr(self.__dict__["config"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __repr__(self) -> str:
        return f"EngagementEstimator({self.config!r}, e_hat={self.e_hat!r})"

    @classmethod
    def from_task(cls, task: object) -> EngagementEstimator:
        """The estimator a simulated robot uses under a :class:`~engagerl.task.TaskConfig`."""
        if not isinstance(task, TaskConfig):
            raise UsageError("from_task needs a TaskConfig")
        return cls(HeadposeConfig.from_task(task))

    # -- one trial ---------------------------------------------------------------------------
    def _deviations(self, yaws: Sequence[float] | np.ndarray, target_yaw: float) -> np.ndarray:
        y = np.asarray(yaws, dtype=np.float64)
        if y.ndim != 1 or y.size == 0 or not np.all(np.isfinite(y)):
            raise UsageError("yaw samples must be a non-empty 1-D sequence of finite degrees")
        if not math.isfinite(float(target_yaw)):
            raise UsageError("target_yaw must be a finite angle in degrees")
        if self.config.msd_reference == "mean" and y.size < 2:
            raise UsageError("msd_reference='mean' needs at least two yaw samples per trial")
        return y - float(target_yaw)

    def _msd2(self, dev: np.ndarray) -> tuple[float, int]:
        if self.config.msd_reference == "mean":
            return float(np.var(dev, ddof=1)), dev.size - 1
        return float(np.mean(dev * dev)), dev.size

    def _h(self, msd2: float) -> float:
        c = self.config
        return float(implied_h(msd2, c.k, c.width, c.sigma_n, c.noise_correction))

    def _step(self, e_hat: float, h: float) -> float:
        c = self.config
        return float(estimate_step(e_hat, h, c.mapping == "instant", c.eta1, c.eta2, c.e_min,
                                   c.e_max))

    def implied_h(self, yaws: Sequence[float] | np.ndarray, target_yaw: float) -> float:
        """H_hat of one trial's samples (sets :attr:`msd`; does not move the estimate)."""
        msd2, _ = self._msd2(self._deviations(yaws, target_yaw))
        self.msd = math.sqrt(msd2)
        return self._h(msd2)

    def spread_interval(self, msd2: float, dof: int) -> tuple[float, float]:
        """Range of the person's spread s (degrees) consistent with ``msd2`` at ``confidence``."""
        alpha = 1.0 - self.config.confidence
        lo_q, hi_q = chi2_ppf(1.0 - alpha / 2.0, dof), chi2_ppf(alpha / 2.0, dof)
        total_lo, total_hi = dof * msd2 / lo_q, dof * msd2 / max(hi_q, 1e-300)
        n2 = self.config.sigma_n * self.config.sigma_n
        return math.sqrt(max(0.0, total_lo - n2)), math.sqrt(max(0.0, total_hi - n2))

    def update(self, yaws: Sequence[float] | np.ndarray, target_yaw: float) -> float:
        """Fold in one trial's yaw samples; return the new estimate ``e_hat``."""
        dev = self._deviations(yaws, target_yaw)
        msd2, dof = self._msd2(dev)
        self.msd = math.sqrt(msd2)
        self.h_hat = self._h(msd2)
        s_lo, s_hi = self.spread_interval(msd2, dof)
        # H at the bounds of the spread, read as the point estimate reads the MSD: the expected
        # squared MSD at spread s is s^2 + sigma_n^2 (and _h removes sigma_n^2 if correcting).
        n2 = self.config.sigma_n ** 2
        h_hi, h_lo = self._h(s_lo * s_lo + n2), self._h(s_hi * s_hi + n2)
        previous = self.e_hat
        self.e_hat = self._step(previous, self.h_hat)
        self.interval = (self._step(previous, h_lo), self._step(previous, h_hi))
        return self.e_hat

    def reset(self) -> None:
        """Forget the learned state (back to e0)."""
        self.e_hat = self.config.e0
        self.msd = math.nan
        self.h_hat = math.nan
        self.interval = (math.nan, math.nan)


_CONFIG_FIELDS = frozenset(f.name for f in fields(HeadposeConfig))
if set(TASK_SETTINGS) != _CONFIG_FIELDS - {"confidence"}:  # one spelling each, no drift
    raise AssertionError("engagerl.headpose.TASK_SETTINGS must name every HeadposeConfig "
                         "field but confidence")
