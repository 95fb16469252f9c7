"""The ArduPilot-style pose PID [paper 3.1, SPEC 5] and the velocity PID that the cascade
controller drives.

Pose PID: trajectory -> position PID -> (roll, pitch) setpoints and throttle -> attitude PID ->
allocation -> motors. A new trapezoidal trajectory is planned from the estimated position
whenever a vehicle's target changes (episode start, each payload waypoint).

Velocity PID: world velocity and yaw-rate setpoints -> velocity PID -> (roll, pitch) setpoints
and throttle -> attitude PID; yaw-rate error -> yaw torque -> allocation -> motors.

Both read the same observation as the learned controllers (noisy when disturbances are on);
integrators persist across waypoints (the z integral holds the hover offset, which a payload
changes) and reset with the flight.
"""

from __future__ import annotations

import math
import os

import numpy as np

from quadrl.controllers.base import Targets, check_observations
from quadrl.controllers.gains import PIDGains, gains_path, load_gains
from quadrl.controllers.pid import (
    AttitudeLoop,
    PIDTerm,
    TrapezoidalTrajectory,
    allocate,
    check_batch,
    check_targets,
    estimate,
    tilt_setpoints,
)
from quadrl.envs.observation import wrap_angles


def _as_gains(gains: PIDGains | str | os.PathLike | None, kind: str, default: str) -> PIDGains:
    """Gains from a :class:`PIDGains`, a gains-file path or a shipped name (None: ``default``)."""
    if not isinstance(gains, PIDGains):
        gains = load_gains(gains_path(default if gains is None else gains))
    if gains.controller != kind:
        raise ValueError(f"gains for {gains.controller!r} cannot drive the {kind}")
    return gains


