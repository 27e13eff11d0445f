"""The checks every environment of the task makes, in one place: an action, a render mode.

``engagerl/TCDS-v0``, ``engagerl/Headpose-v0`` and ``engagerl/Scene-v0`` take the same hybrid
action ``(index, [parameter])`` and refuse the same mistakes with the same words, so that an
agent moved from one face to another meets no new behaviour: a NaN or infinite parameter
(which would make engagement, and the estimated reward, NaN for the rest of the episode), an
index outside ``0..n_actions - 1`` or not a whole number, a parameter that is not one number.
A parameter outside the box is clipped to it, as the box's bounds are the movement's limits.

Action indices are 0-based here, as Gymnasium's ``Discrete`` space counts; session logs, the
server and :class:`engagerl.agent.OnlineAgent` number the same actions 1..n.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from engagerl.errors import UsageError
from engagerl.task import TaskConfig

RENDER_MODES = ("rgb_array",)
"""Render modes of the task's environments (``None``, the default, renders nothing)."""


def check_render_mode(render_mode: str | None, env_id: str) -> str | None:
    """``render_mode`` itself when it is ``None`` or one of :data:`RENDER_MODES`."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise UsageError(f"{env_id}: render_mode={render_mode!r}; valid: None, "
                         f"{', '.join(map(repr, RENDER_MODES))}")
    return render_mode


def check_action(action: Any, task: TaskConfig) -> tuple[int, float]:
    """(index, parameter) of a hybrid action ``(a, [theta])``, checked; theta clipped to
    ``[param_min, param_max]``. A mistake is a :class:`UsageError` (a ``ValueError``)."""
    if isinstance(action, (str, bytes)) or not isinstance(action, (Sequence, np.ndarray)) \
            or len(action) != 2:
        raise UsageError(f"an action is a pair (index, [parameter]), not {action!r}")
    a, param = action
    a_arr = np.asarray(a)
    if a_arr.ndim != 0 or a_arr.dtype.kind not in "iu":
        raise UsageError(f"the action's index {a!r} must be a whole number in "
                         f"0..{task.n_actions - 1}")
    index = int(a_arr)
    if not 0 <= index < task.n_actions:
        raise UsageError(f"the action's index {index} is outside 0..{task.n_actions - 1}")
    try:
        p = np.asarray(param, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise UsageError(f"the action's parameter {param!r} is not a number") from None
    if p.size != 1:
        raise UsageError(f"the action's parameter must be one number, got {p.size}")
    theta = float(p[0])
    if not np.isfinite(theta):
        raise UsageError(f"the action's parameter is {theta}; it must be a finite number "
                         f"(it is clipped to [{task.param_min:g}, {task.param_max:g}])")
    return index, min(max(theta, task.param_min), task.param_max)


__all__ = ["RENDER_MODES", "check_action", "check_render_mode"]
