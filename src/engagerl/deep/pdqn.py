"""MP-DQN for parameterised actions (Bester, James & Konidaris 2019), on P-DQN (Xiong et al. 2018).

A parameterised action is a discrete action k with its own continuous parameter x_k. P-DQN
learns two networks:

* an actor ``x(s) = (x_1(s), ..., x_K(s))`` giving a parameter for every discrete action
  (bounded here by a ``tanh`` in the normalised range [-1, 1]);
* a Q network ``Q(s, k, x)`` scoring each discrete action given the parameters.

The robot picks ``k = argmax_k Q(s, k, x(s))`` and executes ``(k, x_k(s))``. The Q network
learns by one-step Q-learning from a replay buffer,

    y = r + gamma * (1 - terminated) * max_k' Q_target(s', k', x_target(s'))       (P-DQN, Eq. 8)
    loss_Q = Huber(Q(s, k, x_buffer) - y)

and the actor by ascending the Q values of its parameters with Q held fixed,

    loss_x = - sum_k Q(s, k, x(s))                                                (P-DQN, Eq. 9)

P-DQN feeds all K parameters to one pass of the Q network, so Q(s, k, .) also depends on the
parameters of the other actions, which the chosen action does not use. MP-DQN removes that
dependence with K passes: pass k sees only x_k (the others set to zero) and supplies Q(s, k).
``multi_pass=False`` gives the original single-pass P-DQN.

Exploration: epsilon-greedy over the discrete actions with epsilon decaying linearly from
``epsilon_start`` to ``epsilon_end`` over ``epsilon_steps`` steps; an exploratory step draws
its parameter uniformly, a greedy step adds Gaussian noise (``param_noise``, normalised units)
to the actor's parameter. ``epsilon_end > 0`` keeps the agent exploring, which a
non-stationary task needs.

Differences from the papers, chosen for a small CPU baseline: the actor's output is bounded by
``tanh`` instead of Hausknecht & Stone's inverted gradients (which Bester et al. use), targets
are soft-updated (Polyak, ``tau``) and the networks have one hidden layer by default.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 (the usual name)

from engagerl.errors import UsageError


@dataclass(frozen=True)
class PDQNConfig:
    """Every hyperparameter of (MP-)P-DQN; the field docs are the help text."""

    learning_rate_q: float = 1e-3
    """Adam step size of the Q network"""
    learning_rate_actor: float = 1e-4
    """Adam step size of the parameter actor"""
    gamma: float = 0.9
    """discount factor"""
    hidden: int = 64
    """units of each hidden layer (both networks)"""
    layers: int = 1
    """hidden layers (both networks)"""
    buffer_size: int = 10_000
    """replay buffer capacity (transitions; the oldest are overwritten)"""
    batch_size: int = 64
    """transitions per gradient step"""
    learning_starts: int = 64
    """steps taken before the first gradient step"""
    train_freq: int = 1
    """environment steps between gradient steps"""
    tau: float = 0.01
    """Polyak step of both target networks"""
    epsilon_start: float = 1.0
    """initial probability of a uniformly random (action, parameter)"""
    epsilon_end: float = 0.05
    """final probability of a random step (kept: the task is non-stationary)"""
    epsilon_steps: int = 1000
    """steps over which epsilon decays linearly"""
    param_noise: float = 0.1
    """std of the Gaussian added to a greedy step's parameter (normalised units, range 2)"""
    multi_pass: bool = True
    """MP-DQN's K passes (True) or P-DQN's single pass (False)"""
    grad_clip: float = 10.0
    """max gradient norm of each network's step"""

    def validate(self) -> None:
        positive = ("learning_rate_q", "learning_rate_actor", "hidden", "layers",
                    "buffer_size", "batch_size", "train_freq", "epsilon_steps", "grad_clip")
        for name in positive:
            if not getattr(self, name) > 0:
                raise UsageError(f"P-DQN setting {name}={getattr(self, name)} must be > 0")
        if not 0.0 <= self.gamma <= 1.0:
            raise UsageError(f"P-DQN setting gamma={self.gamma} must lie in [0, 1]")
        if not 0.0 < self.tau <= 1.0:
            raise UsageError(f"P-DQN setting tau={self.tau} must lie in (0, 1]")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UsageError(f"P-DQN setting {name}={getattr(self, name)} must lie in [0, 1]")
        if self.param_noise < 0 or self.learning_starts < 0:
            raise UsageError("P-DQN settings param_noise and learning_starts must be >= 0")


