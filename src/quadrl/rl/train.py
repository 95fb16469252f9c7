"""The training loop: collect from a vectorized waypoint environment, update after each finished
episode, test deterministically now and then, checkpoint atomically, resume exactly.

A checkpoint holds everything the run depends on (networks, optimizers, temperature, replay
buffer, the environment with its per-vehicle generators, torch's and NumPy's random states,
counters and the metrics so far), so a run killed at any point and resumed from its last
checkpoint continues as if it had never stopped (tested).
"""

from __future__ import annotations

import io
import pickle
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from quadrl.envs.gym_envs import WaypointVectorEnv
from quadrl.io import atomic_write_bytes, write_csv
from quadrl.rl.sac import SAC, ReplayBuffer, SACConfig

CONTROLLERS = ("fully-learned", "fixed", "cascade")
TEST_VEHICLES = 16
"""Deterministic test flights per test point [chosen]: waypoint experiment (40 Hz, 12.5 s)."""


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

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r} must be one of {CONTROLLERS}")
        for name in ("test_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be >= 1")
        if self.velocity_gains is not None and self.controller != "cascade":
            raise ValueError(f"velocity_gains (--velocity-gains) is for the cascade only, not controller = {self.controller!r}")


def velocity_gains_of(config: TrainConfig) -> dict | None:
    """The velocity PID gains a cascade run trains with, as a gains-file dict (None otherwise)."""
    if config.controller != "cascade":
        return None
    from quadrl.controllers.pose_pid import VelocityPID

    return VelocityPID(config.velocity_gains).gains.to_dict()


def make_env(controller: str, num_envs: int, mode: str = "train", vehicles: str | None = None,
             velocity_gains: str | None = None):
    """The training (or test) environment of a controller."""
    vehicle_set = vehicles or ("fixed" if controller == "fixed" else None)
    env = WaypointVectorEnv(num_envs, mode=mode, vehicles=vehicle_set)
    if controller == "cascade":
        from quadrl.controllers.velocity_commands import VelocityCommandVectorEnv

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
    episodes: int = 0
    env_steps: int = 0
    gradient_steps: int = 0
    wall_time_s: float = 0.0
    metrics: list[dict] = field(default_factory=list)
    recent_returns: list[float] = field(default_factory=list)
    losses: dict = field(default_factory=dict)


def new_state(config: TrainConfig) -> TrainState:
    c = config.sac
    env = make_env(config.controller, c.num_envs, velocity_gains=config.velocity_gains)
    obs, _ = env.reset(seed=config.seed)
    return TrainState(
        agent=SAC(c, seed=config.seed),
        buffer=ReplayBuffer(c.buffer_size, 12, 4),
        env=env,
        obs=obs,
        restarting=np.zeros(c.num_envs, dtype=bool),
        episode_return=np.zeros(c.num_envs),
        rng=np.random.default_rng([config.seed, 1]),
    )


def score_policy(agent: SAC, controller: str, seed: int, n: int = TEST_VEHICLES, gamma: float = 0.99,
                 velocity_gains: str | None = None) -> dict[str, float]:
    """Deterministic flights of the waypoint experiment: success rate, mean return, mean
    discounted return (what SAC maximizes) and mean final position error (m) of the survivors."""
    env = make_env(controller, n, mode="experiment", velocity_gains=velocity_gains)
    obs, _ = env.reset(seed=seed)
    done = np.zeros(n, bool)
    ret = np.zeros(n)
    discounted = np.zeros(n)
    discount = 1.0
    success = np.zeros(n, bool)
    final_error = np.full(n, np.nan)
    while not done.all():
        obs, reward, term, trunc, info = env.step(agent.act(obs, deterministic=True))
        ret += np.where(done, 0.0, reward)
        discounted += np.where(done, 0.0, discount * reward)
        discount *= gamma
        ended = (term | trunc) & ~done
        success[ended] = info["is_success"][ended]
        final_error[ended] = np.linalg.norm(obs[ended, :3], axis=1)
        done |= ended
    ok = final_error[success]
    return {"test_success": float(success.mean()), "test_return": float(ret.mean()),
            "test_discounted_return": float(discounted.mean()), "test_error": float(ok.mean()) if ok.size else float("nan")}


