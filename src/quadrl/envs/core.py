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
from typing import Any, Protocol

import numpy as np

from quadrl._checks import check_shape
from quadrl.envs.effects import EFFECTS, Effect, parse_disturbances
from quadrl.envs.observation import OBS_SIZE, Measurement
from quadrl.sim.motors import normalized_to_rpm
from quadrl.sim.simulator import Simulator
from quadrl.sim.vehicle import (
    DISTRIBUTIONS,
    GRAVITY,
    ParameterDistribution,
    Vehicles,
    fixed_vehicle,
    get_distribution,
    hover_motors,
    outside_envelope,
)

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

class Failure(enum.IntEnum):
    """Why an episode failed. ``NONE`` while flying and on success."""

    NONE = 0
    OUT_OF_BOUNDS = 1
    TILT = 2
    TIMEOUT = 3
    NON_FINITE = 4
    """The state or the observation stopped being finite (a vehicle outside what the model can
    integrate): always a failure, never a success."""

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

    def succeeded(self, core: "QuadrotorCore", terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        """The task's success rule for the vehicles whose episode ended at this step."""

    def loaded_mass(self, core: "QuadrotorCore") -> np.ndarray:
        """The heaviest each vehicle will be in its episode (kg): what it must be able to hover."""


CONTROL_HZ_RANGE = (1.0, 1000.0)
"""Control rates an environment accepts (Hz) [chosen]."""


@dataclass(frozen=True)
class CoreConfig:
    """Settings of an environment's core."""

    control_hz: float
    """Control rate (Hz): 20 in training, 40 in experiments [paper 4.1.2], 100 on agile sets [SPEC 10]."""
    vehicles: str
    """Name of the vehicle parameter set to draw from (SPEC 2, SPEC 10)."""
    disturbances: Any = False
    """False, True (the paper's sensor noise and motor delay [paper 4.2]) or a mapping of SPEC 10
    effects to severities (:mod:`quadrl.envs.effects`); never in training."""

    def __post_init__(self):
        hz = self.control_hz
        if isinstance(hz, (bool, np.bool_)) or not isinstance(hz, (int, float, np.integer, np.floating)) \
                or not (np.isfinite(hz) and CONTROL_HZ_RANGE[0] <= hz <= CONTROL_HZ_RANGE[1]):
            raise ValueError(f"control_hz = {hz!r} is outside the allowed range: it must be a number in "
                             f"[{CONTROL_HZ_RANGE[0]:g}, {CONTROL_HZ_RANGE[1]:g}] Hz")
        if not isinstance(self.vehicles, str):
            raise ValueError(f"vehicles = {self.vehicles!r} must be the name of a vehicle set; choose one of {sorted(DISTRIBUTIONS)}")
        get_distribution(self.vehicles)


RESET_OPTION_KEYS = ("vehicle", "position", "euler", "disturbances", "allow_outside_envelope")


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
        self.seeds: list[int | None] = [None] * n
        self.effects: dict[str, Effect] = {}
        self._command_effects: list[Effect] = []
        self._physics_effects: list[Effect] = []
        self._observation_effects: list[Effect] = []
        self._stepping_effects: list[Effect] = []
        for key, settings in parse_disturbances(config.disturbances, n).items():
            self._add_effect(key, settings)
        self.non_finite = np.zeros(n, dtype=bool)
        self._all_finite = np.zeros(n, dtype=bool)  # shared by steps without a non-finite vehicle; never written into
        self._any_non_finite = False
        self._inertia_scaled = False
        """An effect has scaled some vehicle's inertia at a reset (later resets must set it back)."""
        self.target_position = np.zeros((n, 3))
        self.target_yaw = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        """Control steps since each vehicle's episode began."""
        self.measurement = Measurement(n)
        self.failure = np.zeros(n, dtype=np.int8)
        self.episode_rngs: list[np.random.Generator | None] = [None] * n

    @property
    def dt(self) -> float:
        return self.sim.control_dt

    def _add_effect(self, key: str, settings: dict[str, np.ndarray]) -> Effect:
        if key == "payload" and not hasattr(self.task, "payload_factor"):
            raise ValueError(f"disturbances['payload'] applies to the payload course only, not the {self.task.name} task")
        effect = EFFECTS[key](self, settings)
        stream = list(EFFECTS).index(key)
        for i, seed in enumerate(self.seeds):
            if seed is not None:
                effect.on_seed(i, seed, stream)
        self.effects[key] = effect
        self.effects = {k: self.effects[k] for k in EFFECTS if k in self.effects}  # the order of application
        by_stage = {stage: [e for e in self.effects.values() if e.stage == stage] for stage in ("command", "physics", "observation")}
        self._command_effects, self._physics_effects = by_stage["command"], by_stage["physics"]
        self._observation_effects = by_stage["observation"]
        self._stepping_effects = list(self.effects.values())
        return effect

    def seed(self, i: int, seed: int | None) -> int:
        """(Re)seed vehicle ``i``'s episode generator and its effects' generators; returns the seed used."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**63))
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed = {seed!r} must be a non-negative integer or None")
        self.episode_rngs[i] = np.random.default_rng(int(seed))
        self.seeds[i] = int(seed)
        for stream, key in enumerate(EFFECTS):
            if key in self.effects:
                self.effects[key].on_seed(i, int(seed), stream)
        return int(seed)

    def severities(self) -> dict[str, np.ndarray]:
        """``(N,)`` the main severity of each present effect, per vehicle."""
        return {k: e.severity().copy() for k, e in self.effects.items()}

    def feasible(self) -> np.ndarray:
        """``(N,)`` whether each vehicle, at its heaviest in this episode, can hover with its motor
        cap and motor efficiencies (SPEC 10: the robustness suite counts the others as infeasible).
        A hover balances every torque, so a weak motor limits all four (:func:`hover_motors`)."""
        cap = self.effects["rpm_max"].values["rpm"] if "rpm_max" in self.effects else self.sim.motor_cap
        motors = np.full(self.n, 4.0)
        if "motor_fault" in self.effects:
            motors = hover_motors(self.effects["motor_fault"].values["efficiency"])
        lift = motors * self.vehicles.thrust_coeff * np.minimum(cap, self.sim.motor_cap.max()) ** 2
        return lift > self.task.loaded_mass(self) * GRAVITY

    # ----------------------------------------------------------------------------- reset
    def reset(self, index: np.ndarray, options: dict | None = None) -> None:
        """Start new episodes for the vehicles at ``index``: draw each one's vehicle and start
        from its own generator, unless ``options`` fixes them (see :func:`parse_reset_options`)."""
        index = np.atleast_1d(np.asarray(index, dtype=np.int64))
        fixed = parse_reset_options(options, len(index), self.distribution)
        for key, settings in fixed.get("disturbances", {}).items():
            effect = self.effects.get(key) or self._add_effect(key, EFFECTS[key].neutral_settings(self.n))
            effect.set(index, settings)
        # One draw per vehicle from its own generator: the vehicle's fractions (4, or 5 on an agile
        # set), then the spawn's.
        draws = self.distribution.draws
        u = np.empty((len(index), draws + self.task.spawn_draws))
        for k, i in enumerate(index):
            if self.episode_rngs[i] is None:
                self.seed(int(i), None)
            u[k] = self.episode_rngs[i].random(u.shape[1])
        position, euler = self.task.spawn(u[:, draws:])
        params = self.distribution.parameters_from_fractions(u[:, :draws], **fixed.get("vehicle", {}))
        # Drawn vehicles lie inside the envelope by construction; only given ones need the check.
        if fixed.get("vehicle") and not fixed.get("allow_outside_envelope"):
            problem = outside_envelope(params["d"], params["r"], params["L"], params["m"])
            if problem:
                raise ValueError(f"options['vehicle']: {problem}; pass options['allow_outside_envelope'] = True to fly it anyway")
        if "position" in fixed:
            position = fixed["position"]
        if "euler" in fixed:
            euler = fixed["euler"]
        scale = self.effects["inertia_scale"].values["k"][index] if "inertia_scale" in self.effects else None
        # The agile share and the inertia scale only where they can differ from the paper model's
        # (NaN, 1): a reset of the paper's sets pays no extra checks.
        fraction = params["motor_fraction"] if (self.distribution.agile or self.vehicles.agile[index].any()) else None
        if scale is None and self._inertia_scaled:
            scale = 1.0
        self.vehicles.update(index, d=params["d"], r=params["r"], L=params["L"], m=params["m"],
                             motor_fraction=fraction, inertia_scale=scale)
        if scale is not None:
            self._inertia_scaled = True
        self.sim.reset(index, position=position, euler=euler)
        self.steps[index] = 0
        self.failure[index] = Failure.NONE
        if self._any_non_finite:
            self.non_finite = self.non_finite.copy()
            self.non_finite[index] = False
            self._any_non_finite = bool(self.non_finite.any())
        self.task.on_reset(self, index)
        for effect in self.effects.values():
            effect.on_reset(self, index)
        self.measurement.update(self.sim.state, self.target_position, self.target_yaw, index)

    # ----------------------------------------------------------------------------- step
    def rpm_from_action(self, action: np.ndarray) -> np.ndarray:
        """Normalized motor actions ``(N, 4)`` -> rotor speed commands, after the command-stage
        effects (latency, then motor delay). Out-of-range actions are clipped (saturation)."""
        rpm = normalized_to_rpm(action)
        for effect in self._command_effects:
            rpm = effect.command(self, rpm)
        return rpm

    def step(self, action) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step of every vehicle. Returns ``(reward, terminated, truncated)``."""
        action = as_action_batch(action, self.n)
        rpm = self.rpm_from_action(action)
        for effect in self._physics_effects:
            effect.physics(self)
        self.sim.step(rpm)
        for effect in self._stepping_effects:
            effect.after_step(self)
        self.steps += 1
        m = self.measurement
        m.update(self.sim.state, self.target_position, self.target_yaw)

        # A state the model cannot integrate any more (NaN, or beyond the float32 observation's
        # range) ends the flight as a failure; without this check NaN compares false against
        # every bound and such a flight would "succeed".
        self._any_non_finite = bool(m.any_non_finite())
        self.non_finite = ~m.finite if self._any_non_finite else self._all_finite
        out_of_bounds = m.max_abs_position > BOX_HALF_WIDTH_M
        tilted = m.tilt_cos < 0.0
        crashed = out_of_bounds | tilted
        if self._any_non_finite:
            out_of_bounds &= ~self.non_finite
            tilted &= ~self.non_finite
            crashed |= self.non_finite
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
        if self._any_non_finite:
            self.failure[self.non_finite] = Failure.NON_FINITE
            succeeded = succeeded & ~crashed
        terminated = crashed | succeeded
        truncated = time_up & ~terminated
        if not np.array_equal(targets_before, self.target_position):
            m.update(self.sim.state, self.target_position, self.target_yaw)
        return reward, terminated, truncated

    # ----------------------------------------------------------------------------- observe
    def observe(self) -> np.ndarray:
        """The ``(N, 12)`` float32 observation the controllers see: the task's view of the true
        observation, then the observation-stage effects (sensor noise). A vehicle whose state
        stopped being finite (failure ``non_finite``) observes zeros: its episode has ended."""
        obs = self.task.observe(self.measurement.obs.copy())
        for effect in self._observation_effects:
            obs = effect.observe(self, obs)
        if self._any_non_finite:
            obs[self.non_finite] = 0.0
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


def as_action_batch(action, n: int) -> np.ndarray:
    """``action`` as a float array ``(n, 4)``, or one ``ValueError`` line saying what came and what
    is allowed (strings, ragged lists, wrong shapes, NaN)."""
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be numbers of shape ({n}, 4) (normalized motor speeds in [-1, 1]), got {action!r:.80}") from None
    check_shape("action", arr, (n, 4))
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"action[{i}, {j}] = {arr[i, j]!r} is not finite; actions must be finite numbers in [-1, 1]")
    return arr


