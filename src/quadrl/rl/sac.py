"""Soft Actor-Critic as the paper runs it [paper 3.3, Table 3; SPEC 7], in one file.

Read top to bottom: the configuration and its presets, the networks (a squashed-Gaussian actor
whose log-sigma is a sigmoid scaled into [-9, 2], twin critics with Polyak-averaged targets),
the replay buffer, one gradient step, and the loop that collects episodes from a vectorized
environment (many vehicles in parallel, each with its own randomized parameters) and runs a
fixed number of gradient steps after each finished episode.

Why not Stable-Baselines3's SAC: it cannot give the actor and the critics different learning
rates (the paper uses 3e-5 and 3e-4), nor bound log-sigma with a sigmoid into [-9, 2] (SB3 clips
it to [-20, 2]), nor update per finished episode rather than per environment step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

LOG_SIGMA_MIN = -9.0  # [paper 3.3]
LOG_SIGMA_MAX = 2.0  # [paper 3.3]


@dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of one training run. The ``paper`` preset is SPEC 7 exactly."""

    preset: str = "paper"
    """Name of the preset these values came from; every result says which."""
    episodes: int = 3000
    """Episodes to train for, counted over all parallel vehicles [paper: 3000]."""
    num_envs: int = 1
    """Vehicles collecting experience in parallel (one vectorized environment)."""
    hidden: tuple[int, ...] = (400, 300)
    """Hidden layer sizes of the actor and of each critic [paper 3.3]."""
    actor_lr: float = 3e-5
    """Actor learning rate [paper Table 3]."""
    critic_lr: float = 3e-4
    """Critic learning rate [paper Table 3]."""
    alpha_lr: float = 3e-4
    """Temperature learning rate [chosen, SPEC 7]."""
    gamma: float = 0.99
    """Discount [paper Table 3]."""
    buffer_size: int = 10_000_000
    """Replay capacity in transitions [paper Table 3]."""
    initial_random_steps: int = 10_000
    """Uniform-random actions before the policy acts [paper Table 3]."""
    batch_size: int = 256
    """Minibatch size [paper Table 3]."""
    tau: float = 0.005
    """Polyak coefficient of the target critics, applied every gradient step [paper Table 3]."""
    gradient_steps_per_episode: int = 128
    """Gradient steps after each finished episode [paper Table 3]."""
    target_entropy: float = -4.0
    """Entropy target, minus the action dimension [paper 4.1]."""

    def __post_init__(self):
        positive_ints = ("episodes", "num_envs", "buffer_size", "batch_size", "gradient_steps_per_episode")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"SAC config: {name} = {value!r} must be an integer >= 1")
        if not isinstance(self.initial_random_steps, (int, np.integer)) or self.initial_random_steps < 0:
            raise ValueError(f"SAC config: initial_random_steps = {self.initial_random_steps!r} must be an integer >= 0")
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value < 1.0):
                raise ValueError(f"SAC config: {name} = {value!r} must be in (0, 1)")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"SAC config: gamma = {self.gamma!r} must be in [0, 1)")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"SAC config: tau = {self.tau!r} must be in (0, 1]")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"SAC config: hidden = {self.hidden!r} must be a non-empty list of positive sizes")
        if self.batch_size > self.buffer_size:
            raise ValueError(f"SAC config: batch_size = {self.batch_size} must not exceed buffer_size = {self.buffer_size}")


PRESETS: dict[str, SACConfig] = {
    "paper": SACConfig(),
    # [chosen] for a 2-core CPU: 16 vehicles collect in parallel, 256-256 networks, a 3x larger
    # actor learning rate (10x learned faster but collapsed after 800 episodes), half the
    # gradient steps per episode, a 1e6 buffer, 5000 random steps.
    "fast": SACConfig(
        preset="fast", episodes=1200, num_envs=16, hidden=(256, 256), actor_lr=1e-4,
        buffer_size=1_000_000, initial_random_steps=5_000, gradient_steps_per_episode=64,
    ),
}


