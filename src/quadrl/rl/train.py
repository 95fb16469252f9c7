"""The training loop: collect from a vectorized waypoint environment, update after each finished
episode, test deterministically now and then, checkpoint atomically, resume exactly.

A checkpoint holds everything the run depends on (networks, optimizers, temperature, replay
buffer, the environment with its per-vehicle generators, torch's and NumPy's random states,
counters and the metrics so far), so a run killed at any point and resumed from its last
checkpoint continues as if it had never stopped (tested).

Nothing in a checkpoint or a policy file is code. A checkpoint is a ``torch.save`` of tensors
and plain containers only, read back with ``torch.load(weights_only=True)``, behind a header
with its SHA-256 (:func:`quadrl.io.read_checked`): a truncated or damaged file is refused with
one line before anything parses it. The environment goes in as a plain tree of its attributes
(:mod:`quadrl.rl.state_tree`) that is written back into a freshly built environment. The final
actor is ``policy.safetensors`` (:mod:`quadrl.policy.file`).
"""

from __future__ import annotations

import io
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from quadrl.envs.flight import FlightStep, fly_once
from quadrl.envs.gym_envs import WaypointVectorEnv
from quadrl.envs.observation import E_POS
from quadrl.envs.wrappers import VelocityCommandVectorEnv
from quadrl.io import ViewReader, atomic_write_checked, file_sha256, read_checked, write_csv
from quadrl.policy.file import save_policy
from quadrl.policy.history import DEFICIT_WIDTH, OBS_WIDTH
from quadrl.policy.symmetry import mirror_tables
from quadrl.rl import state_tree
from quadrl.rl.adaptive import PRIVILEGED_WIDTH, AdaptiveConfig, AdaptiveTrainingEnv, discounts, mirror_half, taught_rows, weak_motors
from quadrl.rl.sac import SAC, ReplayBuffer, SACConfig

CONTROLLERS = ("fully-learned", "fixed", "cascade", "adaptive")
TEST_VEHICLES = 16
"""Deterministic test flights per test point [chosen]: waypoint experiment (40 Hz, 12.5 s)."""
CHECKPOINT = "checkpoint.ckpt"
"""A run's checkpoint in its folder (a checksummed ``torch.save`` of plain data)."""
POLICY = "policy.safetensors"
"""A finished run's actor in its folder."""
CHECKPOINT_KIND = "training-checkpoint"


@dataclass(frozen=True)
class TrainConfig:
    controller: str = "fully-learned"
    """``fully-learned`` (training vehicles), ``fixed`` (the fixed vehicle only) or ``cascade``."""
    sac: SACConfig = field(default_factory=SACConfig)
    seed: int = 0
    test_every: int = 50
    """Episodes between deterministic test points for the training curves."""
    checkpoint_every: int = 50
    """Episodes between checkpoints."""
    velocity_gains: str | None = None
    """``cascade`` only: the velocity PID's gains file; None: the shipped ``tuned-velocity``.
    The policy file keeps the gains it was trained with."""
    adaptive: AdaptiveConfig | None = None
    """``adaptive`` only: its history window and training distribution (None: the defaults)."""
    init_policy: str | None = None
    """A warm start: a policy file of this controller (the same hidden sizes and window) whose actor
    the run starts from instead of a random one, to fine-tune it on this run's distribution; the
    critics start fresh (the policy file holds no critics). Read once, when the run starts: a
    resumed run takes the actor from its checkpoint. None: a random actor, as SPEC 7. The uniform-
    random steps are still ``sac.initial_random_steps`` here; ``quadrl train --init-policy`` sets them
    to 0, so that the warm actor collects from the first step."""
    critic_warmup: int = 0
    """Gradient steps at the run's start in which only the critics learn (the actor and the
    temperature kept), so that a warm-started actor is not pulled by critics that have not yet
    learned its values. 0: none."""

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r} must be one of {CONTROLLERS}")
        if self.controller == "adaptive" and self.adaptive is None:
            object.__setattr__(self, "adaptive", AdaptiveConfig())
        if self.adaptive is not None and self.controller != "adaptive":
            raise ValueError(f"the adaptive settings (--history) are for controller = 'adaptive', not {self.controller!r}")
        if self.adaptive is not None and self.sac.num_envs < 2:
            raise ValueError(f"num_envs = {self.sac.num_envs}: the adaptive controller trains on two vehicle families, so it needs >= 2")
        for name in ("test_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be >= 1")
        if self.velocity_gains is not None and self.controller != "cascade":
            raise ValueError(f"velocity_gains (--velocity-gains) is for the cascade only, not controller = {self.controller!r}")
        warmup = self.critic_warmup
        if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or warmup < 0:
            raise ValueError(f"critic_warmup (--critic-warmup) = {warmup!r} must be an integer >= 0 (gradient steps)")
        if self.init_policy is not None and not isinstance(self.init_policy, str):
            raise ValueError(f"init_policy (--init-policy) = {self.init_policy!r} must be a path (a string) or null")
        if self.sac.prior_weight > 0 and self.init_policy is None:
            raise ValueError(f"prior_weight (--prior-weight) = {self.sac.prior_weight!r} anchors a warm start's actor to "
                             "the one it began from: give --init-policy (or leave it at 0)")


