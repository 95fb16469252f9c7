"""The paper's two tasks as short definitions on :class:`~quadrl.envs.core.QuadrotorCore`, and
:data:`TASKS`, the one registry the environments, the protocol, the CLI and the figures read.

Each task says where a vehicle starts, where its target is, and when it succeeds or runs out of
time; bounds, tilt, reward, disturbances and observations are the core's. Each registry entry
(:class:`TaskSpec`) carries the task's modes (control rate, time limit, default vehicle set and
disturbances), its success rule (on the task object) and its Gymnasium id.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from quadrl.envs.core import ROLL_PITCH_SPAWN_RAD, YAW_SPAWN_RAD, CoreConfig, Failure, QuadrotorCore
from quadrl.envs.observation import BODY_RATES, EULER_ERROR, clip_target_error
from quadrl.sim.vehicle import get_distribution


def _whole_steps(name: str, value) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float, np.floating)) \
            or not math.isfinite(value) or not float(value).is_integer() or value < 1:
        raise ValueError(f"{name} = {value!r} must be a whole number of control steps >= 1")
    return int(value)


def spawn_attitude(u: np.ndarray) -> np.ndarray:
    """Euler angles ``(N, 3)`` from uniforms ``u`` ``(N, 3)`` in [0, 1): roll and pitch
    U[-0.064 pi, 0.064 pi], yaw U[-0.3 pi, 0.3 pi] [paper 4.1.1]."""
    half_width = np.array([ROLL_PITCH_SPAWN_RAD, ROLL_PITCH_SPAWN_RAD, YAW_SPAWN_RAD])
    return (2.0 * u - 1.0) * half_width


def uniform_in_ball(u: np.ndarray, radius: float) -> np.ndarray:
    """Points ``(N, 3)`` uniform in the ball of ``radius`` from uniforms ``u`` ``(N, 3)``:
    a direction uniform on the sphere (z and azimuth) and a radius ``r u^(1/3)``."""
    z = 2.0 * u[:, 0] - 1.0
    azimuth = 2.0 * np.pi * u[:, 1]
    ring = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    direction = np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z], axis=1)
    return direction * (radius * np.cbrt(u[:, 2]))[:, None]


class WaypointTask:
    """Fly to the origin with yaw 0 from a start uniform in the 1 m ball around it, and stay in
    the box until the time limit [paper 4.1.1, SPEC 4]."""

    name = "waypoint"
    time_up_is_failure = False
    START_RADIUS_M = 1.0  # [paper 4.1.1]

    def __init__(self, max_steps: int):
        self.max_steps = _whole_steps("max_steps", max_steps)

    def allocate(self, n: int) -> None:
        pass

    spawn_draws = 6

    def spawn(self, u):
        return uniform_in_ball(u[:, :3], self.START_RADIUS_M), spawn_attitude(u[:, 3:6])

    def on_reset(self, core: QuadrotorCore, index) -> None:
        core.target_position[index] = 0.0
        core.target_yaw[index] = 0.0

    def after_step(self, core: QuadrotorCore, crashed):
        return np.zeros(core.n, dtype=bool), core.steps >= self.max_steps

    def observe(self, obs):
        return obs

    def info(self, core: QuadrotorCore) -> dict[str, np.ndarray]:
        return {}

    def succeeded(self, core: QuadrotorCore, terminated, truncated):
        """[paper 5] Still in the box, upright and finite at the time limit."""
        return np.asarray(truncated) & ~np.asarray(terminated)

    def loaded_mass(self, core: QuadrotorCore):
        return core.vehicles.m


class Phase(enum.IntEnum):
    """Where a vehicle is on the payload course."""

    TO_PICKUP = 0
    TO_DROP = 1
    TO_RETURN = 2
    DONE = 3

    @property
    def label(self) -> str:
        return self.name.lower()


def body_rate_rms(core: QuadrotorCore) -> np.ndarray:
    """``(N,)`` the RMS of each vehicle's body rates (rad/s) on the true state (no sensor noise)."""
    return np.sqrt(np.mean(core.measurement.obs[:, BODY_RATES] ** 2, axis=1))


def near_target_rate_rms(core: QuadrotorCore) -> np.ndarray:
    """``(N,)`` :func:`body_rate_rms` where the vehicle is within the payload course's reach radius
    (0.15 m) of its target, 0 elsewhere: what the training course's rate penalty charges
    (:attr:`quadrl.rl.adaptive.AdaptiveConfig.rate_penalty`)."""
    return np.where(core.measurement.error_norm <= PayloadCourseTask.REACH_RADIUS_M, body_rate_rms(core), 0.0)