def preset(name: str, **overrides) -> SACConfig:
    """A preset by name, with some fields replaced."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


# --------------------------------------------------------------------------------- networks
def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Squashed Gaussian policy: a linear mean ``m`` and ``log_sigma = -9 + 11 sigmoid(.)``
    [paper 3.3]; stochastic action ``tanh(m + sigma eps)``, deterministic ``tanh(m)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.body = mlp([obs_dim, *hidden])
        self.body.append(nn.ReLU())
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_sigma = nn.Linear(hidden[-1], act_dim)

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(obs)
        log_sigma = LOG_SIGMA_MIN + (LOG_SIGMA_MAX - LOG_SIGMA_MIN) * torch.sigmoid(self.log_sigma(h))
        return self.mean(h), log_sigma

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized action in (-1, 1) and its log-probability (tanh-corrected)."""
        mean, log_sigma = self.distribution(obs)
        u = mean + log_sigma.exp() * torch.randn_like(mean)
        return torch.tanh(u), squashed_log_prob(u, mean, log_sigma)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.distribution(obs)[0])


def squashed_log_prob(u: torch.Tensor, mean: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """``log pi(tanh(u))`` for ``u ~ N(mean, sigma)``, summed over action dimensions:
    the Gaussian density minus ``log(1 - tanh(u)^2)``, written stably as
    ``2 (log 2 - u - softplus(-2u))``."""
    gaussian = -0.5 * ((u - mean) / log_sigma.exp()) ** 2 - log_sigma - 0.5 * math.log(2.0 * math.pi)
    correction = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (gaussian - correction).sum(dim=-1)


class Critic(nn.Module):
    """``Q(s, a)``: an MLP on the concatenated state and action, linear output [paper 3.3]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``target <- tau online + (1 - tau) target``, parameter by parameter."""
    for t, o in zip(target.parameters(), online.parameters()):
        t.mul_(1.0 - tau).add_(o, alpha=tau)


# --------------------------------------------------------------------------------- replay
@dataclass
class ReplayBuffer:
    """A ring of transitions in float32 arrays (``(capacity, ...)``)."""

    capacity: int
    obs_dim: int
    act_dim: int
    size: int = 0
    cursor: int = 0
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        if not self.arrays:
            self.arrays = {
                "obs": np.zeros((self.capacity, self.obs_dim), np.float32),
                "action": np.zeros((self.capacity, self.act_dim), np.float32),
                "reward": np.zeros(self.capacity, np.float32),
                "next_obs": np.zeros((self.capacity, self.obs_dim), np.float32),
                "terminated": np.zeros(self.capacity, np.float32),
            }

    def add(self, **batch: np.ndarray) -> None:
        n = len(batch["reward"])
        idx = (self.cursor + np.arange(n)) % self.capacity
        for key, value in batch.items():
            self.arrays[key][idx] = value
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = int(min(self.capacity, self.size + n))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, self.size, batch_size)
        return {key: torch.from_numpy(value[idx]) for key, value in self.arrays.items()}


# --------------------------------------------------------------------------------- agent
class SAC:
    """Networks, optimizers and temperature of one learner, and its gradient step."""

    def __init__(self, config: SACConfig, obs_dim: int = 12, act_dim: int = 4, seed: int = 0):
        self.config = config
        torch.manual_seed(seed)
        self.actor = Actor(obs_dim, act_dim, config.hidden)
        self.critics = nn.ModuleList([Critic(obs_dim, act_dim, config.hidden) for _ in range(2)])
        self.targets = nn.ModuleList([Critic(obs_dim, act_dim, config.hidden) for _ in range(2)])
        self.targets.load_state_dict(self.critics.state_dict())
        self.targets.requires_grad_(False)
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of the critics, the actor and the temperature, then Polyak."""
        c = self.config
        obs, act, rew, nxt, term = batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["terminated"]
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(nxt)
            next_q = torch.min(self.targets[0](nxt, next_act), self.targets[1](nxt, next_act))
            # Truncated episodes bootstrap: only a true termination stops the return.
            target = rew + c.gamma * (1.0 - term) * (next_q - alpha * next_logp)
        q1, q2 = self.critics[0](obs, act), self.critics[1](obs, act)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        new_act, logp = self.actor.sample(obs)
        # The actor's gradient flows through the critics to the actions only: freezing their
        # parameters here skips computing weight gradients nobody uses.
        self.critics.requires_grad_(False)
        q_new = torch.min(self.critics[0](obs, new_act), self.critics[1](obs, new_act))
        actor_loss = (alpha * logp - q_new).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critics.requires_grad_(True)

        alpha_loss = -(self.log_alpha * (logp.detach() + c.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        polyak_update(self.targets, self.critics, c.tau)
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "alpha": self.alpha, "entropy": -logp.mean().item()}

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        t = torch.as_tensor(obs, dtype=torch.float32)
        action = self.actor.deterministic(t) if deterministic else self.actor.sample(t)[0]
        return action.numpy()