def velocity_gains_of(env) -> dict | None:
    """The velocity PID gains a cascade run's environment (:func:`make_env`) flies with, as a
    gains-file dict; None for an environment without the velocity PID inside."""
    while env is not None:
        if isinstance(env, VelocityCommandVectorEnv):
            return env.pid.gains.to_dict()
        env = getattr(env, "env", None)
    return None


def make_env(controller: str, num_envs: int, mode: str = "train", vehicles: str | None = None,
             velocity_gains: str | None = None):
    """The training (or test) environment of a controller."""
    vehicle_set = vehicles or ("fixed" if controller == "fixed" else None)
    env = WaypointVectorEnv(num_envs, mode=mode, vehicles=vehicle_set)
    if controller == "cascade":
        env = VelocityCommandVectorEnv(env, velocity_gains)
    return env


@dataclass
class TrainState:
    """Everything a run carries from one step to the next."""

    agent: SAC
    buffer: ReplayBuffer
    env: object
    obs: np.ndarray
    restarting: np.ndarray
    episode_return: np.ndarray
    rng: np.random.Generator
    privileged: np.ndarray | None = None
    """The adaptive controller's privileged rows of ``obs`` (what its critics see); None otherwise."""
    episodes: int = 0
    env_steps: int = 0
    gradient_steps: int = 0
    update_credit: float = 0.0
    """Gradient steps earned by transitions (``gradient_steps_per_step``) and not taken yet."""
    wall_time_s: float = 0.0
    metrics: list[dict] = field(default_factory=list)
    recent_returns: list[float] = field(default_factory=list)
    losses: dict = field(default_factory=dict)
    warm_start: dict | None = None
    """What the run started from (``TrainConfig.init_policy``): the policy's file name and SHA-256
    as read at the start, the critic warm-up, the starting temperature and the anchor's weight;
    None: a random actor."""
    teacher: dict | None = None
    """What taught the run (``AdaptiveConfig.teacher``): its name, SHA-256, weight, channels and
    filter; None: nothing."""


def set_threads(threads: int | None = None) -> int:
    """Give torch (and the simulator) ``threads`` threads in this process; None: every core it
    may run on (:func:`quadrl.parallel.available_cores`). Runs side by side pass their share,
    so that together they never ask for more threads than there are cores. Returns the count."""
    from quadrl.parallel import available_cores, set_sim_threads

    n = available_cores() if threads is None else int(threads)
    if n < 1:
        raise ValueError(f"threads = {threads!r} must be >= 1")
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    set_sim_threads(n)
    return n


