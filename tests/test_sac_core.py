"""The SAC building blocks against closed forms and Monte-Carlo estimates."""

import math

import numpy as np
import pytest
import torch

from quadrl.rl.sac import LOG_SIGMA_MAX, LOG_SIGMA_MIN, SAC, Actor, ReplayBuffer, SACConfig, polyak_update, preset, squashed_log_prob


def test_squashed_log_prob_matches_a_monte_carlo_density():
    """The density of a = tanh(u), u ~ N(m, s), estimated by a histogram of samples, agrees with
    exp(squashed_log_prob) in one dimension."""
    torch.manual_seed(0)
    mean, log_sigma = torch.tensor([0.4]), torch.tensor([-0.3])
    u = mean + log_sigma.exp() * torch.randn(2_000_000, 1)
    a = torch.tanh(u).squeeze(1).numpy()
    edges = np.linspace(-0.9, 0.95, 38)
    counts, _ = np.histogram(a, bins=edges)
    empirical = counts / (len(a) * np.diff(edges))
    centres = 0.5 * (edges[1:] + edges[:-1])
    u_c = torch.atanh(torch.tensor(centres, dtype=torch.float32))[:, None]
    analytic = squashed_log_prob(u_c, mean.expand_as(u_c), log_sigma.expand_as(u_c)).exp().numpy()
    np.testing.assert_allclose(empirical, analytic, rtol=0.03)


def test_squashed_log_prob_is_stable_in_the_tails():
    u = torch.tensor([[30.0], [-30.0]])
    lp = squashed_log_prob(u, torch.zeros_like(u), torch.zeros_like(u))
    assert torch.all(torch.isfinite(lp))
    # log(1 - tanh(30)^2) = log(4) - 60 + O(e^-60), exactly representable via the stable form.
    expected = -0.5 * 900 - 0.5 * math.log(2 * math.pi) - (math.log(4.0) - 60.0)
    assert float(lp[0]) == pytest.approx(expected, rel=1e-6)


def test_log_sigma_is_sigmoid_bounded():
    actor = Actor(12, 4, (16,))
    with torch.no_grad():
        actor.log_sigma.bias.fill_(1e4)
        _, hi = actor.distribution(torch.zeros(3, 12))
        actor.log_sigma.bias.fill_(-1e4)
        _, lo = actor.distribution(torch.zeros(3, 12))
        actor.log_sigma.bias.fill_(0.0)
        actor.log_sigma.weight.zero_()
        _, mid = actor.distribution(torch.zeros(3, 12))
    assert torch.allclose(hi, torch.full_like(hi, LOG_SIGMA_MAX))
    assert torch.allclose(lo, torch.full_like(lo, LOG_SIGMA_MIN))
    assert torch.allclose(mid, torch.full_like(mid, (LOG_SIGMA_MIN + LOG_SIGMA_MAX) / 2))


def test_deterministic_action_is_tanh_of_the_mean():
    actor = Actor(12, 4, (16,))
    obs = torch.randn(5, 12)
    mean, _ = actor.distribution(obs)
    assert torch.allclose(actor.deterministic(obs), torch.tanh(mean))


def test_polyak_update():
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.clone() for p in a.parameters()]
    polyak_update(a, b, 0.25)
    for t, o, old in zip(a.parameters(), b.parameters(), before):
        assert torch.allclose(t, 0.25 * o + 0.75 * old)


def test_temperature_moves_the_right_way():
    """Entropy above the target -> alpha decreases; below -> it increases."""
    config = SACConfig(hidden=(16,), batch_size=8, buffer_size=64, alpha_lr=1e-2)
    # log sigma -0.2 (sigma 0.8): the squashed entropy is near its maximum, far above -4. (A wide
    # sigma would pile the squashed actions at +-1 and *lower* the entropy.)
    for log_sigma_bias, direction in ((-0.2, -1.0), (-8.0, +1.0)):
        agent = SAC(config, seed=0)
        with torch.no_grad():
            agent.actor.log_sigma.weight.zero_()
            # sigmoid(bias) sets log sigma: wide (high entropy) or narrow (low entropy).
            agent.actor.log_sigma.bias.fill_(float(np.log((log_sigma_bias + 9) / (2 - log_sigma_bias))))
        batch = {
            "obs": torch.randn(8, 12), "action": torch.rand(8, 4) * 2 - 1, "reward": torch.randn(8),
            "next_obs": torch.randn(8, 12), "terminated": torch.zeros(8),
        }
        start = agent.alpha
        agent.update(batch)
        assert np.sign(agent.alpha - start) == direction


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(5, 2, 1)
    for k in range(7):
        buf.add(obs=np.full((1, 2), k), action=np.zeros((1, 1)), reward=np.array([k]), next_obs=np.zeros((1, 2)), terminated=np.zeros(1))
    assert buf.size == 5 and buf.cursor == 2
    assert sorted(buf.arrays["reward"].tolist()) == [2, 3, 4, 5, 6]


@pytest.mark.parametrize(
    "kw,fragment",
    [({"actor_lr": -1e-4}, "actor_lr"), ({"gamma": 1.0}, "gamma"), ({"batch_size": 0}, "batch_size"), ({"hidden": ()}, "hidden")],
)
def test_bad_configs(kw, fragment):
    with pytest.raises(ValueError, match=fragment):
        SACConfig(**kw)


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset"):
        preset("turbo")