def _mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    mods.append(nn.Linear(width, n_out))
    return nn.Sequential(*mods)


class ParamActor(nn.Module):
    """x(s): one parameter per discrete action, in [-1, 1]."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = _mlp(obs_dim, n_actions, hidden, layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class QNetwork(nn.Module):
    """Q(s, k, x) for every k at once; ``multi_pass`` gives MP-DQN's masked passes."""

    mask: torch.Tensor

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, layers: int,
                 multi_pass: bool) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.multi_pass = multi_pass
        self.net = _mlp(obs_dim + n_actions, n_actions, hidden, layers)
        self.register_buffer("mask", torch.eye(n_actions))

    def forward(self, obs: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        if not self.multi_pass:
            return self.net(torch.cat([obs, params], dim=1))
        B, K = params.shape
        # Pass k sees (s, x_k e_k): a batch of B*K inputs; keep output k of pass k.
        x = params.unsqueeze(1) * self.mask.unsqueeze(0)                 # (B, K, K)
        s = obs.unsqueeze(1).expand(B, K, obs.shape[1])                  # (B, K, d)
        q_all = self.net(torch.cat([s, x], dim=2).reshape(B * K, -1)).reshape(B, K, K)
        return torch.diagonal(q_all, dim1=1, dim2=2)                     # (B, K)


class ReplayBuffer:
    """A ring of transitions (s, k, x, r, s', terminated), sampled uniformly."""

    def __init__(self, capacity: int, obs_dim: int, n_actions: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.params = np.zeros((capacity, n_actions), dtype=np.float32)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.capacity = capacity
        self.size = 0
        self._next = 0

    def add(self, obs: np.ndarray, k: int, params: np.ndarray, r: float, next_obs: np.ndarray,
            terminated: bool) -> None:
        i = self._next
        self.obs[i], self.action[i], self.params[i] = obs, k, params
        self.reward[i], self.next_obs[i], self.terminated[i] = r, next_obs, float(terminated)
        self._next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, n: int) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size, size=n)
        return (torch.from_numpy(self.obs[idx]), torch.from_numpy(self.action[idx]),
                torch.from_numpy(self.params[idx]), torch.from_numpy(self.reward[idx]),
                torch.from_numpy(self.next_obs[idx]), torch.from_numpy(self.terminated[idx]))


