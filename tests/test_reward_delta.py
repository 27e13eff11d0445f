"""The head-pose reward's change term: from the estimate (default) or the real engagement.

``hp_reward_delta='estimate'``: r = (1 - lam) (e_hat - 5) / 5 + lam * 2 (e_hat - e_hat_prev);
``'true'``: the same level term, the change term lam * 2 (e - e_prev) of the real engagement
(docs/model.md, "Head-pose channel"). Values worked out by hand with lam = 0.7, [0, 10].
"""

from __future__ import annotations

import numpy as np
import pytest

from engagerl.engine import drive, simulate
from engagerl.errors import UsageError
from engagerl.kernels.headpose import headpose_respond
from engagerl.kernels.rng import new_state
from engagerl.task import T_HP_RDELTA, TaskConfig, reward, reward_split


def _task(delta: str, **kw) -> TaskConfig:
    return TaskConfig(reward_source="headpose", sigma_n=0.0, hp_reward_delta=delta, **kw)


def test_right_cube_on_target_by_hand():
    """Pointing at the right cube at mu*: no spread, no noise, so MSD = 0, H_hat = 1 and
    e_hat = 6 + 0.1 * 1 * (10 - 6) = 6.4 whatever the stream draws. The real engagement went
    4 -> 4.5. Level term 0.3 * 1.4 / 5 = 0.084; change 1.4 * 0.4 = 0.56 (estimate) or
    1.4 * 0.5 = 0.7 (true)."""
    for delta, want in (("estimate", 0.644), ("true", 0.784)):
        e_hat, r = headpose_respond(new_state(3, 1), _task(delta).vector(), 0, 5.0, 0, 5.0, 6.0,
                                    4.0, 4.5)
        assert e_hat == pytest.approx(6.4, abs=1e-12)
        assert r == pytest.approx(want, abs=1e-12), delta


def test_wrong_cube_by_hand():
    """Pointing at a wrong cube: spread k * 100 degrees, H_hat = -1 to within e^-12 for these
    draws' MSD, so e_hat = 6 - 0.05 * 6 = 5.7; the real engagement fell 8 -> 7.6 (the
    forgetting step). Level 0.3 * 0.7 / 5 = 0.042; change 1.4 * -0.3 = -0.42 (estimate) or
    1.4 * -0.4 = -0.56 (true)."""
    task6 = dict(n_actions=6)
    for delta, want in (("estimate", -0.378), ("true", -0.518)):
        e_hat, r = headpose_respond(new_state(3, 1), _task(delta, **task6).vector(), 3, 5.0, 1,
                                    5.0, 6.0, 8.0, 7.6)
        assert e_hat == pytest.approx(5.7, abs=1e-6)
        assert r == pytest.approx(want, abs=1e-6), delta


def test_reward_split_is_the_reward_to_the_bit():
    rng = np.random.default_rng(5)
    for e, p in rng.uniform(0, 10, (200, 2)):
        assert reward_split(e, e - p, 0.7, 0.0, 10.0) == reward(e, p, 0.7, 0.0, 10.0)


def test_setting_is_validated_and_carried():
    assert TaskConfig().vector()[T_HP_RDELTA] == 0.0
    assert TaskConfig(hp_reward_delta="true").vector()[T_HP_RDELTA] == 1.0
    with pytest.raises(UsageError, match="hp_reward_delta='real'; valid: estimate, true"):
        TaskConfig(hp_reward_delta="real")


def test_reading_sets_it_and_the_cli_refuses_a_bad_value(capsys):
    from engagerl.cli import main
    from engagerl.experiments.configs import get_config
    from engagerl.experiments.readings import get_reading

    base = get_config("calibrated")
    assert base.task([5.0]).hp_reward_delta == "estimate"
    assert get_reading("reward-true-delta").base(base).task([5.0]).hp_reward_delta == "true"
    assert main(["run", "--model", "kalman-ql", "--runs", "1", "--no-progress", "--task",
                 "reward_source=headpose,hp_reward_delta=real,blocks=1,block_length=10"]) == 2
    err = capsys.readouterr().err
    assert "hp_reward_delta='real'; valid: estimate, true" in err and "Traceback" not in err


