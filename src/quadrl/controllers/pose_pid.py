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

import numpy as np

from quadrl.controllers.base import Targets
from quadrl.controllers.gains import PIDGains, load_gains, shipped_gains_path
from quadrl.controllers.pid import AttitudeLoop, PIDTerm, TrapezoidalTrajectory, allocate, estimate, tilt_setpoints, wrap


def _as_gains(gains: PIDGains | str | None, kind: str, default: str) -> PIDGains:
    if gains is None:
        gains = load_gains(shipped_gains_path(default))
    elif isinstance(gains, str):
        gains = load_gains(gains if gains.endswith(".json") else shipped_gains_path(gains))
    if gains.controller != kind:
        raise ValueError(f"gains for {gains.controller!r} cannot drive the {kind}")
    return gains


def _loops(g: PIDGains, n: int) -> tuple[list[PIDTerm], AttitudeLoop, PIDTerm]:
    """The loops both PIDs share: x, y, z terms (x and y with the shared xy gains), the attitude
    loop, and the yaw (or yaw-rate) term."""
    translation = [PIDTerm(g.kp_xy, g.ki_xy, g.kd_xy, n), PIDTerm(g.kp_xy, g.ki_xy, g.kd_xy, n), PIDTerm(g.kp_z, g.ki_z, g.kd_z, n)]
    return translation, AttitudeLoop(g.kp_rp, g.ki_rp, g.kd_rp, n), PIDTerm(g.kp_yaw, g.ki_yaw, g.kd_yaw, n)


def _to_motors(command: np.ndarray, yaw_cmd: np.ndarray, attitude: AttitudeLoop, est, dt: float) -> np.ndarray:
    """Outer-loop commands ``(N, 3)`` (x, y -> tilt setpoints, z -> throttle) and the yaw command,
    through the attitude loop and the allocation, to motor actions."""
    roll_sp, pitch_sp = tilt_setpoints(command[:, :2], est.yaw)
    roll_cmd, pitch_cmd = attitude(roll_sp, pitch_sp, est, dt)
    delta = np.stack([command[:, 2], roll_cmd, pitch_cmd, yaw_cmd], axis=1)
    return allocate(delta).astype(np.float32)


class PosePID:
    """Batch pose PID. ``gains``: a :class:`PIDGains`, a gains-file path or a shipped name
    (``tuned-pose``, the default, or ``paper-pose``); values may be per-vehicle arrays."""

    name = "pose-pid"

    def __init__(self, gains: PIDGains | str | None = None):
        self.gains = _as_gains(gains, "pose-pid", "tuned-pose")
        self.n = 0

    def reset(self, n: int, dt: float) -> None:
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
        goal_yaw = est.yaw + wrap(targets.yaw - est.yaw)
        goal = np.concatenate([targets.position, goal_yaw[:, None]], axis=1)
        new = TrapezoidalTrajectory(start, goal, self.gains.T_e, self.gains.r_t)
        if self.trajectory is None:
            self.trajectory = new
        else:
            for attr in ("start", "delta", "cruise_speed", "accel", "duration", "rise"):
                getattr(self.trajectory, attr)[changed] = getattr(new, attr)[changed]
        self.elapsed[changed] = 0.0

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        est = estimate(obs, targets.position, targets.yaw)
        if self.trajectory is None or np.any(targets.changed):
            self._plan(est, targets)
        reference, reference_rate = self.trajectory(self.elapsed)
        self.elapsed += self.dt
        position_error = reference[:, :3] - est.position
        velocity_error = reference_rate[:, :3] - est.velocity
        command = np.stack([pid(position_error[:, k], velocity_error[:, k], self.dt) for k, pid in enumerate(self.position)], axis=1)
        yaw_cmd = self.yaw(wrap(reference[:, 3] - est.yaw), reference_rate[:, 3] - est.rates[:, 2], self.dt)
        return _to_motors(command, yaw_cmd, self.attitude, est, self.dt)


class VelocityPID:
    """Batch velocity PID: :meth:`track` takes world velocity setpoints ``(N, 3)`` (m/s) and
    yaw-rate setpoints ``(N,)`` (rad/s). D terms act on finite differences of the measured
    velocities and yaw rate (zero at the first step)."""

    name = "velocity-pid"

    def __init__(self, gains: PIDGains | str | None = None):
        self.gains = _as_gains(gains, "velocity-pid", "tuned-velocity")
        self.n = 0

    def reset(self, n: int, dt: float) -> None:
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
        est = estimate(obs, targets.position, targets.yaw)
        yaw_rate = est.rates[:, 2]
        if self.previous_velocity is None:
            self.previous_velocity, self.previous_yaw_rate = est.velocity.copy(), yaw_rate.copy()
        # Derivative of the error = -derivative of the measurement (setpoints are steps).
        accel = np.nan_to_num((est.velocity - self.previous_velocity) / self.dt)
        yaw_accel = np.nan_to_num((yaw_rate - self.previous_yaw_rate) / self.dt)
        self.previous_velocity, self.previous_yaw_rate = est.velocity.copy(), yaw_rate.copy()
        error = np.asarray(velocity_sp, dtype=np.float64) - est.velocity
        command = np.stack([pid(error[:, k], -accel[:, k], self.dt) for k, pid in enumerate(self.velocity)], axis=1)
        yaw_cmd = self.yaw_rate(np.asarray(yaw_rate_sp, dtype=np.float64) - yaw_rate, -yaw_accel, self.dt)
        return _to_motors(command, yaw_cmd, self.attitude, est, self.dt)

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        """As a stand-alone controller: hold zero velocity and zero yaw rate."""
        n = obs.shape[0]
        return self.track(obs, np.zeros((n, 3)), np.zeros(n), targets)