def warm_start_actor(config: TrainConfig, width: int) -> tuple[dict[str, torch.Tensor], dict]:
    """The actor tensors of ``config.init_policy``, checked to fit the run (a policy of its
    controller, with its hidden sizes and, adaptive, its window), and the record of them the
    run's policy file keeps (:attr:`TrainState.warm_start`). ``ValueError`` (one line naming the
    file, what differs and what to do) otherwise."""
    from quadrl.policy.file import load_policy

    path = config.init_policy
    try:
        state, meta = load_policy(path, config.controller)
    except ValueError as err:
        raise ValueError(f"--init-policy: {err}") from None
    hidden = tuple(config.sac.hidden)
    if tuple(meta["hidden"]) != hidden:
        raise ValueError(f"--init-policy {path}: its actor has hidden sizes {meta['hidden']}, this run's preset "
                         f"{config.sac.preset!r} has {list(hidden)}; warm-start a run of the policy's sizes")
    widened = (config.adaptive is not None and config.adaptive.allocation_input and not meta.get("allocation_input")
               and meta["obs_dim"] + DEFICIT_WIDTH == width)
    if meta["obs_dim"] != width and not widened:
        raise ValueError(f"--init-policy {path}: its actor reads {meta['obs_dim']} inputs (history {meta.get('history')}), "
                         f"this run's {width} (history {config.adaptive.history if config.adaptive else None}); "
                         "give the policy's --history")
    if widened:  # the allocation's deficits enter with zero weights: the actor starts where the file flew
        first = "body.0.weight"
        state = {**state, first: torch.cat([state[first], state[first].new_zeros(state[first].shape[0], DEFICIT_WIDTH)], dim=1)}
    record = {"policy": Path(path).name, "sha256": file_sha256(path),
              "critic_warmup": config.critic_warmup, "initial_alpha": config.sac.initial_alpha,
              "prior_weight": config.sac.prior_weight, **({"widened_by_deficits": True} if widened else {})}
    return state, record


def teacher_actor(config: TrainConfig) -> tuple[dict[str, torch.Tensor], tuple[int, ...], dict]:
    """The actor tensors and hidden sizes of ``config.adaptive.teacher`` (a policy file, or a
    shipped controller's name), checked to read the 12-value observation, and the record of it
    the run's policy file keeps. ``ValueError`` (one line naming the file and what to do) otherwise."""
    from quadrl.policy.file import load_policy, shipped_policy_path

    name = config.adaptive.teacher
    path = shipped_policy_path(name) if name in CONTROLLERS else Path(name)
    try:
        state, meta = load_policy(path)
    except ValueError as err:
        raise ValueError(f"adaptive config: teacher: {err}") from None
    if meta["obs_dim"] != OBS_WIDTH:
        raise ValueError(f"adaptive config: teacher {path} reads {meta['obs_dim']} inputs; a teacher reads SPEC 3's "
                         f"{OBS_WIDTH}-value observation (a fully-learned or fixed policy)")
    record = {"policy": name, "sha256": file_sha256(path), "weight": config.adaptive.teacher_weight,
              "channels": config.adaptive.teacher_channels, "filter": config.adaptive.teacher_filter}
    return state, tuple(meta["hidden"]), record


def set_teacher(agent: SAC, config: TrainConfig, tensors: dict[str, torch.Tensor], hidden) -> None:
    paper_hz = config.adaptive.paper_hz
    agent.set_teacher(tensors, tuple(hidden), lambda privileged: taught_rows(privileged, paper_hz), config.adaptive.teacher_weight,
                      commands=weak_motors if config.adaptive.teacher_channels == "weak" else None,
                      filtered=config.adaptive.teacher_filter)