def steady_at_target(core: QuadrotorCore) -> np.ndarray:
    """``(N,)`` bool: each vehicle at its target as the payload course counts a waypoint reached
    [paper 4.2]: within 0.15 m of it, the RMS of roll, pitch and yaw error <= 0.15 rad and the RMS of
    the body rates <= 0.15 rad/s, on the true state (no sensor noise)."""
    angle_rms = np.sqrt(np.mean(core.measurement.obs[:, EULER_ERROR] ** 2, axis=1))
    return (
        (core.measurement.error_norm <= PayloadCourseTask.REACH_RADIUS_M)
        & (angle_rms <= PayloadCourseTask.STEADY_ANGLE_RMS_RAD)
        & (body_rate_rms(core) <= PayloadCourseTask.STEADY_RATE_RMS_RAD_S)
    )


class PayloadCourseTask:
    """The payload pick-up and drop course [paper 4.2, SPEC 4].

    Spawn in the 0.5 m cube around the pick-up point P; fly to P, where the payload is picked
    up (mass x 1.3, hub radius + 0.1 m); fly to the drop point D, where it is released; fly back
    to P. A waypoint counts as reached within 0.15 m while the vehicle is steady (RMS of roll,
    pitch and yaw error <= 0.15 rad, RMS of body rates <= 0.15 rad/s). Each leg has 500 steps.
    The controller sees the target error clipped to 1 m.
    """

    name = "payload"
    time_up_is_failure = True
    PICKUP = np.array([-0.8, -0.3, -0.5])  # [paper 4.2]
    DROP = np.array([0.8, 0.3, 0.5])  # [paper 4.2]
    SPAWN_CUBE_SIDE_M = 0.5  # [paper 4.2]
    REACH_RADIUS_M = 0.15  # [paper 4.2]
    STEADY_ANGLE_RMS_RAD = 0.15  # [paper 4.2]
    STEADY_RATE_RMS_RAD_S = 0.15  # [paper 4.2]
    PAYLOAD_MASS_FACTOR = 1.3  # [paper 4.2]
    PAYLOAD_HUB_EXTRA_M = 0.1  # [paper 4.2]
    OBSERVED_ERROR_MAX_M = 1.0  # [paper 4.2]

    def __init__(self, steps_per_leg: int = 500):
        self.steps_per_leg = _whole_steps("steps_per_leg", steps_per_leg)  # [paper 4.2] 12.5 s at 40 Hz

    def allocate(self, n: int) -> None:
        self.payload_factor = np.full(n, self.PAYLOAD_MASS_FACTOR)
        """``(N,)`` the pick-up's mass factor per vehicle (``1 + p`` of the ``payload`` effect)."""
        self.phase = np.zeros(n, dtype=np.int8)
        self.leg_start = np.zeros(n, dtype=np.int64)
        """Step count at which the current leg began (spawn or the last waypoint)."""
        self.empty_mass = np.zeros(n)
        self.empty_hub = np.zeros(n)
        self.completion_steps = np.full(n, -1, dtype=np.int64)

    spawn_draws = 6

    def spawn(self, u):
        half = self.SPAWN_CUBE_SIDE_M / 2.0
        return self.PICKUP + (2.0 * u[:, :3] - 1.0) * half, spawn_attitude(u[:, 3:6])

    def on_reset(self, core: QuadrotorCore, index) -> None:
        self.phase[index] = Phase.TO_PICKUP
        self.leg_start[index] = 0
        self.completion_steps[index] = -1
        self.empty_mass[index] = core.vehicles.m[index]
        self.empty_hub[index] = core.vehicles.r[index]
        core.target_position[index] = self.PICKUP
        core.target_yaw[index] = 0.0

    def reached(self, core: QuadrotorCore) -> np.ndarray:
        return steady_at_target(core)

    def after_step(self, core: QuadrotorCore, crashed):
        flying = (self.phase != Phase.DONE) & ~crashed
        arrived = flying & self.reached(core)
        pick_up = np.flatnonzero(arrived & (self.phase == Phase.TO_PICKUP))
        drop = np.flatnonzero(arrived & (self.phase == Phase.TO_DROP))
        finish = np.flatnonzero(arrived & (self.phase == Phase.TO_RETURN))
        if pick_up.size:
            # An overloaded pick-up (the payload effect) may leave a vehicle unable to hover: it
            # flies on and fails, and the robustness suite counts it as infeasible.
            core.vehicles.update(
                pick_up,
                m=self.payload_factor[pick_up] * self.empty_mass[pick_up],
                r=self.empty_hub[pick_up] + self.PAYLOAD_HUB_EXTRA_M,
                check_hover=False,
            )
            core.target_position[pick_up] = self.DROP
        if drop.size:
            core.vehicles.update(drop, m=self.empty_mass[drop], r=self.empty_hub[drop])
            core.target_position[drop] = self.PICKUP
        if finish.size:
            self.completion_steps[finish] = core.steps[finish]
        self.phase[arrived] += 1
        self.leg_start[arrived] = core.steps[arrived]
        succeeded = np.zeros(core.n, dtype=bool)
        succeeded[finish] = True
        timed_out = flying & ~arrived & (core.steps - self.leg_start >= self.steps_per_leg)
        return succeeded, timed_out

    def observe(self, obs):
        return clip_target_error(obs, self.OBSERVED_ERROR_MAX_M)

    def info(self, core: QuadrotorCore) -> dict[str, np.ndarray]:
        done = self.completion_steps >= 0
        return {
            "phase": self.phase.copy(),
            "waypoints_reached": np.minimum(self.phase, Phase.DONE).astype(np.int64),
            "completion_time": np.where(done, self.completion_steps * core.dt, np.nan),
        }

    def succeeded(self, core: QuadrotorCore, terminated, truncated):
        """[paper 4.2] The final P reached: terminated without a failure."""
        return np.asarray(terminated) & (core.failure == Failure.NONE)

    def loaded_mass(self, core: QuadrotorCore):
        return self.empty_mass * self.payload_factor


