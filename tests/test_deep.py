"""Deep baselines (extra ``deep``): the flat-action wrapper, the head-pose environment, MP-DQN
on a task whose answer is known, and the online scoring API. Skipped without the extra."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("torch", reason="the deep extra is not installed (pip install "
                    "torch==2.13.0 && pip install -e '.[deep]')")
pytest.importorskip("stable_baselines3", reason="the deep extra is not installed")

import torch  # noqa: E402
from gymnasium.utils.env_checker import check_env as gym_check_env  # noqa: E402
from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

import engagerl.envs  # noqa: E402,F401  (registers engagerl/TCDS-v0)
from engagerl.deep import DEEP_AGENTS, run_online  # noqa: E402
from engagerl.deep.online import agent_config, make_task_env  # noqa: E402
from engagerl.deep.pdqn import PDQN, PDQNConfig, QNetwork, to_param, train_online  # noqa: E402
from engagerl.engine import drive  # noqa: E402
from engagerl.envs.headpose import HeadposeEnv  # noqa: E402
from engagerl.envs.tcds import TCDSEnv  # noqa: E402
from engagerl.envs.wrappers import FlatHybridAction, flat_to_hybrid  # noqa: E402
from engagerl.errors import UsageError  # noqa: E402
from engagerl.task import TaskConfig  # noqa: E402

torch.set_num_threads(1)


# -- FlatHybridAction -----------------------------------------------------------------------
def test_flat_action_bins_and_parameter_line():
    n, lo, hi = 6, -100.0, 100.0
    edge = -1.0 + 2.0 / 6  # first bin is [-1, -2/3)
    assert flat_to_hybrid(np.array([-1.0, -1.0]), n, lo, hi)[0] == 0
    assert flat_to_hybrid(np.array([edge - 1e-9, 0.0]), n, lo, hi)[0] == 0
    assert flat_to_hybrid(np.array([edge + 1e-9, 0.0]), n, lo, hi)[0] == 1
    assert flat_to_hybrid(np.array([1.0, 0.0]), n, lo, hi)[0] == 5  # last bin includes 1
    assert flat_to_hybrid(np.array([0.9, 0.0]), n, lo, hi)[0] == 5
    for u1, theta in ((-1.0, -100.0), (0.0, 0.0), (0.5, 50.0), (1.0, 100.0), (3.0, 100.0),
                      (-7.0, -100.0)):
        assert flat_to_hybrid(np.array([0.0, u1]), n, lo, hi)[1][0] == pytest.approx(theta)
    # every bin is reached, equally often on a uniform grid of u0
    ks = [flat_to_hybrid(np.array([u, 0.0]), n, lo, hi)[0] for u in np.linspace(-1, 1, 601)]
    assert np.bincount(ks).tolist() == [100, 100, 100, 100, 100, 101]


def test_flat_action_reverse_is_an_inverse():
    env = FlatHybridAction(gym.make("engagerl/TCDS-v0"))
    for k in range(6):
        for theta in (-100.0, -37.5, 0.0, 80.0):
            a, th = env.action(env.reverse_action((k, np.array([theta]))))
            assert a == k and th[0] == pytest.approx(theta, abs=1e-4)


def test_flat_action_passes_sb3_check_env_on_both_tasks():
    sb3_check_env(FlatHybridAction(gym.make("engagerl/TCDS-v0")), warn=True)
    sb3_check_env(FlatHybridAction(HeadposeEnv(blocks=1, block_length=50)), warn=True)


def test_flat_action_drives_the_task():
    env = FlatHybridAction(TCDSEnv(blocks=1, block_length=20))
    env.reset(seed=0)
    # u = (0.9, -0.5) is (object 6, parameter -50), the first block's optimum: engagement rises
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.9, -0.5], dtype=np.float32))
    assert info["engagement"] > 9.0
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-0.9, -0.5], dtype=np.float32))  # object 1: decays
    assert info["engagement"] < 5.0


def test_flat_action_rejects_other_spaces():
    with pytest.raises(UsageError, match="Tuple"):
        FlatHybridAction(gym.make("CartPole-v1"))


# -- HeadposeEnv ----------------------------------------------------------------------------
def test_headpose_env_passes_gymnasium_check_env():
    gym_check_env(HeadposeEnv(blocks=1, block_length=50), skip_render_check=True)


def test_headpose_env_replays_the_kernel_task_exactly():
    """True engagement and head-pose reward equal the kernel's task driven by the same
    decisions with the same person stream (engine.drive, seed = person_key)."""
    mu = (5.0,) * 30 + (10.0,) * 30
    task = TaskConfig(reward_source="headpose", n_actions=2, cube_yaws=(0.0, 20.0),
                      schedule=((1, 5.0),),
                      a_star=(1,) * 60, mu_star=mu, sigma_n=2.0, width=3.0)
    env = HeadposeEnv(task=task)
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    acts, thetas, e, r = [1], [0.0], [task.e0], [0.0]
    for _ in range(60):
        a, th = int(rng.integers(2)), float(rng.uniform(0, 15))
        _, rew, _, truncated, info = env.step((a, np.array([th], dtype=np.float32)))
        acts.append(a + 1)
        thetas.append(th)
        e.append(info["engagement"])
        r.append(rew)
    assert truncated
    e_k, r_k = drive(np.array(acts), np.array(thetas), task=task, seed=env.person_key, run=0)
    np.testing.assert_allclose(e, e_k, atol=1e-12)
    np.testing.assert_allclose(r, r_k, atol=1e-12)
    assert np.ptp(np.array(r) - np.array(TCDSEnvRewards(task, acts, thetas))) > 0.01


def TCDSEnvRewards(task, acts, thetas):  # noqa: N802
    """The true-engagement rewards of the same decisions (to show the head-pose ones differ)."""
    env = TCDSEnv(task=TaskConfig(**{**task.__dict__, "reward_source": "engagement"}))
    env.reset(seed=0)
    out = [0.0]
    for a, th in zip(acts[1:], thetas[1:], strict=True):
        out.append(env.step((a - 1, np.array([th], dtype=np.float32)))[1])
    return out


# -- MP-DQN -----------------------------------------------------------------------------------
class OneStateTask(gym.Env):
    """One state, episodes of one decision: r = c_k - ((theta - m_k) / 5)^2, theta in [0, 10].

    The best decision is known: action 1 with theta = 7 (r = 1)."""

    C = (0.2, 1.0, 0.5)
    M = (2.0, 7.0, 4.0)

    def __init__(self):
        self.action_space = gym.spaces.Tuple((gym.spaces.Discrete(3),
                                              gym.spaces.Box(0.0, 10.0, (1,), np.float32)))
        self.observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action):
        k, theta = action
        r = self.C[k] - ((float(theta[0]) - self.M[k]) / 5.0) ** 2
        return np.ones(1, np.float32), r, True, False, {}


# Single-pass P-DQN fits the parameter less precisely (Bester et al.'s point: Q(s, k, .) also
# depends on the other actions' parameters), so it gets more steps and a wider tolerance.
@pytest.mark.parametrize("multi_pass, steps, tol", [(True, 800, 0.5), (False, 1200, 1.5)],
                         ids=["mp-dqn", "p-dqn"])
def test_pdqn_finds_the_known_best_action_and_parameter(multi_pass, steps, tol):
    cfg = PDQNConfig(multi_pass=multi_pass, epsilon_steps=300, learning_starts=32,
                     learning_rate_actor=1e-3)
    agent, rewards = train_online(OneStateTask(), cfg, steps=steps, seed=0)
    k, params = agent.greedy(np.ones(1, np.float32))
    assert k == 1
    assert to_param(params[1], 0.0, 10.0) == pytest.approx(7.0, abs=tol)
    assert rewards[-100:].mean() > 0.8  # near the optimum 1 while still exploring (eps 0.05)


class TwoStepTask(gym.Env):
    """State A: action 0 ends the episode with r = 0.5; action 1 gives r = 0 and leads to state
    B, where action 0 ends it with r = 1 - ((theta - 7) / 5)^2 and action 1 with r = -1. With
    discount gamma, Q(B, 0) = 1 at theta = 7 and Q(A, 1) = gamma max_k Q(B, k) = gamma, so
    action 1 is best in A when gamma > 0.5 and action 0 when gamma < 0.5: the answer depends
    on the bootstrapped target (its max and its gamma), and the values on the terminal mask
    (without it Q(B, 0) would be 1 / (1 - gamma))."""

    def __init__(self):
        self.action_space = gym.spaces.Tuple((gym.spaces.Discrete(2),
                                              gym.spaces.Box(0.0, 10.0, (1,), np.float32)))
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
        self._in_b = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._in_b = False
        return np.array([1, 0], np.float32), {}

    def step(self, action):
        k, theta = action
        if self._in_b:
            r = 1.0 - ((float(theta[0]) - 7.0) / 5.0) ** 2 if k == 0 else -1.0
            return np.array([0, 1], np.float32), r, True, False, {}
        if k == 0:
            return np.array([1, 0], np.float32), 0.5, True, False, {}
        self._in_b = True
        return np.array([0, 1], np.float32), 0.0, False, False, {}


@pytest.mark.parametrize("gamma, best_in_a", [(0.9, 1), (0.2, 0)])
def test_pdqn_bootstraps_through_the_next_state(gamma, best_in_a):
    # epsilon_end 0.3: state B keeps being visited when A's best action ends the episode
    cfg = PDQNConfig(gamma=gamma, epsilon_steps=300, epsilon_end=0.3, learning_starts=32,
                     learning_rate_actor=1e-3)
    agent, _ = train_online(TwoStepTask(), cfg, steps=1000, seed=0)
    a, b = np.array([1, 0], np.float32), np.array([0, 1], np.float32)
    assert agent.greedy(a)[0] == best_in_a
    k_b, params_b = agent.greedy(b)
    assert k_b == 0 and to_param(params_b[0], 0.0, 10.0) == pytest.approx(7.0, abs=1.0)
    with torch.no_grad():
        q = {name: agent.q(torch.from_numpy(s)[None], agent.actor(torch.from_numpy(s)[None]))[0]
             for name, s in (("a", a), ("b", b))}
    assert float(q["b"][0]) == pytest.approx(1.0, abs=0.25)
    assert float(q["a"][1]) == pytest.approx(gamma, abs=0.25)
    assert float(q["a"][0]) == pytest.approx(0.5, abs=0.25)


def test_pdqn_epsilon_decays_linearly_then_stays():
    agent = PDQN(1, 3, PDQNConfig(epsilon_start=1.0, epsilon_end=0.1, epsilon_steps=100), 0)
    for steps, eps in ((0, 1.0), (50, 0.55), (100, 0.1), (10_000, 0.1)):
        agent.steps = steps
        assert agent.epsilon() == pytest.approx(eps)


def test_mp_dqn_pass_k_sees_only_parameter_k():
    torch.manual_seed(0)
    s = torch.ones(4, 5)
    x = torch.rand(4, 3) * 2 - 1
    for multi_pass in (True, False):
        q = QNetwork(5, 3, 16, 1, multi_pass)
        x2 = x.clone()
        x2[:, 2] += 0.5  # change only action 2's parameter
        d = (q(s, x2) - q(s, x)).abs()
        if multi_pass:
            assert torch.all(d[:, :2] == 0) and torch.all(d[:, 2] > 0)
        else:
            assert torch.all(d[:, :2] > 0)  # P-DQN's single pass mixes the parameters


def test_pdqn_is_deterministic_given_the_seed():
    cfg = PDQNConfig(learning_starts=16, batch_size=16)
    _, r1 = train_online(OneStateTask(), cfg, steps=120, seed=3)
    _, r2 = train_online(OneStateTask(), cfg, steps=120, seed=3)
    _, r3 = train_online(OneStateTask(), cfg, steps=120, seed=4)
    assert np.array_equal(r1, r2) and not np.array_equal(r1, r3)


# -- run_online -------------------------------------------------------------------------------
SMALL = {"blocks": 2, "block_length": 100}
QUICK = {"ppo": {"n_steps": 32, "batch_size": 32}, "sac": {"learning_starts": 20},
         "pdqn": {"learning_starts": 20}}


@pytest.mark.parametrize("agent", DEEP_AGENTS)
def test_run_online_shape_range_and_run_independence(agent):
    budget = {"params": QUICK[agent]}
    both = run_online(agent, SMALL, steps=120, runs=2, seed=5, budget=budget)
    second = run_online(agent, SMALL, steps=120, runs=1, seed=5, budget=budget, first_run=1)
    assert both.shape == (2, 120)
    assert np.all((both >= 0) & (both <= 10))
    assert np.array_equal(both[1], second[0])  # run 1 alone equals run 1 of a batch
    assert not np.array_equal(both[0], both[1])


def test_run_online_head_pose_task_records_true_engagement():
    hp = {"reward_source": "headpose", "n_actions": 1, "cube_yaws": (0.0,), "schedule": ((1, 5.0),),
          "a_star": (1,) * 80, "mu_star": (5.0,) * 80}
    e = run_online("pdqn", hp, steps=80, runs=1, seed=0, budget={"params": QUICK["pdqn"]})
    env = make_task_env(hp)
    assert isinstance(env, HeadposeEnv) and e.shape == (1, 80)
    assert np.all(np.isfinite(e))


@pytest.mark.parametrize("call, message", [
    (lambda: run_online("dqn", {}, steps=10, runs=1, seed=0), "unknown deep agent"),
    (lambda: run_online("ppo", SMALL, steps=201, runs=1, seed=0), "exceeds the task"),
    (lambda: run_online("ppo", {"blockz": 2}, steps=10, runs=1, seed=0), "unknown task"),
    (lambda: run_online("sac", {}, steps=10, runs=0, seed=0), "runs >= 1"),
    (lambda: agent_config("ppo", {"lr": 1}), "unknown budget key"),
    (lambda: agent_config("ppo", {"params": {"lr": 1}}), "unknown ppo setting"),
    (lambda: agent_config("pdqn", {"params": {"gamma": 1.5}}), "gamma"),
    (lambda: agent_config("sac", {"preset": "best"}), "unknown deep-agent preset"),
])
def test_run_online_bad_input_is_one_clear_error(call, message):
    with pytest.raises(UsageError, match=message):
        call()


# -- the tuning command -----------------------------------------------------------------------
def test_tune_writes_table_and_best_and_resumes(tmp_path, monkeypatch, capsys):
    from engagerl.deep import tune

    grid = [{"learning_rate_q": 1e-3}, {"learning_rate_q": 3e-3}]
    monkeypatch.setitem(tune.GRIDS, "pdqn", grid)
    argv = ["--agents", "pdqn", "--runs", "2", "--steps", "30", "--out", str(tmp_path),
            "--no-progress"]
    assert tune.main(argv) == 0
    rows = tune.read_rows(tmp_path / "tuning.csv")
    assert [json.loads(r["setting"]) for r in rows] == grid
    best = json.loads((tmp_path / "best.json").read_text())["best"]["pdqn"]
    scores = [float(r["mean_engagement"]) for r in rows]
    assert best["mean_engagement"] == max(scores)
    assert best["setting"] == grid[int(np.argmax(scores))]
    # a setting's score is the mean over its runs of run_online's per-run means
    e = run_online("pdqn", {}, steps=30, runs=2, seed=tune.TUNING_SEED,
                   budget={"preset": "default", "params": grid[0]})
    assert scores[0] == pytest.approx(e.mean(axis=1).mean(), abs=1e-12)
    mtime = (tmp_path / "tuning.csv").stat().st_mtime_ns
    assert tune.main(argv) == 0  # resumed: nothing left to run, the table is kept
    assert len(tune.read_rows(tmp_path / "tuning.csv")) == 2
    assert (tmp_path / "tuning.csv").stat().st_mtime_ns == mtime
    capsys.readouterr()
    assert tune.main(["--agents", "dqn", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0  # one line


# -- learning on the TCDS task (slow) ---------------------------------------------------------
BROAD = {"blocks": 1, "block_length": 2000, "width": 40.0}
"""One block of the TCDS task with a re-engagement width of 40 instead of 10: the optimum
(object 6, parameter -50) is a broad target, which each agent should find and hold."""


@pytest.mark.slow
@pytest.mark.parametrize("agent", DEEP_AGENTS)
def test_each_agent_finds_and_holds_a_broad_tcds_optimum(agent):
    """Tuned presets, seed 1: the last 400 decisions' engagement was 9.91 (PPO), 9.94 (SAC),
    9.66 (MP-DQN) when written; a random policy stays near 0.3."""
    e = run_online(agent, BROAD, steps=2000, runs=1, seed=1)
    assert e[0, -400:].mean() > 8.0


def test_tuned_preset_is_the_recorded_choice():
    """The shipped ``tuned`` settings are those the recorded tuning chose, and that choice is
    the best row of the recorded table within the current grid."""
    from pathlib import Path

    from engagerl.deep import PRESETS, tune

    folder = Path(tune.__file__).parent / "tuning"
    record = json.loads((folder / "best.json").read_text())
    assert record["seed"] == tune.TUNING_SEED and record["steps"] == 5000
    rows = tune.read_rows(folder / "tuning.csv")
    grid = {(a, json.dumps(s, sort_keys=True)) for a in tune.GRIDS for s in tune.GRIDS[a]}
    current = [r for r in rows if (r["agent"], r["setting"]) in grid]
    assert len(current) == sum(len(g) for g in tune.GRIDS.values())  # the whole grid ran
    assert tune.best_settings(current) == record["best"]
    for agent in DEEP_AGENTS:
        assert PRESETS["tuned"][agent] == record["best"][agent]["setting"]