def new_state(config: TrainConfig, device: str | torch.device | None = "cpu", *, warm_start: bool = True) -> TrainState:
    """A run at its start: the environment reset at the run's seed, a fresh learner (its actor
    from ``config.init_policy`` where one is given and ``warm_start``), an empty buffer."""
    c = config.sac
    if config.adaptive is not None:
        env = AdaptiveTrainingEnv(c.num_envs, config.adaptive)
        env.set_progress(0.0)  # the first episodes start the curriculum
        width, privileged = config.adaptive.input_width, PRIVILEGED_WIDTH
    else:
        env = make_env(config.controller, c.num_envs, velocity_gains=config.velocity_gains)
        width, privileged = 12, 0
    obs, _ = env.reset(seed=config.seed)
    symmetry = config.adaptive.symmetry if config.adaptive is not None else None
    tables = mirror_tables(symmetry, config.adaptive.history, config.adaptive.allocation_input) if symmetry is not None else None
    agent = SAC(c, obs_dim=width, seed=config.seed, device=device, privileged_dim=privileged, symmetry_tables=tables)
    record = None
    if config.init_policy is not None and warm_start:
        tensors, record = warm_start_actor(config, width)
        agent.actor.load_state_dict(tensors)
        if c.prior_weight > 0:
            agent.set_prior(tensors)
    if config.adaptive is not None and config.adaptive.auxiliary_weight > 0:
        agent.set_auxiliary(config.adaptive.auxiliary_weight)
    teacher = None
    if config.adaptive is not None and config.adaptive.teacher is not None and warm_start:
        tensors, hidden, teacher = teacher_actor(config)
        set_teacher(agent, config, tensors, hidden)
    return TrainState(
        agent=agent, warm_start=record, teacher=teacher,
        buffer=ReplayBuffer(c.buffer_size, width, 4, privileged, discounted=config.adaptive is not None),
        env=env,
        obs=obs,
        privileged=env.privileged.copy() if privileged else None,
        restarting=np.zeros(c.num_envs, dtype=bool),
        episode_return=np.zeros(c.num_envs),
        rng=np.random.default_rng([config.seed, 1]),
    )


def _test_flights(env, act, n: int, seed: int, gamma: float) -> dict[str, np.ndarray]:
    """Fly ``n`` deterministic test vehicles of ``env`` once each (:func:`quadrl.envs.flight.fly_once`;
    ``act(obs) -> actions``); per vehicle: success, return, discounted return and the final
    position error (NaN for a failure)."""
    ret = np.zeros(n)
    discounted = np.zeros(n)
    success = np.zeros(n, bool)
    final_error = np.full(n, np.nan)

    def score(flight: FlightStep) -> None:
        if flight.step == 0:
            return
        flying = flight.flying
        ret[flying] += flight.reward[flying]
        discounted[flying] += gamma ** (flight.step - 1) * flight.reward[flying]
        ended = flight.ended
        success[ended] = flight.info["is_success"][ended]
        final_error[ended] = np.linalg.norm(flight.obs[ended][:, E_POS], axis=1)

    fly_once(env, lambda obs, info: act(obs), seed=seed, on_step=score)
    return {"success": success, "return": ret, "discounted": discounted, "error": np.where(success, final_error, np.nan)}


def _scores(flights: dict[str, np.ndarray], prefix: str = "test") -> dict[str, float]:
    ok = flights["error"][flights["success"]]
    return {f"{prefix}_success": float(flights["success"].mean()), f"{prefix}_return": float(flights["return"].mean()),
            f"{prefix}_discounted_return": float(flights["discounted"].mean()),
            f"{prefix}_error": float(ok.mean()) if ok.size else float("nan")}


def score_policy(agent: SAC, controller: str, seed: int, n: int = TEST_VEHICLES, gamma: float = 0.99,
                 velocity_gains: str | None = None) -> dict[str, float]:
    """Deterministic flights of the waypoint experiment: success rate, mean return, mean
    discounted return (what SAC maximizes) and mean final position error (m) of the survivors."""
    env = make_env(controller, n, mode="experiment", velocity_gains=velocity_gains)
    return _scores(_test_flights(env, lambda obs: agent.act(obs, deterministic=True), n, seed, gamma))


