"""The online agent and the Gymnasium environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import engagerl.envs  # noqa: F401  (registers engagerl/TCDS-v0)
from conftest import run_episode
from engagerl.agent import OnlineAgent
from engagerl.engine import AgentOptions, simulate
from engagerl.errors import UsageError
from engagerl.models import preset_params
from engagerl.task import TaskConfig


def test_env_passes_checker():
    check_env(gym.make("engagerl/TCDS-v0").unwrapped, skip_render_check=True)


@pytest.mark.parametrize("model", ["meta", "fixed", "sigma2q", "hybrid", "kalman-ql"])
def test_online_agent_in_env_equals_batched_run(model):
    # The batch reuses the decision's outputs when the next state is the same (one-state
    # task); the online agent recomputes them from the features: both must agree exactly.
    task = TaskConfig(blocks=2, block_length=500)
    env = gym.make("engagerl/TCDS-v0", task=task)
    es = run_episode(env, OnlineAgent(model, preset="tcds-best", seed=5), seed=0)
    batch = simulate(model, preset_params(model, "tcds-best"), runs=1, seed=5, task=task,
                     trace=True)
    assert batch.trace is not None
    np.testing.assert_array_equal(es, batch.trace["engagement"][0])
    # same seed, same rollout
    es2 = run_episode(env, OnlineAgent(model, preset="tcds-best", seed=5), seed=0)
    np.testing.assert_array_equal(es, es2)


def test_online_agent_sigma_trend_equals_batched_run():
    # The seed paper's Eq. 8 sigma rule, in the robot's loop and in the batch.
    task = TaskConfig(blocks=2, block_length=300)
    env = gym.make("engagerl/TCDS-v0", task=task)
    es = run_episode(env, OnlineAgent("meta", preset="tcds-best", seed=3, sigma_trend=True), 0)
    batch = simulate("meta", preset_params("meta", "tcds-best"), runs=1, seed=3, task=task,
                     trace=True, agent=AgentOptions(sigma_trend=True))
    assert batch.trace is not None
    np.testing.assert_array_equal(es, batch.trace["engagement"][0])
    plain = simulate("meta", preset_params("meta", "tcds-best"), runs=1, seed=3, task=task,
                     trace=True)
    assert plain.trace is not None
    assert not np.array_equal(plain.trace["sigma"][0], batch.trace["sigma"][0])
    with pytest.raises(UsageError, match="meta and meta-2 only"):
        OnlineAgent("kalman-ql", sigma_trend=True)


def test_online_agent_api():
    agent = OnlineAgent("hybrid", {"bonus": 4}, n_features=3)
    with pytest.raises(UsageError, match="act"):
        agent.learn(0.1)
    d = agent.act([1.0, 0.0, 0.5])
    assert 1 <= d.action <= 6 and -100 <= d.param <= 100
    d = agent.learn(0.2, [0.0, 1.0, 0.0])
    assert agent.probabilities.sum() == pytest.approx(1.0)
    assert 0.1 <= agent.sigma <= 40
    with pytest.raises(UsageError, match="features"):
        agent.learn(0.1, [1.0])
    with pytest.raises(UsageError, match="unknown parameter"):
        OnlineAgent("meta", {"alpha": 1})
    with pytest.raises(UsageError, match="not a number"):
        agent.learn("x")  # type: ignore[arg-type]