def _float_array(where: str, value, shapes: tuple[tuple[int, ...], ...], text: str) -> np.ndarray:
    if isinstance(value, (str, bytes)) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{where} = {value!r} must be {text}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where} = {value!r:.80} must be {text}") from None
    if arr.shape not in shapes or arr.dtype == bool:
        raise ValueError(f"{where} must be {text}, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"{where} = {arr[bad][0]!r} is not finite; it must be {text}")
    return arr


def parse_reset_options(options: dict | None, n: int, distribution: ParameterDistribution | None = None) -> dict:
    """Validate ``reset(options=...)``: ``{"vehicle": {"d", "r", "L", "m"[, "f"]}, "position": [x, y, z],
    "euler": [roll, pitch, yaw], "disturbances": {effect: severity}, "allow_outside_envelope": bool}``,
    each key optional, each value either one setting for all ``n`` vehicles or one per vehicle
    (``(n,)`` parameters, ``(n, 3)`` vectors). Disturbance severities set there hold for those
    vehicles until changed again."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict with keys {RESET_OPTION_KEYS}, got {type(options).__name__}")
    unknown = set(options) - set(RESET_OPTION_KEYS)
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {', '.join(RESET_OPTION_KEYS)}")
    parsed: dict = {}
    allowed = ("d", "r", "L", "m", "f") if distribution is not None and distribution.agile else ("d", "r", "L", "m")
    if options.get("vehicle") is not None:
        vehicle = options["vehicle"]
        if not isinstance(vehicle, dict):
            raise ValueError(f"options['vehicle'] must be a dict with keys {', '.join(allowed)}, got {type(vehicle).__name__}")
        unknown = set(vehicle) - set(allowed)
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)} in options['vehicle']; allowed: {', '.join(allowed)}")
        parsed["vehicle"] = {}
        for key, value in vehicle.items():
            arr = _float_array(f"options['vehicle'][{key!r}]", value, ((), (n,)), f"a finite number or {n} of them")
            parsed["vehicle"][key] = np.broadcast_to(arr, (n,))
    for key in ("position", "euler"):
        if options.get(key) is None:
            continue
        arr = _float_array(f"options[{key!r}]", options[key], ((3,), (n, 3)), f"3 finite numbers, or shape ({n}, 3)")
        parsed[key] = np.broadcast_to(arr, (n, 3)).copy()
    if options.get("disturbances") is not None:
        spec = options["disturbances"]
        if not isinstance(spec, dict):
            raise ValueError(f"options['disturbances'] must be a mapping of effects to severities, got {spec!r:.80}")
        parsed["disturbances"] = parse_disturbances(spec, n)
    flag = options.get("allow_outside_envelope", False)
    if not isinstance(flag, (bool, np.bool_)):
        raise ValueError(f"options['allow_outside_envelope'] = {flag!r} must be True or False")
    parsed["allow_outside_envelope"] = bool(flag)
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