def _check_reset(controller, n, dt) -> None:
    """``n`` vehicles (as many as per-vehicle gains hold) and a finite, positive period ``dt``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{controller.name}: reset(n = {n!r}, dt): n must be an integer >= 1 (the batch size)")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)) or not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{controller.name}: reset(n, dt = {dt!r}): dt must be a finite number of seconds > 0")
    g = controller.gains
    for key, value in {**g.gains, **g.trajectory}.items():
        if np.ndim(value) == 1 and len(value) != n:
            raise ValueError(f"{controller.name}: gain {key} holds {len(value)} per-vehicle values but reset(n = {n}) "
                             "asks for another batch; give one value or one per vehicle")


def _check_started(controller) -> None:
    if not hasattr(controller, "dt"):
        raise RuntimeError(f"{controller.name}: call reset(n, dt) before the first step")


def _loops(g: PIDGains, n: int) -> tuple[list[PIDTerm], AttitudeLoop, PIDTerm]:
    """The loops both PIDs share: x, y, z terms (x and y with the shared xy gains), the attitude
    loop, and the yaw (or yaw-rate) term."""
    translation = [PIDTerm(g.kp_xy, g.ki_xy, g.kd_xy, n), PIDTerm(g.kp_xy, g.ki_xy, g.kd_xy, n), PIDTerm(g.kp_z, g.ki_z, g.kd_z, n)]
    return translation, AttitudeLoop(g.kp_rp, g.ki_rp, g.kd_rp, n), PIDTerm(g.kp_yaw, g.ki_yaw, g.kd_yaw, n)


def _to_motors(command: np.ndarray, yaw_cmd: np.ndarray, attitude: AttitudeLoop, est, dt: float, controller: str) -> np.ndarray:
    """Outer-loop commands ``(N, 3)`` (x, y -> tilt setpoints, z -> throttle) and the yaw command,
    through the attitude loop and the allocation, to motor actions."""
    roll_sp, pitch_sp = tilt_setpoints(command[:, :2], est.yaw)
    roll_cmd, pitch_cmd = attitude(roll_sp, pitch_sp, est, dt)
    delta = np.stack([command[:, 2], roll_cmd, pitch_cmd, yaw_cmd], axis=1)
    action = allocate(delta).astype(np.float32)
    if not np.all(np.isfinite(action)):  # finite observations near the float range overflow the PID terms
        vehicle = int(np.argwhere(~np.isfinite(action))[0, 0])
        raise ValueError(f"{controller}: the observation of vehicle {vehicle} is too large to control (the PID terms "
                         "overflow to NaN); observations are metres, m/s and rad/s of a flying vehicle")
    return action


DEFAULT_POSE_GAINS = "tuned-pose"
"""The shipped gains the pose PID flies when given none [chosen: the CMA-ES-tuned ones, README]."""
DEFAULT_VELOCITY_GAINS = "tuned-velocity"
"""The shipped gains the velocity PID (the cascade's inner loop) flies when given none [chosen: tuned]."""


class PosePID:
    """Batch pose PID. ``gains``: a :class:`PIDGains`, a gains-file path (``str`` or
    :class:`pathlib.Path`) or a shipped name (``tuned-pose``, the default, or ``paper-pose``);
    values may be per-vehicle arrays. ``act`` refuses observations of another batch size than
    ``reset(n, dt)``, of another width than 12, or not finite (``ValueError``)."""

    name = "pose-pid"

    def __init__(self, gains: PIDGains | str | os.PathLike | None = None):
        self.gains = _as_gains(gains, "pose-pid", DEFAULT_POSE_GAINS)
        self.n = 0

    def reset(self, n: int, dt: float) -> None:
        _check_reset(self, n, dt)
        g = self.gains
        self.n, self.dt = n, float(dt)
        self.position, self.attitude, self.yaw = _loops(g, n)
        self.elapsed = np.zeros(n)
        self.trajectory: TrapezoidalTrajectory | None = None

    def _plan(self, est, targets: Targets) -> None:
        """New trajectories for the vehicles whose target changed, from where they are now."""
        changed = np.asarray(targets.changed, dtype=bool)
        start = np.concatenate([est.position, est.yaw[:, None]], axis=1)
        # Yaw goes the short way round.
        goal_yaw = est.yaw + wrap_angles(targets.yaw - est.yaw)
        goal = np.concatenate([targets.position, goal_yaw[:, None]], axis=1)
        new = TrapezoidalTrajectory(start, goal, self.gains.T_e, self.gains.r_t)
        if self.trajectory is None:
            self.trajectory = new
        else:
            for attr in ("start", "delta", "cruise_speed", "accel", "duration", "rise"):
                getattr(self.trajectory, attr)[changed] = getattr(new, attr)[changed]
        self.elapsed[changed] = 0.0

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        _check_started(self)
        obs = check_observations(obs, self.n, self.name)
        targets = check_targets(targets, self.n, self.name)
        est = estimate(obs, targets.position, targets.yaw)
        if self.trajectory is None or np.any(targets.changed):
            self._plan(est, targets)
        reference, reference_rate = self.trajectory(self.elapsed)
        self.elapsed += self.dt
        position_error = reference[:, :3] - est.position
        velocity_error = reference_rate[:, :3] - est.velocity
        command = np.stack([pid(position_error[:, k], velocity_error[:, k], self.dt) for k, pid in enumerate(self.position)], axis=1)
        yaw_cmd = self.yaw(wrap_angles(reference[:, 3] - est.yaw), reference_rate[:, 3] - est.rates[:, 2], self.dt)
        return _to_motors(command, yaw_cmd, self.attitude, est, self.dt, self.name)


class VelocityPID:
    """Batch velocity PID: :meth:`track` takes world velocity setpoints ``(N, 3)`` (m/s) and
    yaw-rate setpoints ``(N,)`` (rad/s). D terms act on finite differences of the measured
    velocities and yaw rate (zero at the first step)."""

    name = "velocity-pid"

    def __init__(self, gains: PIDGains | str | os.PathLike | None = None):
        self.gains = _as_gains(gains, "velocity-pid", DEFAULT_VELOCITY_GAINS)
        self.n = 0

    def reset(self, n: int, dt: float) -> None:
        _check_reset(self, n, dt)
        g = self.gains
        self.n, self.dt = n, float(dt)
        self.velocity, self.attitude, self.yaw_rate = _loops(g, n)
        self.previous_velocity: np.ndarray | None = None
        self.previous_yaw_rate: np.ndarray | None = None

    def reset_vehicles(self, index) -> None:
        """Forget the state of some vehicles (they start a new flight)."""
        for pid in (*self.velocity, self.attitude.roll, self.attitude.pitch, self.yaw_rate):
            pid.reset(index)
        if self.previous_velocity is not None:
            self.previous_velocity[index] = np.nan
            self.previous_yaw_rate[index] = np.nan

    def track(self, obs: np.ndarray, velocity_sp: np.ndarray, yaw_rate_sp: np.ndarray, targets: Targets) -> np.ndarray:
        _check_started(self)
        obs = check_observations(obs, self.n, self.name)
        velocity_sp = check_batch("velocity setpoints", velocity_sp, (self.n, 3), self.name)
        yaw_rate_sp = check_batch("yaw-rate setpoints", yaw_rate_sp, (self.n,), self.name)
        targets = check_targets(targets, self.n, self.name)
        est = estimate(obs, targets.position, targets.yaw)
        yaw_rate = est.rates[:, 2]
        if self.previous_velocity is None:
            self.previous_velocity, self.previous_yaw_rate = est.velocity.copy(), yaw_rate.copy()
        # Derivative of the error = -derivative of the measurement (setpoints are steps).
        accel = np.nan_to_num((est.velocity - self.previous_velocity) / self.dt)
        yaw_accel = np.nan_to_num((yaw_rate - self.previous_yaw_rate) / self.dt)
        self.previous_velocity, self.previous_yaw_rate = est.velocity.copy(), yaw_rate.copy()
        error = velocity_sp - est.velocity
        command = np.stack([pid(error[:, k], -accel[:, k], self.dt) for k, pid in enumerate(self.velocity)], axis=1)
        yaw_cmd = self.yaw_rate(yaw_rate_sp - yaw_rate, -yaw_accel, self.dt)
        return _to_motors(command, yaw_cmd, self.attitude, est, self.dt, self.name)

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        """As a stand-alone controller: hold zero velocity and zero yaw rate."""
        _check_started(self)
        return self.track(obs, np.zeros((self.n, 3)), np.zeros(self.n), targets)
