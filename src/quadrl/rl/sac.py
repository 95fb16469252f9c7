"""Soft Actor-Critic as the paper runs it [paper 3.3, Table 3; SPEC 7], in one file.

Read top to bottom: the configuration and its presets, the critics (twin critics with
Polyak-averaged targets), the replay buffer and one gradient step. The actor, a squashed Gaussian
whose log-sigma is a sigmoid scaled into [-9, 2], is :class:`quadrl.policy.actor.Actor` (the
learned controllers fly it without importing the learner); the loop that collects episodes from
a vectorized environment (many vehicles in parallel, each with its own randomized parameters)
and runs a fixed number of gradient steps after each finished episode is
:func:`quadrl.rl.train.train`.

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

from quadrl.policy.actor import Actor, SymmetricActor, mlp
from quadrl.policy.history import OBS_WIDTH


@dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of one training run. The ``paper`` preset is SPEC 7 exactly."""

    preset: str = "paper"
    """Name of the preset these values came from; every result says which."""
    episodes: int = 3000
    """Episodes to train for, counted over all parallel vehicles [paper: 3000]."""
    env_steps: int = 0
    """Transitions to train for instead (all vehicles together); 0: ``episodes`` is the budget.
    The adaptive preset counts transitions: its episodes are of different lengths (40 and
    100 Hz) and its first ones end in crashes within a second."""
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
    gradient_steps_per_step: float = 0.0
    """Gradient steps per collected transition, on top of the per-episode ones (0: none, the
    paper's schedule). The adaptive preset updates this way: its episodes end at different
    lengths (40 and 100 Hz, early crashes), and per-episode updates would give its first
    crash-short episodes about one update per transition."""
    target_entropy: float = -4.0
    """Entropy target, minus the action dimension [paper 4.1]."""
    initial_alpha: float = 1.0
    """The temperature the run starts at (1: ``log alpha = 0``, as SPEC 7 starts). A warm start
    (``TrainConfig.init_policy``) starts near the temperature its actor ended at: from 1, the
    entropy term would widen a finished actor again before the temperature came down (the
    shipped adaptive run ended at 0.005, about 18 000 gradient steps of ``alpha_lr`` away)."""
    prior_weight: float = 0.0
    """A warm start's anchor [chosen, after measurement]: the actor's loss adds ``prior_weight *
    mean|Q| * mean((mu(s) - mu_0(s))^2)``, the squared distance of its deterministic actions from
    those of the actor it started from (``TrainConfig.init_policy``), scaled by the critics'
    magnitude as TD3+BC scales its behaviour term (Fujimoto and Gu, 2021), so that one weight
    fits any reward scale. 0: none (SPEC 7). Why: the shipped adaptive actor fine-tuned without it
    crashed every test flight within 230 gradient steps of the critics' 10 000-step warm-up
    (fresh critics, trained on the actor's own narrow actions, point its gradient off the data);
    with 0.3 or 1 it flew on (README "Warm start")."""

    def __post_init__(self):
        positive_ints = ("episodes", "num_envs", "buffer_size", "batch_size")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"SAC config: {name} = {value!r} must be an integer >= 1")
        if isinstance(self.env_steps, bool) or not isinstance(self.env_steps, (int, np.integer)) or self.env_steps < 0:
            raise ValueError(f"SAC config: env_steps = {self.env_steps!r} must be an integer >= 0 (0: the budget is episodes)")
        per_episode, per_step = self.gradient_steps_per_episode, self.gradient_steps_per_step
        if not isinstance(per_episode, (int, np.integer)) or isinstance(per_episode, bool) or per_episode < 0:
            raise ValueError(f"SAC config: gradient_steps_per_episode = {per_episode!r} must be an integer >= 0")
        if isinstance(per_step, bool) or not isinstance(per_step, (int, float)) or not (math.isfinite(per_step) and 0.0 <= per_step <= 16.0):
            raise ValueError(f"SAC config: gradient_steps_per_step = {per_step!r} must be a number in [0, 16]")
        if per_episode == 0 and per_step == 0:
            raise ValueError("SAC config: gradient_steps_per_episode and gradient_steps_per_step are both 0: the learner would never learn")
        if not isinstance(self.initial_random_steps, (int, np.integer)) or self.initial_random_steps < 0:
            raise ValueError(f"SAC config: initial_random_steps = {self.initial_random_steps!r} must be an integer >= 0")
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value < 1.0):
                raise ValueError(f"SAC config: {name} = {value!r} must be in (0, 1)")
        for name, lo, hi in (("initial_alpha", 1e-6, 100.0), ("target_entropy", -64.0, 4.0), ("prior_weight", 0.0, 100.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"SAC config: {name} = {value!r} must be a number in [{lo:g}, {hi:g}]")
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
# [chosen] the fast preset's values, stopped at 600 episodes: flown with the position integral
# (quadrl.policy.integral), its seed-0 run first met every target of issue 12 at
# episode 503 (benchmarks/time_to_quality.py, checkpoints every 50 episodes); 600 leaves a margin
# for the checkpoint-to-checkpoint swings of payload success (75% at 453, 99% at 503).
PRESETS["quick"] = replace(PRESETS["fast"], preset="quick", episodes=600)
# [chosen] the adaptive controller's (quadrl.rl.adaptive): the fast preset's learner on 32 vehicles,
# half of them agile, for 3e6 transitions (187 000 gradient steps; at 1.5e6 neither window length
# flew the paper's course, README "Adaptive controller"); one gradient step per 16
# transitions (the fast preset's 64 per 1200-step episode is one per 19) instead of per episode: per
# episode, its first, crash-short episodes got one update per transition and it had not learned to
# stay up after 600 episodes (25 000 updates). A 6e5 buffer keeps its checkpoints under 1 GB.
PRESETS["adaptive"] = replace(PRESETS["fast"], preset="adaptive", env_steps=3_000_000, num_envs=32, buffer_size=600_000,
                              gradient_steps_per_episode=0, gradient_steps_per_step=1 / 16)


def preset(name: str, **overrides) -> SACConfig:
    """A preset by name, with some fields replaced."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


# --------------------------------------------------------------------------------- critics
class Critic(nn.Module):
    """``Q(s, a)``: an MLP on the concatenated state and action, linear output [paper 3.3].
    The learner keeps its pair in one :class:`TwinCritic`; this single one is the reference
    the twin is tested against."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


class TwinCritic(nn.Module):
    """The twin critics [paper 3.3] as one network: layer ``k`` holds both critics' weights
    stacked, ``weight_k`` ``(2, in, out)`` and ``bias_k`` ``(2, 1, out)``, so one
    ``torch.baddbmm`` computes the layer for the pair. Critic ``i`` is exactly an MLP with
    weights ``weight_k[i].T`` and biases ``bias_k[i, 0]``, initialized as ``nn.Linear``
    initializes its own (uniform in +-1/sqrt(in)); ``forward`` returns ``(2, batch)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], copies: int = 2):
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.copies = copies
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(copies, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(copies, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """Both critics' ``Q(s, a)``, ``(2, batch)``. ``frozen``: gradients flow to the inputs
        only, not to the weights (the actor's loss: no weight gradient nobody uses)."""
        x = torch.cat([obs, act], dim=-1).expand(self.copies, -1, -1)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            if frozen:
                w, b = w.detach(), b.detach()
            x = torch.baddbmm(b, x, w)
            if k < last:
                x = torch.relu(x)
        return x.squeeze(-1)

    @torch.no_grad()
    def load_critics(self, critics: list[Critic]) -> None:
        """Copy separate :class:`Critic` s' weights into the stacked ones (tests, conversion)."""
        for i, critic in enumerate(critics):
            linears = [m for m in critic.net if isinstance(m, nn.Linear)]
            for w, b, layer in zip(self.weights, self.biases, linears):
                w[i].copy_(layer.weight.T)
                b[i, 0].copy_(layer.bias)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``target <- tau online + (1 - tau) target``, every parameter in one fused
    ``_foreach`` call (the stacked critics have six tensors in all)."""
    targets, onlines = list(target.parameters()), list(online.parameters())
    torch._foreach_mul_(targets, 1.0 - tau)
    torch._foreach_add_(targets, onlines, alpha=tau)


# --------------------------------------------------------------------------------- replay
@dataclass
class ReplayBuffer:
    """A ring of transitions in float32 arrays (``(capacity, ...)``)."""

    capacity: int
    obs_dim: int
    act_dim: int
    privileged_dim: int = 0
    """Columns of what only the critics see (the adaptive controller's privileged truth); 0: none."""
    discounted: bool = False
    """Whether each transition carries its own ``discount`` (transitions of several control rates)."""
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
            if self.discounted:
                self.arrays["discount"] = np.zeros(self.capacity, np.float32)
            if self.privileged_dim:
                self.arrays["privileged"] = np.zeros((self.capacity, self.privileged_dim), np.float32)
                self.arrays["next_privileged"] = np.zeros((self.capacity, self.privileged_dim), np.float32)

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
def resolve_device(device: str | torch.device | None = None) -> torch.device:
    """``cpu`` or ``cuda``; None: cuda when a GPU is present, else cpu. ``ValueError`` (one
    line) for ``cuda`` without a GPU or any other name."""
    name = ("cuda" if torch.cuda.is_available() else "cpu") if device is None else str(device)
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise ValueError(f"device = {name!r} must be cpu or cuda")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device = {name!r}: no CUDA GPU is available to this torch ({torch.__version__}); use --device cpu")
    return torch.device(name)


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with its fused kernel (one kernel for every parameter's update; on the CPU since
    torch 2.4), else its multi-tensor ``foreach`` path. The same update rule either way."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # a torch or device without the fused kernel
        return torch.optim.Adam(params, lr=lr, foreach=True)


class SAC:
    """Networks, optimizers and temperature of one learner, and its gradient step."""

    def __init__(self, config: SACConfig, obs_dim: int = 12, act_dim: int = 4, seed: int = 0,
                 device: str | torch.device | None = "cpu", privileged_dim: int = 0, symmetry_tables: list | None = None):
        """``privileged_dim``: columns the critics read beside the actor's input (asymmetric
        actor-critic: the truth a simulator knows and a flight controller does not); the batches
        then carry ``privileged`` and ``next_privileged``. ``symmetry_tables``: the mirror maps
        (:func:`quadrl.policy.symmetry.mirror_tables`) the policy is the actor averaged over, in
        collection, in the critics' targets, in the actor's loss and its anchor
        (:class:`~quadrl.policy.actor.SymmetricActor`); None: the actor itself."""
        self.config = config
        self.privileged_dim = int(privileged_dim)
        self.device = resolve_device(device)
        torch.manual_seed(seed)
        self.actor = Actor(obs_dim, act_dim, config.hidden).to(self.device)
        self.symmetry_tables = symmetry_tables
        self.policy = self._policy_of(self.actor)
        """What acts and what the losses differentiate: the actor, or the actor averaged over the maps."""
        self.critics = TwinCritic(obs_dim + self.privileged_dim, act_dim, config.hidden).to(self.device)
        self.targets = TwinCritic(obs_dim + self.privileged_dim, act_dim, config.hidden).to(self.device)
        self.targets.load_state_dict(self.critics.state_dict())
        self.targets.requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(config.initial_alpha), requires_grad=True, device=self.device)
        self.actor_opt = _adam(self.actor.parameters(), config.actor_lr)
        self.critic_opt = _adam(self.critics.parameters(), config.critic_lr)
        self.alpha_opt = _adam([self.log_alpha], config.alpha_lr)
        self.prior: Actor | SymmetricActor | None = None
        """The policy a warm start began from, fixed (:meth:`set_prior`); None: no anchor."""
        self.prior_actor: Actor | None = None
        """The anchor's actor tensors, what a checkpoint keeps (:meth:`set_prior`)."""
        self.teacher: Actor | None = None
        """A teacher of some transitions (:meth:`set_teacher`); None: none."""
        self.teacher_hidden: tuple[int, ...] = ()
        self.teacher_rows = None
        self.teacher_weight = 0.0
        self.teacher_commands = None
        """``privileged -> (B, 4) bool``: the commands of a taught row the teacher pulls; None: all four."""
        self.teacher_filter = False
        """Teach only where the critics prefer the teacher's action (``AdaptiveConfig.teacher_filter``)."""
        self.auxiliary: nn.Linear | None = None
        """The head that predicts the privileged truth from the actor's last hidden layer (:meth:`set_auxiliary`); None: none."""
        self.auxiliary_opt: torch.optim.Adam | None = None
        self.auxiliary_weight = 0.0

    def _policy_of(self, actor: Actor) -> Actor | SymmetricActor:
        return actor if self.symmetry_tables is None else SymmetricActor(actor, self.symmetry_tables).to(self.device)

    def set_prior(self, state_dict: dict[str, torch.Tensor]) -> None:
        """Fix the actor of these tensors as the anchor of ``config.prior_weight``."""
        prior = Actor(self.actor.body[0].in_features, self.actor.mean.out_features, self.config.hidden).to(self.device)
        prior.load_state_dict(state_dict)
        prior.requires_grad_(False)
        self.prior_actor = prior
        self.prior = self._policy_of(prior)

    def set_teacher(self, state_dict: dict[str, torch.Tensor], hidden: tuple[int, ...], rows, weight: float,
                    *, commands=None, filtered: bool = False) -> None:
        """Fix the actor of these tensors (reading the 12-value observation, the first columns of
        this actor's input) as the teacher of the transitions ``rows(privileged) -> (B,) bool``
        picks: there the actor's loss pulls its deterministic action toward the teacher's with
        ``weight`` (scaled as the anchor), in place of the anchor. ``commands(privileged) ->
        (B, 4) bool``: only these commands of a taught row, the rest kept to the anchor; ``filtered``: only the rows where the smaller critic values the
        teacher's action above the actor's deterministic one."""
        teacher = Actor(OBS_WIDTH, self.actor.mean.out_features, tuple(hidden)).to(self.device)
        teacher.load_state_dict(state_dict)
        teacher.requires_grad_(False)
        self.teacher, self.teacher_hidden, self.teacher_rows, self.teacher_weight = teacher, tuple(hidden), rows, float(weight)
        self.teacher_commands, self.teacher_filter = commands, bool(filtered)

    def set_auxiliary(self, weight: float) -> None:
        """Give the actor an auxiliary target (``AdaptiveConfig.auxiliary_weight``): a linear head on
        its last hidden layer predicts the batch's ``privileged`` columns, and its squared error,
        times ``weight`` and the critics' magnitude, joins the actor's loss; the head has its own
        Adam at the actor's rate. Needs ``privileged_dim``."""
        if not self.privileged_dim:
            raise ValueError("an auxiliary target needs the privileged truth (privileged_dim > 0)")
        self.auxiliary = nn.Linear(self.actor.mean.in_features, self.privileged_dim).to(self.device)
        self.auxiliary_opt = _adam(self.auxiliary.parameters(), self.config.actor_lr)
        self.auxiliary_weight = float(weight)

    @torch.no_grad()
    def taught_commands(self, privileged: torch.Tensor, seen: torch.Tensor, taught_action: torch.Tensor,
                        mine: torch.Tensor) -> torch.Tensor:
        """``(B, 4)`` bool: the motor commands the teacher pulls, of the rows ``teacher_rows`` picks,
        where the critics (reading ``seen``) prefer ``taught_action`` to the actor's ``mine`` if
        ``teacher_filter``, and only those ``teacher_commands`` picks if set."""
        taught = self.teacher_rows(privileged)
        if self.teacher_filter:
            taught = taught & (self.critics(seen, taught_action).min(dim=0).values > self.critics(seen, mine).min(dim=0).values)
        taught = taught[:, None].expand_as(mine)
        return taught if self.teacher_commands is None else taught & self.teacher_commands(privileged)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def update(self, batch: dict[str, torch.Tensor], *, actor: bool = True) -> dict[str, float]:
        """One gradient step of the critics, the actor and the temperature, then Polyak.
        ``actor=False``: the critics' step and Polyak only, the actor and the temperature kept
        (a warm start's critic warm-up, ``TrainConfig.critic_warmup``)."""
        c = self.config
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        obs, act, rew, nxt, term = batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["terminated"]
        # What the critics read: the actor's input, and the privileged truth where there is one.
        seen, next_seen = (torch.cat([obs, batch["privileged"]], -1), torch.cat([nxt, batch["next_privileged"]], -1)) \
            if self.privileged_dim else (obs, nxt)
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_act, next_logp = self.policy.sample(nxt)
            next_q = self.targets(next_seen, next_act).min(dim=0).values  # the smaller target critic
            # Truncated episodes bootstrap: only a true termination stops the return.
            # A transition of its own control rate brings its own discount (the same per second).
            gamma = batch["discount"] if "discount" in batch else c.gamma
            target = rew + gamma * (1.0 - term) * (next_q - alpha * next_logp)
        q = self.critics(seen, act)
        # Each critic's mean squared error, summed: F.mse_loss(q1, y) + F.mse_loss(q2, y).
        critic_loss = (q - target).square().mean(dim=1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        if not actor:
            polyak_update(self.targets, self.critics, c.tau)
            critic, log_alpha = torch.stack([critic_loss.detach(), self.log_alpha.detach()]).tolist()
            return {"critic_loss": critic, "actor_loss": float("nan"), "alpha": math.exp(log_alpha), "entropy": float("nan")}

        new_act, logp = self.policy.sample(obs)
        # The actor's gradient flows through the (just updated) critics to the actions only.
        q_new = self.critics(seen, new_act, frozen=True).min(dim=0).values
        actor_loss = (alpha * logp - q_new).mean()
        anchored = self.prior is not None and c.prior_weight > 0.0
        if self.teacher is not None:
            # Per row and motor, the squared distance of the deterministic action from its anchor's,
            # weighted prior_weight, or teacher_weight where the teacher teaches (its action the anchor).
            mine = self.policy.deterministic(obs)
            with torch.no_grad():
                anchor = self.prior.deterministic(obs) if anchored else torch.zeros_like(new_act)
                weight = torch.full_like(anchor, c.prior_weight if anchored else 0.0)
                taught_action = self.teacher.deterministic(obs[:, :OBS_WIDTH])
                taught = self.taught_commands(batch["privileged"], seen, taught_action, mine)
                anchor = torch.where(taught, taught_action, anchor)
                weight = torch.where(taught, self.teacher_weight, weight)
            distance = (weight * (mine - anchor).square()).mean()
            actor_loss = actor_loss + q_new.detach().abs().mean() * distance
        elif anchored:
            with torch.no_grad():
                anchor = self.prior.deterministic(obs)
            distance = (self.policy.deterministic(obs) - anchor).square().mean()
            actor_loss = actor_loss + c.prior_weight * q_new.detach().abs().mean() * distance
        taught_share = None
        if self.teacher is not None:
            taught_share = taught.any(dim=1).float().mean()
        auxiliary_loss = None
        if self.auxiliary is not None:
            predicted = self.auxiliary(self.actor.body(obs))
            auxiliary_loss = (predicted - batch["privileged"]).square().mean()
            actor_loss = actor_loss + self.auxiliary_weight * q_new.detach().abs().mean() * auxiliary_loss
            self.auxiliary_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        if self.auxiliary is not None:
            self.auxiliary_opt.step()

        logp = logp.detach()
        alpha_loss = -(self.log_alpha * (logp + c.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        polyak_update(self.targets, self.critics, c.tau)
        # One transfer (one device sync) for every figure the loop logs.
        extra = {"auxiliary_loss": auxiliary_loss, "taught_share": taught_share}
        extra = {k: v.detach() for k, v in extra.items() if v is not None}
        critic, actor, log_alpha, entropy, *rest = torch.stack(
            [critic_loss.detach(), actor_loss.detach(), self.log_alpha.detach(), -logp.mean(), *extra.values()]).tolist()
        return {"critic_loss": critic, "actor_loss": actor, "alpha": math.exp(log_alpha), "entropy": entropy, **dict(zip(extra, rest))}

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        action = self.policy.deterministic(t) if deterministic else self.policy.sample(t)[0]
        return action.cpu().numpy()