def score_adaptive(agent: SAC, history: int, seed: int, n: int = TEST_VEHICLES, gamma: float = 0.99,
                   integral: bool = False, allocation=None, deficits: bool = False) -> dict[str, float]:
    """The adaptive controller's deterministic test flights, through its history window (and the
    position integral, where it trains with it): the waypoint experiment on the paper's vehicles
    (40 Hz; ``test_*``) and on the agile ones (100 Hz; ``agile_test_*``). ``allocation``: the
    :class:`~quadrl.policy.allocation.AllocationSettings` the run trains with, flown in the test
    flights where its estimates are an input of the actor (``deficits``), as in flight."""
    from quadrl.envs.gym_envs import make_vector_env
    from quadrl.policy.allocation import MotorAllocation
    from quadrl.policy.inputs import ActorInputs

    out = {}
    for prefix, vehicles in (("test", None), ("agile_test", "agile-waypoint")):
        env = make_vector_env("waypoint", n, mode="experiment", vehicles=vehicles, autoreset=False)
        motors = MotorAllocation(n, env.core.dt, allocation) if deficits else None
        inputs = ActorInputs(n, env.core.dt, history=history, integral=integral, allocation=motors)

        def act(obs, inputs=inputs, motors=motors):
            action = agent.act(inputs.rows(obs), deterministic=True)
            inputs.acted(action)
            return action if motors is None else motors.allocate(action, obs)

        out.update(_scores(_test_flights(env, act, n, seed, gamma), prefix))
    return out


