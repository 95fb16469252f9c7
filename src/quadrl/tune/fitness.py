"""The two fitness functions of the paper's PID tuning [paper 4.1.1, SPEC 6], each scoring a
whole population on the same fixed vehicles in one batched simulation.

Row ``c * V + v`` of the batch is candidate ``c`` flying vehicle ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium.vector import AutoresetMode

from quadrl.controllers.base import Targets
from quadrl.controllers.gains import GAIN_NAMES, TRAJECTORY_NAMES, PIDGains
from quadrl.controllers.pose_pid import PosePID, VelocityPID
from quadrl.envs.core import CRASH_REWARD, CoreConfig
from quadrl.envs.flight import FlightStep, fly_once
from quadrl.envs.gym_envs import QuadrotorVectorEnv
from quadrl.envs.observation import BODY_RATES, PHI, THETA, Measurement
from quadrl.envs.tasks import WaypointTask, spawn_attitude
from quadrl.sim.motors import normalized_to_rpm
from quadrl.sim.simulator import Simulator
from quadrl.sim.state import VEL, euler_rates
from quadrl.sim.vehicle import Vehicles, sample_vehicles

CONTROL_HZ = 40.0  # [paper 4.1.2] experiments and tuning run at 40 Hz
POSE_STEPS = 500  # [SPEC 6] 12.5 s
CRASH_SCORE = -CRASH_REWARD  # [paper 4.1.1] a crash scores 80
EVALUATION_SET_SEED = 20210529
"""Seed of the 100 evaluation vehicles and their starts [chosen], drawn once and reused for
every candidate of every iteration."""

PULSE_S = 5.0  # [paper 4.1.1] each velocity setpoint pulse lasts 5 s
SOFT_CLIP = 200.0  # [paper Eq. cmaes_softclip]


@dataclass(frozen=True)
class EvaluationSet:
    """The fixed vehicles and starts every candidate is scored on."""

    vehicles: Vehicles
    start_position: np.ndarray  # (V, 3)
    start_euler: np.ndarray  # (V, 3)

    def __len__(self) -> int:
        return len(self.vehicles)


def evaluation_set(n_vehicles: int = 100, seed: int = EVALUATION_SET_SEED) -> EvaluationSet:
    """``n_vehicles`` training-set vehicles; starts 1 m from the origin in a random direction,
    attitude as in the tasks [SPEC 6]."""
    rng = np.random.default_rng(seed)
    vehicles = sample_vehicles("training", n_vehicles, rng)
    direction = rng.normal(size=(n_vehicles, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    euler = spawn_attitude(rng.random((n_vehicles, 3)))
    return EvaluationSet(vehicles, direction * 1.0, euler)


def population_gains(controller: str, values: np.ndarray, n_vehicles: int) -> PIDGains:
    """Gains of ``C`` candidates (rows of ``values``, the search-vector order) repeated for each
    of ``n_vehicles`` vehicles: per-row arrays of length ``C * n_vehicles``."""
    values = np.atleast_2d(values)
    per_row = np.repeat(values, n_vehicles, axis=0)
    gains = {name: per_row[:, k] for k, name in enumerate(GAIN_NAMES)}
    trajectory = {name: per_row[:, len(GAIN_NAMES) + k] for k, name in enumerate(TRAJECTORY_NAMES)} if controller == "pose-pid" else {}
    return PIDGains(controller, gains, trajectory)


_ENVS: dict[int, QuadrotorVectorEnv] = {}


def _pose_env(n: int) -> QuadrotorVectorEnv:
    """A waypoint-task environment for ``n`` vehicles, built once per size and reused: every reset
    fixes the vehicles and starts, so nothing carries over between candidates."""
    if n not in _ENVS:
        env = QuadrotorVectorEnv(WaypointTask(POSE_STEPS), CoreConfig(CONTROL_HZ, "training", False), n,
                                 AutoresetMode.DISABLED)
        for i in range(n):
            env.core.seed(i, i)
        _ENVS.clear()
        _ENVS[n] = env
    return _ENVS[n]


def pose_scores(values: np.ndarray, eval_set: EvaluationSet) -> np.ndarray:
    """Per candidate and vehicle ``(C, V)``: mean over 500 steps of ``|e_pos| + 0.1 |(phi,
    theta)| + 0.5 |e_psi|`` flying to the origin, or 80 if the vehicle leaves the box or tilts
    past 90 degrees [SPEC 6]."""
    values = np.atleast_2d(values)
    c, v = values.shape[0], len(eval_set)
    n = c * v
    env = _pose_env(n)
    tiled = Vehicles.concatenate([eval_set.vehicles] * c)
    options = {"vehicle": {k: getattr(tiled, k) for k in ("d", "r", "L", "m")},
               "position": np.tile(eval_set.start_position, (c, 1)), "euler": np.tile(eval_set.start_euler, (c, 1))}
    controller = PosePID(population_gains("pose-pid", values, v))
    controller.reset(n, env.core.dt)
    zeros3, zeros = np.zeros((n, 3)), np.zeros(n)
    targets = Targets(zeros3, zeros, np.ones(n, dtype=bool))
    no_change = Targets(zeros3, zeros, np.zeros(n, dtype=bool))
    total = np.zeros(n)
    crashed = np.zeros(n, dtype=bool)
    first = [True]

    def act(obs: np.ndarray, info: dict) -> np.ndarray:
        action = controller.act(obs, targets if first[0] else no_change)
        first[0] = False
        return action

    def score(flight: FlightStep) -> None:
        # A crash scores CRASH_SCORE whatever came before; every flight lasts the 500 steps.
        crashed[flight.terminated & flight.flying] = True
        total[flight.flying & ~crashed] -= flight.reward[flight.flying & ~crashed]

    fly_once(env, act, options=options, on_step=score)
    scores = np.where(crashed, CRASH_SCORE, total / POSE_STEPS)
    return scores.reshape(c, v)


def velocity_schedule(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Setpoints per step: 5 s pulses of v_x, v_y, v_z = 1 m/s and yaw rate 1 rad/s, one at a
    time, then the same four at -1 (40 s) [paper 4.1.1]. Returns ``(velocity (T, 3),
    yaw_rate (T,))``."""
    per_pulse = int(round(PULSE_S / dt))
    sp = np.zeros((8 * per_pulse, 4))
    for k in range(8):
        sp[k * per_pulse : (k + 1) * per_pulse, k % 4] = 1.0 if k < 4 else -1.0
    return sp[:, :3], sp[:, 3]