# ------------------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Mode:
    """One way to fly a task."""

    control_hz: float
    """Control rate (Hz)."""
    time_limit_s: float
    """The episode's time limit (waypoint) or each leg's (payload course), in seconds."""
    vehicles: str
    """Default vehicle set (SPEC 2)."""
    disturbances: Any
    """Default disturbances (False, True = the paper's pair, or a mapping of effects)."""
    source: str


@dataclass(frozen=True)
class TaskSpec:
    """A task in the registry: what builds it, its modes, and its names elsewhere."""

    name: str
    env_id: str
    title: str
    build: Callable[[int], Any]
    """Steps of the time limit -> the task object."""
    modes: dict[str, Mode]
    agile_vehicles: str
    """The agile vehicle set of this task's experiment (SPEC 10)."""
    metrics: tuple[str, ...] = field(default=())
    """The per-test results of SPEC 8 that apply to this task, as the protocol's row fields."""

    def mode(self, name: str) -> Mode:
        try:
            return self.modes[name]
        except KeyError:
            raise ValueError(f"mode = {name!r} is unknown for the {self.name} task; choose one of {sorted(self.modes)}") from None

    def setup(self, mode: str = "experiment", vehicles: str | None = None, disturbances: Any = None,
              control_hz: float | None = None, steps: int | None = None) -> tuple[Any, CoreConfig]:
        """The task object and the core settings of one environment. ``None`` takes the mode's
        default; the control rate defaults to the vehicle set's own (agile: 100 Hz) in the
        experiment mode, else the mode's; the time limit stays in seconds at any rate."""
        m = self.mode(mode)
        vehicle_set = m.vehicles if vehicles is None else vehicles
        if not isinstance(vehicle_set, str):
            raise ValueError(f"vehicles = {vehicle_set!r} must be the name of a vehicle set")
        distribution = get_distribution(vehicle_set)
        if control_hz is None:
            control_hz = distribution.control_hz if (mode == "experiment" and distribution.control_hz) else m.control_hz
        config = CoreConfig(control_hz, vehicle_set, m.disturbances if disturbances is None else disturbances)
        if steps is None:
            steps = max(1, int(round(m.time_limit_s * float(control_hz))))
        return self.build(steps), config


TASKS: dict[str, TaskSpec] = {
    "waypoint": TaskSpec(
        "waypoint", "quadrl/Waypoint-v0", "Waypoint guidance", WaypointTask,
        modes={
            "train": Mode(20.0, 60.0, "training", False, "paper 4.1.2: 1200 steps at 20 Hz"),
            "experiment": Mode(40.0, 12.5, "waypoint-experiment", False, "paper 5: 500 steps at 40 Hz"),
        },
        agile_vehicles="agile-waypoint",
        metrics=("settling_time", "horizontal_error", "vertical_error"),
    ),
    "payload": TaskSpec(
        "payload", "quadrl/PayloadCourse-v0", "Payload pick-up and drop course", PayloadCourseTask,
        modes={"experiment": Mode(40.0, 12.5, "payload-experiment", True, "paper 4.2: 500 steps a leg at 40 Hz")},
        agile_vehicles="agile-payload",
        metrics=("waypoints_reached", "completion_time"),
    ),
}
"""Every task by name."""


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"task {name!r} is unknown; choose one of {sorted(TASKS)}") from None
