"""The actor network of the learned controllers [paper 3.3]: a squashed Gaussian whose
log-sigma is a sigmoid scaled into [-9, 2]. SAC (:mod:`quadrl.rl.sac`) trains it, a policy
file (:mod:`quadrl.policy.file`) holds its ``state_dict``, and
:class:`quadrl.controllers.learned.LearnedController` flies its deterministic action.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

LOG_SIGMA_MIN = -9.0  # [paper 3.3]
LOG_SIGMA_MAX = 2.0  # [paper 3.3]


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
