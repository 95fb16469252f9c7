"""PID building blocks, batch-first (``N`` vehicles, gains scalar or per vehicle): the PID term,
the plus-shape allocation, the trapezoidal trajectory, the yaw-aware tilt mapping and the
attitude loop that both the pose and the velocity PID end in [paper 3.1, SPEC 5].

All PID outputs are normalized commands ``delta = [throttle, roll, pitch, yaw]``; throttle 0 is
the fixed vehicle's hover, so the z integral finds each vehicle's own hover offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadrl.controllers.base import Targets
from quadrl.envs.observation import BODY_RATES, BODY_VEL, E_POS, E_PSI, PHI, THETA, wrap_angles
from quadrl.sim.state import rotate_body_to_world

ALLOCATION = np.array(
    [
        [1.0, 1.0, 0.0, 1.0],
        [1.0, 0.0, 1.0, -1.0],
        [1.0, -1.0, 0.0, 1.0],
        [1.0, 0.0, -1.0, -1.0],
    ]
)
"""Plus-shape allocation ``Delta``: motor actions = ``Delta @ [throttle, roll, pitch, yaw]``
[paper Eq. controlallocationp]."""

INTEGRAL_LIMIT = 1.0
"""Anti-windup [chosen]: each integral term's contribution ``ki * integral`` is clamped to
+-1, one full normalized command; beyond that the integrator stops accumulating."""

MAX_TILT_SETPOINT_RAD = np.radians(30.0)
"""Largest roll or pitch setpoint the outer loops may ask for [chosen: ArduCopter's ANGLE_MAX
default of 30 degrees]."""


def check_batch(name: str, value, shape: tuple[int, ...], controller: str, dtype=np.float64) -> np.ndarray:
    """``value`` as a finite array of ``shape``, or ``ValueError`` naming the controller, the
    argument, what came and what is allowed."""
    try:
        array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise ValueError(f"{controller}: {name} must be numbers of shape {shape}, got {type(value).__name__}") from None
    if array.shape != shape:
        raise ValueError(f"{controller}: {name} must have shape {shape} (one row per vehicle of reset), got shape {array.shape}")
    if dtype is not bool and not np.all(np.isfinite(array)):
        first = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ValueError(f"{controller}: {name}{list(first)} = {array[first]!r} is not finite; it must be a finite number")
    return array


def check_targets(targets, n: int, controller: str) -> Targets:
    """``targets`` as a :class:`Targets` of ``n`` vehicles with finite values, or ``ValueError``."""
    if not all(hasattr(targets, k) for k in Targets._fields):
        raise ValueError(f"{controller}: targets must be a Targets(position, yaw, changed), got {type(targets).__name__}")
    return Targets(check_batch("targets.position", targets.position, (n, 3), controller),
                   check_batch("targets.yaw", targets.yaw, (n,), controller),
                   check_batch("targets.changed", targets.changed, (n,), controller, dtype=bool))


def allocate(delta: np.ndarray) -> np.ndarray:
    """Normalized commands ``(N, 4)`` = [throttle, roll, pitch, yaw] -> motor actions in [-1, 1]."""
    return np.clip(delta @ ALLOCATION.T, -1.0, 1.0)


class PIDTerm:
    """``u = kp e + ki integral(e dt) + kd d``, with ``d`` the derivative the caller measures
    (a rate sensor or a finite difference), for ``N`` vehicles at once.

    Anti-windup by clamping: the integral is kept where ``|ki * integral| <= INTEGRAL_LIMIT``.
    """

    def __init__(self, kp, ki, kd, n: int):
        self.kp, self.ki, self.kd = (np.broadcast_to(np.asarray(g, dtype=np.float64), (n,)) for g in (kp, ki, kd))
        self.integral = np.zeros(n)
        # Bound on the integral itself; infinite where ki == 0 (the term is off anyway).
        with np.errstate(divide="ignore"):
            self._bound = np.where(self.ki > 0.0, INTEGRAL_LIMIT / np.where(self.ki > 0.0, self.ki, 1.0), np.inf)

    def reset(self, index=slice(None)) -> None:
        self.integral[index] = 0.0

    def __call__(self, error: np.ndarray, derivative: np.ndarray, dt: float) -> np.ndarray:
        self.integral = np.clip(self.integral + error * dt, -self._bound, self._bound)
        return self.kp * error + self.ki * self.integral + self.kd * derivative


def tilt_setpoints(command_world_xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame horizontal commands ``(N, 2)`` -> (roll, pitch) setpoints (rad), rotated by
    yaw into the heading frame. Positive pitch accelerates forward (+x body), positive roll
    accelerates to the right (-y body, y pointing left). Clipped to +-30 degrees."""
    c, s = np.cos(yaw), np.sin(yaw)
    forward = c * command_world_xy[:, 0] + s * command_world_xy[:, 1]
    left = -s * command_world_xy[:, 0] + c * command_world_xy[:, 1]
    limit = MAX_TILT_SETPOINT_RAD
    return np.clip(-left, -limit, limit), np.clip(forward, -limit, limit)


