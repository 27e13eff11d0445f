"""The Gymnasium faces agree (issue 26): one action check, a render mode each, one numbering of
``info["optimal_action"]`` (0-based, as the action's index), and the checker still passes."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import engagerl.envs  # noqa: E402, F401  (registers the environments)
from engagerl.errors import UsageError  # noqa: E402

HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
SHORT = {"blocks": 1, "block_length": 5}
IDS = ["engagerl/TCDS-v0", "engagerl/Headpose-v0",
       pytest.param("engagerl/Scene-v0",
                    marks=pytest.mark.skipif(not HAS_MUJOCO, reason="needs the scene extra"))]


@pytest.fixture(params=IDS)
def env(request):
    e = gym.make(request.param, **SHORT).unwrapped
    e.reset(seed=0)
    yield e
    e.close()


BAD_ACTIONS = {
    "nan": ((5, np.array([np.nan], np.float32)), "must be a finite number"),
    "inf": ((5, np.array([-np.inf], np.float32)), "must be a finite number"),
    "index n": ((6, np.array([0.0], np.float32)), "index 6 is outside 0..5"),
    "index -1": ((-1, np.array([0.0], np.float32)), "index -1 is outside 0..5"),
    "float index": ((2.5, np.array([0.0], np.float32)), "must be a whole number"),
    "two params": ((1, np.array([0.0, 1.0], np.float32)), "must be one number, got 2"),
    "text param": ((1, "fast"), "is not a number"),
    "not a pair": (3, "an action is a pair"),
}


@pytest.mark.parametrize("case", list(BAD_ACTIONS))
def test_bad_actions_refused_alike(env, case):
    action, fragment = BAD_ACTIONS[case]
    with pytest.raises(ValueError, match=fragment) as exc:
        env.step(action)
    assert isinstance(exc.value, UsageError)
    *_, info = env.step((5, np.array([-50.0], np.float32)))
    assert info["step"] == 1  # the refused action took no step


def test_same_message_on_every_face():
    ids = [i if isinstance(i, str) else i.values[0] for i in IDS]
    if not HAS_MUJOCO:
        ids = ids[:2]
    for action, _ in BAD_ACTIONS.values():
        messages = set()
        for env_id in ids:
            e = gym.make(env_id, **SHORT).unwrapped
            e.reset(seed=0)
            with pytest.raises(ValueError) as exc:
                e.step(action)
            messages.add(str(exc.value))
            e.close()
        assert len(messages) == 1, messages


def test_nan_never_reaches_engagement(env):
    with pytest.raises(ValueError):
        env.step((5, np.array([np.nan], np.float32)))
    _, r, *_, info = env.step((5, np.array([-50.0], np.float32)))
    assert np.isfinite(r) and np.isfinite(info["engagement"])


def test_parameter_outside_the_box_is_clipped(env):
    a = env.step((5, np.array([1e30], np.float32)))
    env.reset(seed=0)
    b = env.step((5, np.array([env.task.param_max], np.float32)))
    assert a[1] == b[1] and a[4]["engagement"] == b[4]["engagement"]


def test_optimal_action_is_the_action_index(env):
    """0-based, so that an agent's index compares with it; OnlineAgent, logs and the server
    count 1..n (the default first block's optimum is the paper's action 6: index 5)."""
    _, info = env.reset(seed=0)
    assert info["optimal_action"] == 5
    e0 = info["engagement"]
    *_, info = env.step((info["optimal_action"], np.array([info["mu_star"]], np.float32)))
    assert info["engagement"] > e0  # the env rewards the index it reports
    env.reset(seed=0)
    *_, other = env.step((0, np.array([info["mu_star"]], np.float32)))
    assert other["engagement"] < e0


@pytest.mark.parametrize("env_id", IDS)
def test_render_mode_on_every_face(env_id):
    pytest.importorskip("matplotlib")
    if env_id == "engagerl/Scene-v0":
        pytest.skip("the scene's camera needs a GL context: tests/test_scene.py")
    env = gym.make(env_id, render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    for _ in range(3):
        env.step((5, np.array([-50.0], np.float32)))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    plain = gym.make(env_id, **SHORT)
    plain.reset(seed=0)
    assert plain.render() is None


@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")
@pytest.mark.parametrize("env_id", IDS)
def test_unknown_render_mode_refused(env_id):
    # ("human" is gymnasium's: gym.make wraps an rgb_array env in HumanRendering)
    with pytest.raises(UsageError, match="render_mode='ansi'; valid: None, 'rgb_array'"):
        gym.make(env_id, render_mode="ansi", **SHORT)


def test_headpose_passes_the_checker_with_rendering():
    pytest.importorskip("matplotlib")
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make("engagerl/Headpose-v0", render_mode="rgb_array", **SHORT).unwrapped,
              skip_render_check=False)
    check_env(gym.make("engagerl/Headpose-v0", **SHORT).unwrapped)