@pytest.mark.parametrize("delta", ["estimate", "true"])
def test_batched_kernel_reward_by_hand_from_its_traces(delta):
    """Every step's reward of the batched kernel equals the formula applied to its own traced
    e and e_hat, for each setting; and the replay of its decisions through the task
    (engine.drive, the kernel's drive_task) gives the same engagement and rewards."""
    task = TaskConfig(reward_source="headpose", n_actions=1, cube_yaws=(0.0,), blocks=2,
                      block_length=150, schedule=((1, -20.0), (1, 30.0)), sigma_n=1.0,
                      hp_reward_delta=delta)
    res = simulate("kalman-ql", runs=3, seed=7, task=task, trace=True)
    tr = res.trace
    assert tr is not None
    e, eh, r = tr["engagement"], tr["e_hat"], tr["reward"]
    change = np.diff(e if delta == "true" else eh, axis=1)
    want = 0.3 * (eh[:, 1:] - 5.0) / 5.0 + 1.4 * change
    np.testing.assert_allclose(r[:, 1:], want, rtol=0, atol=1e-12)
    # the two change terms really differ on this task, so the check above tells them apart
    assert np.max(np.abs(np.diff(e, axis=1) - np.diff(eh, axis=1))) > 0.1
    for run in range(3):  # trace: 1-based actions; the one traced at t is executed at t + 1
        acts = np.concatenate(([1], tr["action"][run, :-1].astype(np.int64)))
        thetas = np.concatenate(([0.0], tr["param"][run, :-1]))
        e_k, r_k = drive(acts, thetas, task=task, seed=7, run=run)
        np.testing.assert_allclose(e_k[1:], e[run, 1:], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r_k[1:], r[run, 1:], rtol=0, atol=1e-12)


@pytest.mark.parametrize("delta", ["estimate", "true"])
def test_gymnasium_env_agrees_with_the_kernel(delta):
    """The Python path (engagerl/Headpose-v0) gives the kernel's rewards for each setting."""
    pytest.importorskip("gymnasium", reason="needs the gym extra")
    from engagerl.envs.headpose import HeadposeEnv

    mu = (5.0,) * 30 + (10.0,) * 30
    task = TaskConfig(reward_source="headpose", n_actions=2, cube_yaws=(0.0, 20.0),
                      schedule=((1, 5.0),), a_star=(1,) * 60, mu_star=mu, sigma_n=2.0,
                      width=3.0, hp_reward_delta=delta)
    env = HeadposeEnv(task=task)
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    acts, thetas, r = [1], [0.0], [0.0]
    for _ in range(60):
        a = int(rng.integers(2))
        th = float(np.float32(rng.uniform(0, 15)))  # the value the env's float32 box carries
        _, rew, _, _, _ = env.step((a, np.array([th], dtype=np.float32)))
        acts.append(a + 1)
        thetas.append(th)
        r.append(rew)
    _, r_k = drive(np.array(acts), np.array(thetas), task=task, seed=env.person_key, run=0)
    np.testing.assert_allclose(r, r_k, rtol=0, atol=1e-12)


@pytest.mark.parametrize("delta", ["estimate", "true"])
def test_scene_reward_uses_the_setting(delta):
    """The 3D scene's trials (engagerl.scene) compute the reward the same way, by hand from
    their own records."""
    pytest.importorskip("mujoco", reason="the scene needs the extra 'scene' (MuJoCo)")
    from engagerl.scene.sim import Interaction

    task = TaskConfig(reward_source="headpose", n_actions=1, schedule=((1, 10.0),), a_star=(1,) * 6,
                      mu_star=(10.0,) * 6, hp_reward_delta=delta)
    sim = Interaction(task, seed=3)
    e_prev, eh_prev, moved = task.e0, task.e0, 0.0
    for theta in (10.0, 40.0, 12.0, -60.0, 10.0, 10.0):
        rec = sim.trial(1, theta)
        change = rec.engagement - e_prev if delta == "true" else rec.e_hat - eh_prev
        assert rec.reward == pytest.approx(0.3 * (rec.e_hat - 5.0) / 5.0 + 1.4 * change,
                                           abs=1e-12)
        moved = max(moved, abs((rec.engagement - e_prev) - (rec.e_hat - eh_prev)))
        e_prev, eh_prev = rec.engagement, rec.e_hat
    assert moved > 0.05  # the two change terms differ on these trials