def train(config: TrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
          stop_after_episodes: int | None = None, device: str | torch.device | None = None,
          threads: int | None = None) -> TrainState:
    """Train (or resume) a run into folder ``out``: ``checkpoint.ckpt``, ``metrics.csv``,
    ``policy.safetensors`` (the final actor). ``stop_after_episodes`` ends the call early (a
    checkpoint is written first), as an interruption would. ``device``: ``cpu`` or ``cuda``
    (None: cuda when a GPU is present, else cpu; a checkpoint resumes on either). ``threads``:
    torch threads of this run (None: every core, :func:`set_threads`)."""
    from quadrl.rl.sac import resolve_device

    device = resolve_device(device)  # a cuda without a GPU fails here, before any work
    set_threads(threads)
    out = Path(out)
    ckpt = out / CHECKPOINT
    if resume:
        if not ckpt.exists():
            older = " (checkpoint.pt there is from an older quadrl, which pickled it: it is not read)" if (out / "checkpoint.pt").exists() else ""
            raise ValueError(f"--resume: no checkpoint at {ckpt}{older}; start without --resume")
        state, saved_config = load_checkpoint(ckpt, device=device)
        if saved_config != config and not extends_budget(saved_config, config):
            raise ValueError(f"--resume: {ckpt} was made with a different configuration ({saved_config}); use the same options "
                             "(only a larger budget, --episodes or --env-steps of the same kind, may differ)")
    else:
        state = new_state(config, device)
    c = config.sac
    started = time.perf_counter() - state.wall_time_s
    by_steps = c.env_steps > 0
    bar = tqdm(total=c.env_steps if by_steps else c.episodes, initial=state.env_steps if by_steps else state.episodes,
               desc=f"train {config.controller} ({c.preset})", unit="step" if by_steps else "ep", unit_scale=by_steps,
               disable=not progress)
    next_test = (state.episodes // config.test_every + 1) * config.test_every
    next_ckpt = (state.episodes // config.checkpoint_every + 1) * config.checkpoint_every
    try:
        while not finished_training(state, c):
            if stop_after_episodes is not None and state.episodes >= stop_after_episodes:
                break
            steps_before = state.env_steps
            if hasattr(state.env, "set_progress"):  # the adaptive course's curriculum
                state.env.set_progress(state.env_steps / c.env_steps if c.env_steps else state.episodes / c.episodes)
            finished = collect_step(state, c)
            state.update_credit += (state.env_steps - steps_before) * c.gradient_steps_per_step
            due = int(state.update_credit)
            state.update_credit -= due
            for _ in range(finished * c.gradient_steps_per_episode + due):
                if state.buffer.size >= c.batch_size and state.env_steps >= c.initial_random_steps:
                    batch = state.buffer.sample(c.batch_size, state.rng)
                    if config.adaptive is not None and config.adaptive.mirror:
                        batch = mirror_half(batch, config.adaptive.history, state.rng, config.adaptive.allocation_input)
                    state.losses = state.agent.update(batch, actor=state.gradient_steps >= config.critic_warmup)
                    state.gradient_steps += 1
            if by_steps:
                bar.update(state.env_steps - steps_before)
            if finished:
                if not by_steps:
                    bar.update(finished)
                if state.recent_returns:
                    bar.set_postfix(ret=f"{np.mean(state.recent_returns[-20:]):.0f}", alpha=f"{state.agent.alpha:.3f}")
            if state.episodes >= next_test or finished_training(state, c):
                row = {"episode": state.episodes, "env_steps": state.env_steps, "gradient_steps": state.gradient_steps,
                       "train_return": float(np.mean(state.recent_returns[-20:])) if state.recent_returns else float("nan"),
                       "alpha": state.agent.alpha, "critic_loss": state.losses.get("critic_loss", float("nan")),
                       **({"auxiliary_loss": state.losses.get("auxiliary_loss", float("nan"))}
                          if state.agent.auxiliary is not None else {}),
                       # The share of the last minibatch's rows the teacher taught (after its filter).
                       **({"taught_share": state.losses.get("taught_share", float("nan"))}
                          if state.agent.teacher is not None else {}),
                       "elapsed_s": time.perf_counter() - started}
                if config.adaptive is not None:
                    row.update(score_adaptive(state.agent, config.adaptive.history, seed=10_000 + config.seed,
                                              integral=config.adaptive.integral, allocation=config.adaptive.allocation_settings(),
                                              deficits=config.adaptive.allocation_input))
                else:
                    row.update(score_policy(state.agent, config.controller, seed=10_000 + config.seed, velocity_gains=config.velocity_gains))
                state.metrics.append(row)
                log_tensorboard(out, row)
                bar.set_postfix(ret=f"{row['train_return']:.0f}", test_err=f"{row['test_error']:.3f}", ok=f"{row['test_success']:.0%}")
                next_test += config.test_every
            if state.episodes >= next_ckpt or finished_training(state, c):
                state.wall_time_s = time.perf_counter() - started
                save_checkpoint(ckpt, state, config)
                write_csv(out / "metrics.csv", state.metrics)
                next_ckpt += config.checkpoint_every
    finally:
        bar.close()
    state.wall_time_s = time.perf_counter() - started
    save_checkpoint(ckpt, state, config)
    write_csv(out / "metrics.csv", state.metrics)
    if finished_training(state, c):
        save_policy(out / POLICY, state.agent.actor, {
            "hidden": list(c.hidden), "controller": config.controller, "preset": c.preset, "seed": config.seed,
            "episodes": state.episodes, "wall_time_s": state.wall_time_s, "velocity_gains": velocity_gains_of(state.env),
            **({"history": config.adaptive.history, "adaptive": config.adaptive.to_dict()} if config.adaptive is not None else {}),
            # trained averaged, so flown averaged
            **({"symmetry": config.adaptive.symmetry} if config.adaptive is not None and config.adaptive.symmetry else {}),
            # trained with the allocation in its loop, so flown with it
            **({"motor_allocation": config.adaptive.allocation_settings().to_dict()}
               if config.adaptive is not None and config.adaptive.motor_allocation is not None else {}),
            # the actor reads the allocation's deficits, so the file cannot be flown without them
            **({"allocation_input": True} if config.adaptive is not None and config.adaptive.allocation_input else {}),
            **({"warm_start": state.warm_start} if state.warm_start is not None else {}),
            **({"teacher": state.teacher} if state.teacher is not None else {})})
    return state


def extends_budget(saved: TrainConfig, config: TrainConfig) -> bool:
    """Whether ``config`` is ``saved`` with a budget of the same kind that is no smaller: a
    resumed run (finished or not) then trains on to the new budget. The adaptive curriculum
    follows the share of the new budget."""
    s, c = saved.sac, config.sac
    same_kind = (s.env_steps > 0) == (c.env_steps > 0)
    larger = c.env_steps >= s.env_steps if c.env_steps > 0 else c.episodes >= s.episodes
    return same_kind and larger and replace(saved, sac=replace(s, episodes=c.episodes, env_steps=c.env_steps)) == config


def finished_training(state: TrainState, c: SACConfig) -> bool:
    """Whether the run has its budget: ``c.env_steps`` transitions where set, else ``c.episodes`` episodes."""
    return state.env_steps >= c.env_steps if c.env_steps > 0 else state.episodes >= c.episodes


_WRITERS: dict = {}


def log_tensorboard(out: Path, row: dict) -> None:
    """The test-point metrics as TensorBoard scalars (``tensorboard --logdir OUT``), where the
    ``tensorboard`` package is installed; the CSV is always written."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return
    writer = _WRITERS.get(out)
    if writer is None:
        writer = _WRITERS[out] = SummaryWriter(str(out / "tensorboard"))
    for key, value in row.items():
        if key != "episode":
            writer.add_scalar(key, value, row["episode"])
    writer.flush()


def collect_step(state: TrainState, c: SACConfig) -> int:
    """One step of every vehicle; stores the valid transitions; returns how many episodes ended."""
    if state.env_steps < c.initial_random_steps:
        action = state.rng.uniform(-1.0, 1.0, (c.num_envs, 4)).astype(np.float32)
    else:
        action = state.agent.act(state.obs)
    next_obs, reward, terminated, truncated, _ = state.env.step(action)
    # NEXT_STEP autoreset: a vehicle that ended last step was reset by this one; its
    # (final obs -> first obs) pair is not a transition.
    valid = ~state.restarting
    extra = {}
    if state.privileged is not None:
        next_privileged = state.env.privileged.copy()
        extra = {"privileged": state.privileged[valid], "next_privileged": next_privileged[valid],
                 "discount": discounts(c.gamma, state.env.periods)[valid]}
        state.privileged = next_privileged
    state.buffer.add(obs=state.obs[valid], action=action[valid], reward=reward[valid],
                     next_obs=next_obs[valid], terminated=terminated[valid].astype(np.float32), **extra)
    state.episode_return += np.where(valid, reward, 0.0)
    ended = (terminated | truncated) & valid
    state.recent_returns.extend(state.episode_return[ended].tolist())
    state.episode_return[ended] = 0.0
    state.restarting = terminated | truncated
    state.obs = next_obs
    state.env_steps += int(valid.sum())
    state.episodes += int(ended.sum())
    return int(ended.sum())


_REST = ("obs", "privileged", "restarting", "episode_return", "rng", "episodes", "env_steps", "gradient_steps", "update_credit", "wall_time_s",
         "metrics", "recent_returns", "losses")
"""The fields of :class:`TrainState` besides the learner, the buffer and the environment."""


def save_checkpoint(path: Path, state: TrainState, config: TrainConfig) -> None:
    """Atomically write the whole run state (the previous checkpoint stays intact until the new
    one is complete), as tensors and plain data behind a SHA-256."""
    agent = state.agent
    payload = {
        "config": asdict(config),
        "actor": agent.actor.state_dict(), "critics": agent.critics.state_dict(), "targets": agent.targets.state_dict(),
        "log_alpha": agent.log_alpha.detach().clone(),
        "actor_opt": agent.actor_opt.state_dict(), "critic_opt": agent.critic_opt.state_dict(), "alpha_opt": agent.alpha_opt.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state(agent.device) if agent.device.type == "cuda" else torch.zeros(0, dtype=torch.uint8),
        "buffer": {"size": state.buffer.size, "cursor": state.buffer.cursor,
                   "arrays": {k: torch.from_numpy(v[: state.buffer.size]) for k, v in state.buffer.arrays.items()}},
        "env": state_tree.capture(state.env),
        "rest": state_tree.capture({k: getattr(state, k) for k in _REST}),
        "warm_start": state_tree.capture(state.warm_start),
        **({"prior": agent.prior_actor.state_dict()} if agent.prior is not None else {}),
        **({"teacher": {"actor": agent.teacher.state_dict(), "hidden": list(agent.teacher_hidden),
                        "record": state_tree.capture(state.teacher)}} if agent.teacher is not None else {}),
        **({"auxiliary": {"head": agent.auxiliary.state_dict(), "opt": agent.auxiliary_opt.state_dict()}}
           if agent.auxiliary is not None else {}),
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_checked(path, CHECKPOINT_KIND, buf.getbuffer())


def config_from_dict(saved: dict) -> TrainConfig:
    """The :class:`TrainConfig` a checkpoint recorded (``asdict`` form), validated as any."""
    sac = dict(saved["sac"])
    sac["hidden"] = tuple(sac["hidden"])
    known = {f.name for f in fields(TrainConfig)}
    # A checkpoint from before survival_bonus_final existed trained without the fade: resume it so.
    adaptive = (AdaptiveConfig.from_dict({"survival_bonus_final": None, **saved["adaptive"]})
                if saved.get("adaptive") is not None else None)
    return TrainConfig(**{**{k: v for k, v in saved.items() if k in known}, "sac": SACConfig(**sac), "adaptive": adaptive})


def load_checkpoint(path: Path, device: str | torch.device | None = "cpu") -> tuple[TrainState, TrainConfig]:
    """The run state and configuration of a checkpoint, its learner on ``device``. ``ValueError``
    (one line naming the file and what to do) for a missing, truncated, damaged or foreign
    file (a checkpoint of the separate critics before :class:`~quadrl.rl.sac.TwinCritic` among
    them); nothing in it runs."""
    path = Path(path)
    remedy = "start the run again without --resume (or into another --out)"
    data = read_checked(path, CHECKPOINT_KIND, remedy)
    try:
        payload = torch.load(ViewReader(data), weights_only=True, map_location="cpu")
        config = config_from_dict(payload["config"])
    except Exception as e:  # the checksum matched, so this is a checkpoint of another quadrl version
        raise ValueError(f"{path} holds a checkpoint this quadrl cannot read ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); {remedy}") from None
    c = config.sac
    state = new_state(config, device, warm_start=False)  # the template the saved state is written into
    agent = state.agent
    try:
        agent.actor.load_state_dict(payload["actor"])
        agent.critics.load_state_dict(payload["critics"])
        agent.targets.load_state_dict(payload["targets"])
        with torch.no_grad():
            agent.log_alpha.copy_(payload["log_alpha"])
        agent.actor_opt.load_state_dict(payload["actor_opt"])
        agent.critic_opt.load_state_dict(payload["critic_opt"])
        agent.alpha_opt.load_state_dict(payload["alpha_opt"])
        if "prior" in payload:
            agent.set_prior(payload["prior"])
        if "teacher" in payload:
            set_teacher(agent, config, payload["teacher"]["actor"], payload["teacher"]["hidden"])
            state.teacher = state_tree.restore(None, payload["teacher"]["record"])
        if agent.auxiliary is not None:
            agent.auxiliary.load_state_dict(payload["auxiliary"]["head"])
            agent.auxiliary_opt.load_state_dict(payload["auxiliary"]["opt"])
        torch.set_rng_state(payload["torch_rng"])
        cuda_rng = payload.get("cuda_rng")
        if agent.device.type == "cuda" and cuda_rng is not None and cuda_rng.numel():
            torch.cuda.set_rng_state(cuda_rng, agent.device)
        saved = payload["buffer"]
        for k, v in saved["arrays"].items():
            state.buffer.arrays[k][: saved["size"]] = v.numpy()
        state.buffer.size, state.buffer.cursor = int(saved["size"]), int(saved["cursor"])
        state.env = state_tree.restore(state.env, payload["env"])
        rest = state_tree.restore({k: getattr(state, k) for k in _REST}, payload["rest"])
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise ValueError(f"{path} does not fit this quadrl's {c.preset!r} run ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); {remedy}") from None
    for k in _REST:
        setattr(state, k, rest[k])
    # A checkpoint of before warm starts has none; one of a random start holds None.
    state.warm_start = state_tree.restore(None, payload["warm_start"]) if "warm_start" in payload else None
    return state, config