class PDQN:
    """An online (MP-)P-DQN learner: :meth:`act`, then :meth:`observe` the outcome.

    Parameters are normalised to [-1, 1]; :func:`train_online` maps them onto the
    environment's parameter range. The constructor seeds the networks from ``seed``
    (``torch.manual_seed``) and keeps its own NumPy generator for exploration and sampling.
    """

    def __init__(self, obs_dim: int, n_actions: int, config: PDQNConfig, seed: int) -> None:
        config.validate()
        self.config = config
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        c = config
        self.actor = ParamActor(obs_dim, n_actions, c.hidden, c.layers)
        self.q = QNetwork(obs_dim, n_actions, c.hidden, c.layers, c.multi_pass)
        self.actor_target = copy.deepcopy(self.actor)
        self.q_target = copy.deepcopy(self.q)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.learning_rate_actor)
        self.q_opt = torch.optim.Adam(self.q.parameters(), lr=c.learning_rate_q)
        self.buffer = ReplayBuffer(c.buffer_size, obs_dim, n_actions)
        self.steps = 0

    def epsilon(self) -> float:
        c = self.config
        frac = min(1.0, self.steps / c.epsilon_steps)
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> tuple[int, np.ndarray]:
        """argmax_k Q(s, k, x(s)) and all K parameters x(s) (normalised)."""
        s = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
        x = self.actor(s)
        k = int(torch.argmax(self.q(s, x), dim=1)[0])
        return k, x[0].numpy()

    def act(self, obs: np.ndarray) -> tuple[int, np.ndarray]:
        """The exploring decision: (k, all K parameters), the executed one being params[k]."""
        k, params = self.greedy(obs)
        if self.rng.random() < self.epsilon():
            k = int(self.rng.integers(self.n_actions))
            params = params.copy()
            params[k] = self.rng.uniform(-1.0, 1.0)
        elif self.config.param_noise > 0:
            params = params.copy()
            params[k] = np.clip(params[k] + self.config.param_noise * self.rng.normal(),
                                -1.0, 1.0)
        return k, params

    def observe(self, obs: np.ndarray, k: int, params: np.ndarray, r: float,
                next_obs: np.ndarray, terminated: bool) -> None:
        """Store the transition; take a gradient step when one is due."""
        self.buffer.add(obs, k, params, r, next_obs, terminated)
        self.steps += 1
        c = self.config
        if self.steps >= c.learning_starts and self.buffer.size >= c.batch_size \
                and self.steps % c.train_freq == 0:
            self.update()

    def update(self) -> None:
        """One gradient step of the Q network, then of the actor, then the target networks."""
        c = self.config
        s, k, x, r, s2, term = self.buffer.sample(self.rng, c.batch_size)
        with torch.no_grad():
            q_next = self.q_target(s2, self.actor_target(s2)).max(dim=1).values
            y = r + c.gamma * (1.0 - term) * q_next
        q_sa = self.q(s, x).gather(1, k.unsqueeze(1)).squeeze(1)
        loss_q = F.smooth_l1_loss(q_sa, y)
        self.q_opt.zero_grad()
        loss_q.backward()
        nn.utils.clip_grad_norm_(self.q.parameters(), c.grad_clip)
        self.q_opt.step()

        # The actor climbs Q(s, k, x(s)) summed over k; Q's gradients from this pass are
        # discarded (q_opt zeroes them before its next step).
        loss_x = -self.q(s, self.actor(s)).sum(dim=1).mean()
        self.actor_opt.zero_grad()
        loss_x.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), c.grad_clip)
        self.actor_opt.step()

        with torch.no_grad():
            for net, target in ((self.q, self.q_target), (self.actor, self.actor_target)):
                for p, p_t in zip(net.parameters(), target.parameters(), strict=True):
                    p_t.mul_(1.0 - c.tau).add_(p, alpha=c.tau)


def _hybrid_space(env: gym.Env[Any, Any]) -> tuple[int, float, float]:
    space = env.action_space
    if not (isinstance(space, gym.spaces.Tuple) and len(space.spaces) == 2
            and isinstance(space.spaces[0], gym.spaces.Discrete)
            and isinstance(space.spaces[1], gym.spaces.Box) and space.spaces[1].shape == (1,)):
        raise UsageError(f"P-DQN needs a Tuple(Discrete(n), Box(lo, hi, (1,))) action space, "
                         f"got {space}")
    box = space.spaces[1]
    return int(space.spaces[0].n), float(box.low[0]), float(box.high[0])


def to_param(u: float, low: float, high: float) -> float:
    """A normalised parameter u in [-1, 1] on the environment's range [low, high]."""
    return low + (float(u) + 1.0) * 0.5 * (high - low)


def train_online(env: gym.Env[Any, Any], config: PDQNConfig, *, steps: int, seed: int
                 ) -> tuple[PDQN, np.ndarray]:
    """Learn online for ``steps`` steps; returns the agent and each step's reward.

    The agent learns from every transition as it happens (one gradient step per
    ``train_freq`` steps once ``learning_starts`` steps are stored), so every reward is
    earned while learning. An episode that ends is reset and learning continues.
    """
    n_actions, low, high = _hybrid_space(env)
    obs_space = env.observation_space
    assert obs_space.shape is not None
    agent = PDQN(int(np.prod(obs_space.shape)), n_actions, config, seed)
    obs, _ = env.reset(seed=seed)
    rewards = np.empty(steps)
    for t in range(steps):
        k, params = agent.act(obs)
        theta = np.array([to_param(params[k], low, high)], dtype=np.float32)
        next_obs, r, terminated, truncated, _ = env.step((k, theta))
        agent.observe(obs, k, params, float(r), next_obs, terminated)
        rewards[t] = r
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    return agent, rewards


__all__ = ["PDQN", "PDQNConfig", "ParamActor", "QNetwork", "ReplayBuffer", "to_param",
           "train_online"]