@dataclass
class Estimate:
    """What the PIDs read from one observation (SPEC 3), per vehicle."""

    position: np.ndarray  # (N, 3) world (m): e + target
    velocity: np.ndarray  # (N, 3) world (m/s): R(phi, theta, psi) (u, v, w)
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray  # e_psi + target yaw
    rates: np.ndarray  # (N, 3) body p, q, r (rad/s)


def estimate(obs: np.ndarray, target_position: np.ndarray, target_yaw: np.ndarray) -> Estimate:
    obs = np.asarray(obs, dtype=np.float64)
    yaw = wrap_angles(obs[:, E_PSI] + target_yaw)
    euler = np.stack([obs[:, PHI], obs[:, THETA], yaw], axis=1)
    velocity = rotate_body_to_world(euler, obs[:, BODY_VEL])
    return Estimate(obs[:, E_POS] + target_position, velocity, obs[:, PHI], obs[:, THETA], yaw, obs[:, BODY_RATES])


class AttitudeLoop:
    """Roll and pitch PIDs (shared gains, D on the measured body rates) [paper 3.1]."""

    def __init__(self, kp, ki, kd, n: int):
        self.roll = PIDTerm(kp, ki, kd, n)
        self.pitch = PIDTerm(kp, ki, kd, n)

    def reset(self, index=slice(None)) -> None:
        self.roll.reset(index)
        self.pitch.reset(index)

    def __call__(self, roll_sp, pitch_sp, est: Estimate, dt: float) -> tuple[np.ndarray, np.ndarray]:
        roll_cmd = self.roll(roll_sp - est.roll, -est.rates[:, 0], dt)
        pitch_cmd = self.pitch(pitch_sp - est.pitch, -est.rates[:, 1], dt)
        return roll_cmd, pitch_cmd


class TrapezoidalTrajectory:
    """Straight line from ``start`` to ``goal`` in each coordinate with a trapezoidal speed
    profile: accelerate for ``r_t T_e``, cruise, decelerate for ``r_t T_e``; total ``T_e``
    [paper 3.1, SPEC 5]. Batch of ``N``; coordinates ``(N, K)``; ``T_e`` and ``r_t`` ``(N,)``."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, duration, rise_fraction):
        self.start = np.asarray(start, dtype=np.float64)
        self.delta = np.asarray(goal, dtype=np.float64) - self.start
        n = self.start.shape[0]
        self.duration = np.broadcast_to(np.asarray(duration, dtype=np.float64), (n,))[:, None].copy()
        self.rise = np.broadcast_to(np.asarray(rise_fraction, dtype=np.float64), (n,))[:, None] * self.duration
        # Cruise speed from the area of the trapezoid: delta = v_max (T_e - t_rise).
        self.cruise_speed = self.delta / (self.duration - self.rise)
        self.accel = np.where(self.rise > 0.0, self.cruise_speed / np.where(self.rise > 0.0, self.rise, 1.0), 0.0)

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at times ``t`` ``(N,)`` since the start."""
        t = np.clip(np.asarray(t, dtype=np.float64)[:, None], 0.0, self.duration)
        ta, te, v, accel = self.rise, self.duration, self.cruise_speed, self.accel
        rising = t < ta
        falling = t > te - ta
        s = np.where(rising, 0.5 * accel * t**2, np.where(falling, self.delta - 0.5 * accel * (te - t) ** 2, 0.5 * accel * ta**2 + v * (t - ta)))
        ds = np.where(rising, accel * t, np.where(falling, accel * (te - t), v))
        done = t >= te
        s = np.where(done, self.delta, s)
        ds = np.where(done, 0.0, ds)
        return self.start + s, ds