def train(config: TrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
          stop_after_episodes: int | None = None) -> TrainState:
    """Train (or resume) a run into folder ``out``: ``checkpoint.pt``, ``metrics.csv``,
    ``policy.pt`` (the final actor). ``stop_after_episodes`` ends the call early (a checkpoint
    is written first), as an interruption would."""
    out = Path(out)
    ckpt = out / "checkpoint.pt"
    if resume:
        if not ckpt.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt}; start without --resume")
        state, saved_config = load_checkpoint(ckpt)
        if saved_config != config:
            raise ValueError(f"--resume: {ckpt} was made with a different configuration ({saved_config}); use the same options")
    else:
        state = new_state(config)
    c = config.sac
    started = time.perf_counter() - state.wall_time_s
    bar = tqdm(total=c.episodes, initial=state.episodes, desc=f"train {config.controller} ({c.preset})", unit="ep", disable=not progress)
    next_test = (state.episodes // config.test_every + 1) * config.test_every
    next_ckpt = (state.episodes // config.checkpoint_every + 1) * config.checkpoint_every
    try:
        while state.episodes < c.episodes:
            if stop_after_episodes is not None and state.episodes >= stop_after_episodes:
                break
            finished = collect_step(state, c)
            for _ in range(finished * c.gradient_steps_per_episode):
                if state.buffer.size >= c.batch_size and state.env_steps >= c.initial_random_steps:
                    state.losses = state.agent.update(state.buffer.sample(c.batch_size, state.rng))
                    state.gradient_steps += 1
            if finished:
                bar.update(finished)
                if state.recent_returns:
                    bar.set_postfix(ret=f"{np.mean(state.recent_returns[-20:]):.0f}", alpha=f"{state.agent.alpha:.3f}")
            if state.episodes >= next_test or state.episodes >= c.episodes:
                row = {"episode": state.episodes, "env_steps": state.env_steps, "gradient_steps": state.gradient_steps,
                       "train_return": float(np.mean(state.recent_returns[-20:])) if state.recent_returns else float("nan"),
                       "alpha": state.agent.alpha, "critic_loss": state.losses.get("critic_loss", float("nan")),
                       "elapsed_s": time.perf_counter() - started}
                row.update(score_policy(state.agent, config.controller, seed=10_000 + config.seed, velocity_gains=config.velocity_gains))
                state.metrics.append(row)
                log_tensorboard(out, row)
                bar.set_postfix(ret=f"{row['train_return']:.0f}", test_err=f"{row['test_error']:.3f}", ok=f"{row['test_success']:.0%}")
                next_test += config.test_every
            if state.episodes >= next_ckpt or state.episodes >= c.episodes:
                state.wall_time_s = time.perf_counter() - started
                save_checkpoint(ckpt, state, config)
                write_csv(out / "metrics.csv", state.metrics)
                next_ckpt += config.checkpoint_every
    finally:
        bar.close()
    state.wall_time_s = time.perf_counter() - started
    save_checkpoint(ckpt, state, config)
    write_csv(out / "metrics.csv", state.metrics)
    if state.episodes >= c.episodes:
        buf = io.BytesIO()
        torch.save({"actor": state.agent.actor.state_dict(), "hidden": list(c.hidden), "controller": config.controller,
                    "preset": c.preset, "seed": config.seed, "episodes": state.episodes, "wall_time_s": state.wall_time_s,
                    "velocity_gains": velocity_gains_of(config)}, buf)
        atomic_write_bytes(out / "policy.pt", buf.getvalue())
    return state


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
    state.buffer.add(obs=state.obs[valid], action=action[valid], reward=reward[valid],
                     next_obs=next_obs[valid], terminated=terminated[valid].astype(np.float32))
    state.episode_return += np.where(valid, reward, 0.0)
    ended = (terminated | truncated) & valid
    state.recent_returns.extend(state.episode_return[ended].tolist())
    state.episode_return[ended] = 0.0
    state.restarting = terminated | truncated
    state.obs = next_obs
    state.env_steps += int(valid.sum())
    state.episodes += int(ended.sum())
    return int(ended.sum())


def save_checkpoint(path: Path, state: TrainState, config: TrainConfig) -> None:
    """Atomically write the whole run state (the previous checkpoint stays intact until the new
    one is complete)."""
    agent = state.agent
    payload = {
        "config": config,
        "actor": agent.actor.state_dict(), "critics": agent.critics.state_dict(), "targets": agent.targets.state_dict(),
        "log_alpha": agent.log_alpha.detach().clone(),
        "actor_opt": agent.actor_opt.state_dict(), "critic_opt": agent.critic_opt.state_dict(), "alpha_opt": agent.alpha_opt.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "buffer": {"size": state.buffer.size, "cursor": state.buffer.cursor,
                   "arrays": {k: v[: state.buffer.size] for k, v in state.buffer.arrays.items()}},
        "env": pickle.dumps(state.env),
        "rest": {k: getattr(state, k) for k in ("obs", "restarting", "episode_return", "rng", "episodes", "env_steps",
                                                 "gradient_steps", "wall_time_s", "metrics", "recent_returns", "losses")},
    }
    buf = io.BytesIO()
    torch.save(payload, buf, pickle_protocol=4)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> tuple[TrainState, TrainConfig]:
    payload = torch.load(path, weights_only=False)
    config: TrainConfig = payload["config"]
    c = config.sac
    agent = SAC(c, seed=config.seed)
    agent.actor.load_state_dict(payload["actor"])
    agent.critics.load_state_dict(payload["critics"])
    agent.targets.load_state_dict(payload["targets"])
    with torch.no_grad():
        agent.log_alpha.copy_(payload["log_alpha"])
    agent.actor_opt.load_state_dict(payload["actor_opt"])
    agent.critic_opt.load_state_dict(payload["critic_opt"])
    agent.alpha_opt.load_state_dict(payload["alpha_opt"])
    torch.set_rng_state(payload["torch_rng"])
    saved = payload["buffer"]
    buffer = ReplayBuffer(c.buffer_size, 12, 4)
    for k, v in saved["arrays"].items():
        buffer.arrays[k][: saved["size"]] = v
    buffer.size, buffer.cursor = saved["size"], saved["cursor"]
    state = TrainState(agent=agent, buffer=buffer, env=pickle.loads(payload["env"]), **payload["rest"])
    return state, config
