"""The SAC building blocks against closed forms and Monte-Carlo estimates."""

import math

import numpy as np
import pytest
import torch

import copy

from torch.nn import functional as F

from quadrl.policy.actor import LOG_SIGMA_MAX, LOG_SIGMA_MIN, Actor, squashed_log_prob
from quadrl.rl.sac import SAC, Critic, ReplayBuffer, SACConfig, TwinCritic, polyak_update, preset, resolve_device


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


# ------------------------------------------------------------------ the twin critics in one network
def _twin_and_pair(hidden=(40, 30), seed=0):
    torch.manual_seed(seed)
    twin = TwinCritic(12, 4, hidden)
    pair = [Critic(12, 4, hidden) for _ in range(2)]
    for i, critic in enumerate(pair):  # the pair takes the twin's weights
        linears = [m for m in critic.net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for w, b, layer in zip(twin.weights, twin.biases, linears):
                layer.weight.copy_(w[i].T)
                layer.bias.copy_(b[i, 0])
    return twin, pair


def test_twin_critic_is_two_critics_in_values_and_gradients():
    twin, pair = _twin_and_pair()
    obs, act = torch.randn(256, 12, dtype=torch.float32), torch.rand(256, 4) * 2 - 1
    obs_t, act_t = obs.clone().requires_grad_(True), act.clone().requires_grad_(True)
    obs_p, act_p = obs.clone().requires_grad_(True), act.clone().requires_grad_(True)
    q = twin(obs_t, act_t)
    assert q.shape == (2, 256)
    q1, q2 = pair[0](obs_p, act_p), pair[1](obs_p, act_p)
    torch.testing.assert_close(q[0], q1, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(q[1], q2, rtol=1e-6, atol=1e-6)
    target = torch.randn(256)
    # The loss of the update (each critic's MSE, summed) and the actor's min of the pair.
    ((q - target).square().mean(dim=1).sum() + q.min(dim=0).values.sum()).backward()
    (F.mse_loss(q1, target) + F.mse_loss(q2, target) + torch.min(q1, q2).sum()).backward()
    for i, critic in enumerate(pair):
        linears = [m for m in critic.net if isinstance(m, torch.nn.Linear)]
        for w, b, layer in zip(twin.weights, twin.biases, linears):
            torch.testing.assert_close(w.grad[i], layer.weight.grad.T, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(b.grad[i, 0], layer.bias.grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(obs_t.grad, obs_p.grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(act_t.grad, act_p.grad, rtol=1e-5, atol=1e-6)


def test_frozen_twin_critic_passes_gradients_to_the_actions_only():
    twin, pair = _twin_and_pair()
    obs, act = torch.randn(64, 12), (torch.rand(64, 4) * 2 - 1).requires_grad_(True)
    twin(obs, act, frozen=True).min(dim=0).values.sum().backward()
    assert all(p.grad is None for p in twin.parameters())
    reference = act.detach().clone().requires_grad_(True)
    torch.min(pair[0](obs, reference), pair[1](obs, reference)).sum().backward()
    torch.testing.assert_close(act.grad, reference.grad, rtol=1e-5, atol=1e-6)


def test_twin_critic_initializes_each_layer_like_nn_linear():
    twin = TwinCritic(12, 4, (400, 300))
    for w, b in zip(twin.weights, twin.biases):
        bound = 1.0 / math.sqrt(w.shape[1])
        assert w.abs().max() <= bound and b.abs().max() <= bound
        assert w.abs().max() > 0.9 * bound  # uniform over the whole range, not a narrower one
        assert not torch.equal(w[0], w[1])  # two critics, not one twice


def test_load_critics_copies_separate_critics_in():
    twin, pair = _twin_and_pair(seed=1)
    other = TwinCritic(12, 4, (40, 30))
    other.load_critics(pair)
    for a, b in zip(twin.parameters(), other.parameters()):
        assert torch.equal(a, b)


def _reference_update(agent: SAC, batch: dict, pair, targets, actor, log_alpha, opts) -> None:
    """SPEC 7's step written out with two separate critics, two targets and plain Adam."""
    c = agent.config
    obs, act, rew, nxt, term = batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["terminated"]
    alpha = log_alpha.exp().detach()
    with torch.no_grad():
        next_act, next_logp = actor.sample(nxt)
        next_q = torch.min(targets[0](nxt, next_act), targets[1](nxt, next_act))
        y = rew + c.gamma * (1.0 - term) * (next_q - alpha * next_logp)
    loss = F.mse_loss(pair[0](obs, act), y) + F.mse_loss(pair[1](obs, act), y)
    opts["critic"].zero_grad()
    loss.backward()
    opts["critic"].step()
    new_act, logp = actor.sample(obs)
    for critic in pair:
        critic.requires_grad_(False)
    actor_loss = (alpha * logp - torch.min(pair[0](obs, new_act), pair[1](obs, new_act))).mean()
    opts["actor"].zero_grad()
    actor_loss.backward()
    opts["actor"].step()
    for critic in pair:
        critic.requires_grad_(True)
    alpha_loss = -(log_alpha * (logp.detach() + c.target_entropy)).mean()
    opts["alpha"].zero_grad()
    alpha_loss.backward()
    opts["alpha"].step()
    with torch.no_grad():
        for target, online in zip(targets, pair):
            for t, o in zip(target.parameters(), online.parameters()):
                t.mul_(1.0 - c.tau).add_(o, alpha=c.tau)


def _split(twin: TwinCritic, i: int) -> list[torch.Tensor]:
    out = []
    for w, b in zip(twin.weights, twin.biases):
        out += [w[i].T, b[i, 0]]
    return out


def test_one_update_step_is_spec_7_with_two_separate_critics():
    config = SACConfig(hidden=(32, 24), batch_size=64, buffer_size=64, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-2, tau=0.05)
    agent = SAC(config, seed=3)
    # Targets apart from the critics (as after training), so the Polyak step shows.
    with torch.no_grad():
        for p in agent.targets.parameters():
            p.add_(0.01 * torch.randn_like(p))
    actor = copy.deepcopy(agent.actor)
    pair, targets = [Critic(12, 4, config.hidden) for _ in range(2)], [Critic(12, 4, config.hidden) for _ in range(2)]
    for i in range(2):
        for group, twin in ((pair, agent.critics), (targets, agent.targets)):
            with torch.no_grad():
                for p, q in zip(group[i].parameters(), _split(twin, i)):
                    p.copy_(q)
    log_alpha = agent.log_alpha.detach().clone().requires_grad_(True)
    opts = {"critic": torch.optim.Adam([p for c in pair for p in c.parameters()], lr=config.critic_lr, foreach=False),
            "actor": torch.optim.Adam(actor.parameters(), lr=config.actor_lr, foreach=False),
            "alpha": torch.optim.Adam([log_alpha], lr=config.alpha_lr, foreach=False)}
    gen = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(64, 12, generator=gen), "action": torch.rand(64, 4, generator=gen) * 2 - 1,
             "reward": torch.randn(64, generator=gen), "next_obs": torch.randn(64, 12, generator=gen),
             "terminated": (torch.rand(64, generator=gen) < 0.2).float()}
    before = {"actor": [p.detach().clone() for p in agent.actor.parameters()],
              "critics": [p.detach().clone() for p in agent.critics.parameters()],
              "targets": [p.detach().clone() for p in agent.targets.parameters()]}
    torch.manual_seed(11)
    losses = agent.update(batch)
    torch.manual_seed(11)  # the same noise draws, in the same order
    _reference_update(agent, batch, pair, targets, actor, log_alpha, opts)
    tight = {"rtol": 1e-5, "atol": 1e-6}
    for a, b in zip(agent.actor.parameters(), actor.parameters()):
        torch.testing.assert_close(a, b, **tight)
    for i in range(2):
        for a, b in zip(_split(agent.critics, i), pair[i].parameters()):
            torch.testing.assert_close(a, b, **tight)
        for a, b in zip(_split(agent.targets, i), targets[i].parameters()):
            torch.testing.assert_close(a, b, **tight)
    torch.testing.assert_close(agent.log_alpha, log_alpha, **tight)
    # Everything the step owns moved; the targets by tau of the way to the updated critics.
    for key in ("actor", "critics", "targets"):
        now = list(getattr(agent, key).parameters())
        assert all(not torch.equal(a, b) for a, b in zip(now, before[key])), key
    for t, old, o in zip(agent.targets.parameters(), before["targets"], agent.critics.parameters()):
        torch.testing.assert_close(t, (1 - config.tau) * old + config.tau * o, **tight)
    assert not any(p.requires_grad for p in agent.targets.parameters())
    assert all(p.requires_grad for p in agent.critics.parameters())
    assert set(losses) == {"critic_loss", "actor_loss", "alpha", "entropy"} and all(math.isfinite(v) for v in losses.values())
    assert losses["alpha"] == pytest.approx(agent.alpha, rel=1e-6)


def test_the_optimizers_use_torchs_fused_kernel():
    agent = SAC(SACConfig(hidden=(8,), batch_size=8, buffer_size=64))
    for opt in (agent.actor_opt, agent.critic_opt, agent.alpha_opt):
        assert opt.defaults.get("fused") or opt.defaults.get("foreach")


def test_device_names():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(None).type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="must be cpu or cuda"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU is available.*use --device cpu"):
            resolve_device("cuda")
