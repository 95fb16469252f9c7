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


class SymmetricActor(nn.Module):
    """An :class:`Actor` averaged over mirror maps (:mod:`quadrl.policy.symmetry`), as the learner
    trains it where its run asks for a symmetry (``AdaptiveConfig.symmetry``): the rows and their
    images under each map go through the actor in one batch, and the actions of the images, their
    motors relabelled, are averaged in the order the flown controller averages them
    (:func:`~quadrl.policy.symmetry.symmetric_actions`: ``0.5 (a + b)``, ``0.25 ((a + b) + (c + d))``).

    ``deterministic`` is then exactly what the controller flies. ``sample`` draws each image's
    action with its own noise and averages those; its log-probability is the mean of the images'
    [chosen]: the density of an average of squashed Gaussians has no closed form, and the images'
    mean log-probability is the entropy the temperature then keeps at SAC's target, per image
    (the averaged action's own spread is smaller, about half the width for four independent
    images). ``tables``: :func:`~quadrl.policy.symmetry.mirror_tables`' ``(source, sign,
    action_source)`` per map besides the identity, 1 or 3 of them."""

    def __init__(self, actor: Actor, tables: list):
        super().__init__()
        if len(tables) not in (1, 3):
            raise ValueError(f"{len(tables)} mirror maps: a symmetry averages over 1 or 3 maps besides the identity")
        self.actor = actor
        self.register_buffer("sources", torch.stack([torch.as_tensor(t[0], dtype=torch.long) for t in tables]))
        self.register_buffer("signs", torch.stack([torch.as_tensor(t[1], dtype=torch.float32) for t in tables]))
        self.register_buffer("action_sources", torch.stack([torch.as_tensor(t[2], dtype=torch.long) for t in tables]))

    def images(self, obs: torch.Tensor) -> torch.Tensor:
        """The rows, then their image under each map: ``(1 + maps) * N`` rows."""
        return torch.cat([obs, *(obs[:, src] * sign for src, sign in zip(self.sources, self.signs))])

    def average(self, actions: torch.Tensor) -> torch.Tensor:
        """The images' actions (:meth:`images`' order), relabelled and averaged."""
        a, *mirrored = actions.chunk(1 + len(self.sources))
        terms = [m[:, src] for m, src in zip(mirrored, self.action_sources)]
        if len(terms) == 1:
            return 0.5 * (a + terms[0])
        return 0.25 * ((a + terms[0]) + (terms[1] + terms[2]))

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action, log_prob = self.actor.sample(self.images(obs))
        return self.average(action), log_prob.view(1 + len(self.sources), -1).mean(dim=0)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return self.average(self.actor.deterministic(self.images(obs)))