def soft_clip(e: np.ndarray) -> np.ndarray:
    """``e`` up to 200, then ``200 + sqrt(e - 200)`` [paper Eq. cmaes_softclip]."""
    e = np.asarray(e, dtype=np.float64)
    return np.where(e <= SOFT_CLIP, e, SOFT_CLIP + np.sqrt(np.maximum(e - SOFT_CLIP, 0.0)))


def velocity_errors(values: np.ndarray, eval_set: EvaluationSet) -> np.ndarray:
    """Per candidate and vehicle ``(C, V)``: time integral (s-weighted sum) of
    ``|v_x - sp| + |v_y - sp| + |v_z - sp| + |psi_dot - sp|`` over the pulse schedule, from
    hover at the origin, before the soft clip. No box: the pulses carry the vehicle 5 m."""
    values = np.atleast_2d(values)
    c, v = values.shape[0], len(eval_set)
    n = c * v
    sim = Simulator(Vehicles.concatenate([eval_set.vehicles] * c), 1.0 / CONTROL_HZ)
    sim.reset(position=np.zeros((n, 3)))
    dt = sim.control_dt
    measurement = Measurement(n)
    zeros3, zeros = np.zeros((n, 3)), np.zeros(n)
    targets = Targets(zeros3, zeros, np.zeros(n, dtype=bool))
    controller = VelocityPID(population_gains("velocity-pid", values, v))
    controller.reset(n, dt)
    velocity_sp, yaw_rate_sp = velocity_schedule(dt)
    error = np.zeros(n)
    diverged = np.zeros(n, dtype=bool)
    measurement.update(sim.state, zeros3, zeros)
    for k in range(velocity_sp.shape[0]):
        obs = measurement.obs
        bad = ~np.isfinite(obs).all(axis=1)
        if bad.any():  # a candidate that blew a vehicle's state up scores inf; the rest fly on
            diverged |= bad
            obs = np.where(bad[:, None], 0.0, obs)
        action = controller.track(obs, np.broadcast_to(velocity_sp[k], (n, 3)), np.full(n, yaw_rate_sp[k]), targets)
        state = sim.step(normalized_to_rpm(action))
        measurement.update(state, zeros3, zeros)
        obs = measurement.obs
        yaw_rate = euler_rates(obs[:, PHI], obs[:, THETA], obs[:, BODY_RATES], min_cos_pitch=1e-6)[:, 2]
        error += dt * (np.abs(state[:, VEL] - velocity_sp[k]).sum(axis=1) + np.abs(yaw_rate - yaw_rate_sp[k]))
    error = np.where(np.isfinite(error) & ~diverged, error, np.inf)
    return error.reshape(c, v)


def pose_fitness(values: np.ndarray, eval_set: EvaluationSet) -> np.ndarray:
    """Fitness of each candidate: mean pose score over the vehicles (minimized)."""
    return pose_scores(values, eval_set).mean(axis=1)


def velocity_fitness(values: np.ndarray, eval_set: EvaluationSet) -> np.ndarray:
    """Fitness of each candidate: mean soft-clipped velocity error over the vehicles (minimized)."""
    return soft_clip(velocity_errors(values, eval_set)).mean(axis=1)
