"""The paper's two tasks as short definitions on :class:`~quadrl.envs.core.QuadrotorCore`.

Each task says where a vehicle starts, where its target is, and when it succeeds or runs out of
time; bounds, tilt, reward, disturbances and observations are the core's.
"""

from __future__ import annotations

import enum

import numpy as np

from quadrl.envs.core import ROLL_PITCH_SPAWN_RAD, YAW_SPAWN_RAD, QuadrotorCore
from quadrl.envs.observation import ATTITUDE, BODY_RATES, E_PSI, clip_target_error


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
        if max_steps < 1:
            raise ValueError(f"max_steps = {max_steps!r} must be >= 1")
        self.max_steps = int(max_steps)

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


class Phase(enum.IntEnum):
    """Where a vehicle is on the payload course."""

    TO_PICKUP = 0
    TO_DROP = 1
    TO_RETURN = 2
    DONE = 3

    @property
    def label(self) -> str:
        return self.name.lower()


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
        if steps_per_leg < 1:
            raise ValueError(f"steps_per_leg = {steps_per_leg!r} must be >= 1")
        self.steps_per_leg = int(steps_per_leg)  # [paper 4.2] 12.5 s at 40 Hz

    def allocate(self, n: int) -> None:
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
        obs = core.measurement.obs
        angles = np.concatenate([obs[:, ATTITUDE], obs[:, E_PSI : E_PSI + 1]], axis=1)
        angle_rms = np.sqrt(np.mean(angles**2, axis=1))
        rate_rms = np.sqrt(np.mean(obs[:, BODY_RATES] ** 2, axis=1))
        return (
            (core.measurement.error_norm <= self.REACH_RADIUS_M)
            & (angle_rms <= self.STEADY_ANGLE_RMS_RAD)
            & (rate_rms <= self.STEADY_RATE_RMS_RAD_S)
        )

    def after_step(self, core: QuadrotorCore, crashed):
        flying = (self.phase != Phase.DONE) & ~crashed
        arrived = flying & self.reached(core)
        pick_up = np.flatnonzero(arrived & (self.phase == Phase.TO_PICKUP))
        drop = np.flatnonzero(arrived & (self.phase == Phase.TO_DROP))
        finish = np.flatnonzero(arrived & (self.phase == Phase.TO_RETURN))
        if pick_up.size:
            core.vehicles.update(
                pick_up,
                m=self.PAYLOAD_MASS_FACTOR * self.empty_mass[pick_up],
                r=self.empty_hub[pick_up] + self.PAYLOAD_HUB_EXTRA_M,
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
