"""The batch-first core every quadrl environment shares: ``N`` vehicles, one simulator call per
step, SPEC.md section 4's bounds, reward and disturbances. A task (:mod:`quadrl.envs.tasks`)
adds only its spawn, its targets and its own end conditions.

The single-vehicle Gymnasium environment is this core with ``N = 1``, and the vector
environment is the same core with autoreset on top, so the two fly identical trajectories for
the same seeds: each vehicle ``i`` has its own generators, seeded from its own seed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from quadrl._checks import check_finite, check_shape
from quadrl.envs.observation import OBS_SIZE, Measurement
from quadrl.sim.motors import MotorDelay, normalized_to_rpm
from quadrl.sim.sensors import SensorNoise
from quadrl.sim.simulator import Simulator
from quadrl.sim.vehicle import ParameterDistribution, Vehicles, fixed_vehicle, get_distribution

BOX_HALF_WIDTH_M = 2.0
"""Flight volume: |x|, |y|, |z| <= 2 m around the origin [chosen, SPEC 4]."""

CRASH_REWARD = -80.0
"""Reward of a terminating (failing) step [paper Eq. reward]."""

REWARD_WEIGHTS = (1.0, 0.1, 0.5)
"""Weights of |e_pos|, |(phi, theta)| and |e_psi| in the step penalty [paper Eq. reward]."""

ROLL_PITCH_SPAWN_RAD = 0.064 * np.pi
"""Start roll and pitch are U[-0.064 pi, 0.064 pi] [paper 4.1.1]."""

YAW_SPAWN_RAD = 0.3 * np.pi
"""Start yaw is U[-0.3 pi, 0.3 pi] [paper 4.1.1]."""

NOISE_BLOCK_STEPS = 64
"""Each vehicle's sensor noise is drawn 64 steps at a time from its own generator [chosen: one
generator call per vehicle per 64 steps instead of every step; the stream is the same for the
single and the vector environment, so their equality holds with disturbances on]."""

NOISE_STREAM = 0x6E6F697365
"""Second entry of the seed sequence of each vehicle's sensor-noise generator [chosen]: noise
draws never shift the episode generator, so a flight's vehicle and start do not depend on
whether disturbances are on."""


class Failure(enum.IntEnum):
    """Why an episode failed. ``NONE`` while flying and on success."""

    NONE = 0
    OUT_OF_BOUNDS = 1
    TILT = 2
    TIMEOUT = 3

    @property
    def label(self) -> str | None:
        return None if self is Failure.NONE else self.name.lower()


class Task(Protocol):
    """What a task adds to the core (see :mod:`quadrl.envs.tasks`)."""

    name: str

    def allocate(self, n: int) -> None:
        """Make room for the per-vehicle state of ``n`` vehicles."""

    spawn_draws: int
    """How many uniform numbers :meth:`spawn` needs per vehicle."""

    def spawn(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start positions ``(N, 3)`` and Euler angles ``(N, 3)`` from uniforms ``(N, spawn_draws)``."""

    def on_reset(self, core: "QuadrotorCore", index: np.ndarray) -> None:
        """Set the targets (and any task state) of the vehicles at ``index``."""

    time_up_is_failure: bool
    """Whether running out of time fails the episode (payload course) or ends it as planned
    (the waypoint task's time limit)."""

    def after_step(self, core: "QuadrotorCore", crashed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task end conditions after a step: ``(succeeded, time_up)`` masks. May change targets
        and vehicle parameters; the core re-measures afterwards."""

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """What the controller sees of the true observation (in place allowed)."""

    def info(self, core: "QuadrotorCore") -> dict[str, np.ndarray]:
        """Per-vehicle task information arrays for ``info``."""


@dataclass(frozen=True)
class CoreConfig:
    """Settings of an environment's core."""

    control_hz: float
    """Control rate (Hz): 20 in training, 40 in experiments [paper 4.1.2]."""
    vehicles: str
    """Name of the vehicle parameter set to draw from (SPEC 2)."""
    disturbances: bool
    """Sensor noise and motor delay [paper 4.2]; never in training."""

    def __post_init__(self):
        if not (np.isfinite(self.control_hz) and 1.0 <= self.control_hz <= 1000.0):
            raise ValueError(f"control_hz = {self.control_hz!r} must be in [1, 1000] Hz")
        get_distribution(self.vehicles)
        if not isinstance(self.disturbances, (bool, np.bool_)):
            raise ValueError(f"disturbances = {self.disturbances!r} must be True or False")


RESET_OPTION_KEYS = ("vehicle", "position", "euler")


class QuadrotorCore:
    """``N`` vehicles flying one task. Arrays are per vehicle, shape ``(N, ...)``."""

    def __init__(self, task: Task, n: int, config: CoreConfig):
        if n < 1:
            raise ValueError(f"number of vehicles = {n!r} must be >= 1")
        self.task = task
        self.config = config
        self.n = n
        task.allocate(n)
        self.distribution: ParameterDistribution = get_distribution(config.vehicles)
        template = fixed_vehicle()
        self.vehicles = Vehicles(*(np.repeat(getattr(template, k), n) for k in ("d", "r", "L", "m")))
        self.sim = Simulator(self.vehicles, 1.0 / config.control_hz)
        self.motor_delay = MotorDelay(n) if config.disturbances else None
        self.sensor_noise = SensorNoise() if config.disturbances else None
        self.target_position = np.zeros((n, 3))
        self.target_yaw = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        """Control steps since each vehicle's episode began."""
        self.measurement = Measurement(n)
        self.failure = np.zeros(n, dtype=np.int8)
        self.episode_rngs: list[np.random.Generator | None] = [None] * n
        self.noise_rngs: list[np.random.Generator | None] = [None] * n
        if self.sensor_noise is not None:
            self._noise = np.zeros((n, NOISE_BLOCK_STEPS, OBS_SIZE))
            self._noise_used = np.full(n, NOISE_BLOCK_STEPS)

    @property
    def dt(self) -> float:
        return self.sim.control_dt

    def seed(self, i: int, seed: int | None) -> int:
        """(Re)seed vehicle ``i``'s episode and noise generators; returns the seed used."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**63))
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed = {seed!r} must be a non-negative integer or None")
        self.episode_rngs[i] = np.random.default_rng(int(seed))
        self.noise_rngs[i] = np.random.default_rng([int(seed), NOISE_STREAM])
        if self.sensor_noise is not None:
            self._noise_used[i] = NOISE_BLOCK_STEPS  # the next observation draws a fresh block
        return int(seed)

    # ----------------------------------------------------------------------------- reset
    def reset(self, index: np.ndarray, options: dict | None = None) -> None:
        """Start new episodes for the vehicles at ``index``: draw each one's vehicle and start
        from its own generator, unless ``options`` fixes them (see :func:`parse_reset_options`)."""
        index = np.atleast_1d(np.asarray(index, dtype=np.int64))
        fixed = parse_reset_options(options, len(index))
        # One draw per vehicle from its own generator: 4 vehicle fractions, then the spawn's.
        u = np.empty((len(index), 4 + self.task.spawn_draws))
        for k, i in enumerate(index):
            if self.episode_rngs[i] is None:
                self.seed(int(i), None)
            u[k] = self.episode_rngs[i].random(u.shape[1])
        position, euler = self.task.spawn(u[:, 4:])
        d, r, L, m = self.distribution.parameters_from_fractions(u[:, :4], **fixed.get("vehicle", {}))
        if "position" in fixed:
            position = fixed["position"]
        if "euler" in fixed:
            euler = fixed["euler"]
        self.vehicles.update(index, d=d, r=r, L=L, m=m)
        self.sim.reset(index, position=position, euler=euler)
        self.steps[index] = 0
        self.failure[index] = Failure.NONE
        if self.motor_delay is not None:
            self.motor_delay.reset(index, self.vehicles.hover_rpm[index, None])
        self.task.on_reset(self, index)
        self.measurement.update(self.sim.state, self.target_position, self.target_yaw, index)

    # ----------------------------------------------------------------------------- step
    def rpm_from_action(self, action: np.ndarray) -> np.ndarray:
        """Normalized motor actions ``(N, 4)`` -> rotor speed commands, after the motor delay
        when disturbances are on. Out-of-range actions are clipped (saturation)."""
        rpm = normalized_to_rpm(action)
        return self.motor_delay(rpm) if self.motor_delay is not None else rpm

    def step(self, action) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step of every vehicle. Returns ``(reward, terminated, truncated)``."""
        action = np.asarray(action, dtype=np.float64)
        check_shape("action", action, (self.n, 4))
        check_finite("action", action)
        self.sim.step(self.rpm_from_action(action))
        self.steps += 1
        m = self.measurement
        m.update(self.sim.state, self.target_position, self.target_yaw)

        out_of_bounds = m.max_abs_position > BOX_HALF_WIDTH_M
        tilted = m.tilt_cos < 0.0
        crashed = out_of_bounds | tilted
        w_pos, w_tilt, w_yaw = REWARD_WEIGHTS
        reward = -(w_pos * m.error_norm + w_tilt * m.tilt_norm + w_yaw * m.yaw_error_abs)
        reward[crashed] = CRASH_REWARD

        targets_before = self.target_position.copy()
        succeeded, time_up = self.task.after_step(self, crashed)
        self.failure[:] = Failure.NONE
        if self.task.time_up_is_failure:
            self.failure[time_up & ~crashed & ~succeeded] = Failure.TIMEOUT
        self.failure[tilted] = Failure.TILT
        self.failure[out_of_bounds] = Failure.OUT_OF_BOUNDS
        terminated = crashed | succeeded
        truncated = time_up & ~terminated
        if not np.array_equal(targets_before, self.target_position):
            m.update(self.sim.state, self.target_position, self.target_yaw)
        return reward, terminated, truncated

    # ----------------------------------------------------------------------------- observe
    def observe(self) -> np.ndarray:
        """The ``(N, 12)`` float32 observation the controllers see: the task's view of the true
        observation, plus sensor noise when disturbances are on."""
        obs = self.task.observe(self.measurement.obs.copy())
        if self.sensor_noise is not None:
            for i in np.flatnonzero(self._noise_used >= NOISE_BLOCK_STEPS):
                if self.noise_rngs[i] is None:
                    self.seed(int(i), None)
                self._noise[i] = self.sensor_noise.sample((NOISE_BLOCK_STEPS, OBS_SIZE), self.noise_rngs[i])
                self._noise_used[i] = 0
            obs += self._noise[np.arange(self.n), self._noise_used]
            self._noise_used += 1
        return obs.astype(np.float32)

    def info(self) -> dict[str, np.ndarray]:
        """Per-vehicle arrays: the failure reason code, the vehicle parameters, the true
        position and the task's own fields."""
        info = {
            "failure": self.failure.copy(),
            "time": self.steps * self.dt,
            "mass": self.vehicles.m.copy(),
            "target": self.target_position.copy(),
        }
        info.update(self.task.info(self))
        return info


def parse_reset_options(options: dict | None, n: int) -> dict:
    """Validate ``reset(options=...)``: ``{"vehicle": {"d", "r", "L", "m"}, "position": [x, y, z],
    "euler": [roll, pitch, yaw]}``, each key optional, each value either one setting for all
    ``n`` vehicles or one per vehicle (``(n,)`` parameters, ``(n, 3)`` vectors)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict with keys {RESET_OPTION_KEYS}, got {type(options).__name__}")
    unknown = set(options) - set(RESET_OPTION_KEYS)
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {', '.join(RESET_OPTION_KEYS)}")
    parsed: dict = {}
    if options.get("vehicle") is not None:
        vehicle = options["vehicle"]
        if not isinstance(vehicle, dict):
            raise ValueError(f"options['vehicle'] must be a dict with keys d, r, L, m, got {type(vehicle).__name__}")
        unknown = set(vehicle) - {"d", "r", "L", "m"}
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)} in options['vehicle']; allowed: d, r, L, m")
        parsed["vehicle"] = {}
        for key, value in vehicle.items():
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape not in ((), (n,)):
                raise ValueError(f"options['vehicle'][{key!r}] must be a number or have shape ({n},), got shape {arr.shape}")
            parsed["vehicle"][key] = np.broadcast_to(arr, (n,))
    for key in ("position", "euler"):
        if options.get(key) is None:
            continue
        arr = np.asarray(options[key], dtype=np.float64)
        if arr.shape not in ((3,), (n, 3)):
            raise ValueError(f"options[{key!r}] must have shape (3,) or ({n}, 3), got shape {arr.shape}")
        check_finite(f"options[{key!r}]", arr)
        parsed[key] = np.broadcast_to(arr, (n, 3)).copy()
    if "position" in parsed:
        bad = np.abs(parsed["position"]) >= BOX_HALF_WIDTH_M
        if bad.any():
            v = parsed["position"][np.argwhere(bad)[0][0]]
            raise ValueError(f"options['position'] = {v.tolist()} is outside the flight volume: each coordinate must be in (-{BOX_HALF_WIDTH_M}, {BOX_HALF_WIDTH_M}) m")
    if "euler" in parsed:
        e = parsed["euler"]
        bad = (np.abs(e[:, :2]) >= np.pi / 2).any(axis=1) | (np.abs(e[:, 2]) > np.pi)
        tilt_cos = np.cos(e[:, 0]) * np.cos(e[:, 1])
        bad |= tilt_cos <= 0.0
        if bad.any():
            v = e[np.flatnonzero(bad)[0]]
            raise ValueError(f"options['euler'] = {v.tolist()} is out of range: roll and pitch must be in (-pi/2, pi/2) rad and yaw in [-pi, pi]")
    return parsed


__all__ = ["BOX_HALF_WIDTH_M", "CRASH_REWARD", "CoreConfig", "Failure", "OBS_SIZE", "QuadrotorCore", "Task"]
