"""The rigid-body state of the fast simulator and conversions to what sensors report.

State of one vehicle, 13 float64 (named slices below, never bare indices):

===========  =======  ===============================================================
slice        size     meaning
===========  =======  ===============================================================
``POS``      3        position in the world frame (m); world z up, gravity (0, 0, -g)
``VEL``      3        velocity in the world frame (m/s)
``QUAT``     4        attitude, unit quaternion (w, x, y, z), body -> world
``RATES``    3        body angular rates p, q, r (rad/s); body x forward, y left, z up
===========  =======  ===============================================================

Keeping attitude as a quaternion avoids gimbal lock; Euler angles (ZYX: roll, pitch, yaw) are
only ever reported.
"""

from __future__ import annotations

import numpy as np

POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
RATES = slice(10, 13)
STATE_SIZE = 13


def euler_to_quaternion(euler: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(..., 3)`` = (roll, pitch, yaw) in rad to unit quaternions ``(..., 4)``."""
    euler = np.asarray(euler, dtype=np.float64)
    half = 0.5 * euler
    cr, cp, cy = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sr, sp, sy = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quaternion_to_euler(quat: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` to ZYX Euler angles ``(..., 3)``: roll and yaw in
    [-pi, pi], pitch in [-pi/2, pi/2]."""
    w, x, y, z = (quat[..., i] for i in range(4))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quaternion_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` (body -> world) of unit quaternions ``(..., 4)``."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def euler_to_matrix(euler: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(..., 3)`` to rotation matrices ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    return quaternion_to_matrix(euler_to_quaternion(euler))


def rotate_body_to_world(euler: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``R(roll, pitch, yaw) @ v`` for ``(N, 3)`` Euler angles and body vectors, with the ZYX
    matrix written out (the PIDs call this every step; it skips building quaternions)."""
    cr, cp, cy = np.cos(euler[:, 0]), np.cos(euler[:, 1]), np.cos(euler[:, 2])
    sr, sp, sy = np.sin(euler[:, 0]), np.sin(euler[:, 1]), np.sin(euler[:, 2])
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    return np.stack(
        [
            cy * cp * x + (cy * sp * sr - sy * cr) * y + (cy * sp * cr + sy * sr) * z,
            sy * cp * x + (sy * sp * sr + cy * cr) * y + (sy * sp * cr - cy * sr) * z,
            -sp * x + cp * sr * y + cp * cr * z,
        ],
        axis=1,
    )


def euler_rates(roll, pitch, rates, min_cos_pitch: float | None = None) -> np.ndarray:
    """ZYX Euler-angle rates ``(roll', pitch', yaw')`` ``(..., 3)`` of body rates ``rates``
    ``(..., 3)`` = (p, q, r) at ``roll`` and ``pitch`` ``(...)`` (rad): with
    ``h = q sin(roll) + r cos(roll)``, ``roll' = p + h tan(pitch)``,
    ``pitch' = q cos(roll) - r sin(roll)``, ``yaw' = h / cos(pitch)``. Singular at pitch +-90
    degrees: ``min_cos_pitch`` floors ``cos(pitch)`` there (None: no floor)."""
    rates = np.asarray(rates, dtype=np.float64)
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    sr, cr = np.sin(roll), np.cos(roll)
    cp = np.cos(pitch) if min_cos_pitch is None else np.maximum(np.cos(pitch), min_cos_pitch)
    h = q * sr + r * cr
    return np.stack([p + h * np.sin(pitch) / cp, q * cr - r * sr, h / cp], axis=-1)


def body_velocity(state: np.ndarray) -> np.ndarray:
    """Body-frame velocity ``(u, v, w)`` (m/s), ``(N, 3)``: ``R^T v_world``."""
    rot = quaternion_to_matrix(state[..., QUAT])
    return np.einsum("...ji,...j->...i", rot, state[..., VEL])


def tilt_cosine(state: np.ndarray) -> np.ndarray:
    """Cosine of the angle between body z and world z (``R_33``); negative past 90 degrees of tilt."""
    x, y = state[..., QUAT.start + 1], state[..., QUAT.start + 2]
    return 1.0 - 2.0 * (x * x + y * y)


def make_state(position, euler=None, velocity=None, rates=None) -> np.ndarray:
    """Build states ``(N, 13)`` from positions ``(N, 3)`` and optional Euler angles, world
    velocities and body rates (zeros where omitted)."""
    position = np.atleast_2d(np.asarray(position, dtype=np.float64))
    n = position.shape[0]
    state = np.zeros((n, STATE_SIZE))
    state[:, POS] = position
    state[:, QUAT] = euler_to_quaternion(np.zeros((n, 3)) if euler is None else np.atleast_2d(euler))
    if velocity is not None:
        state[:, VEL] = velocity
    if rates is not None:
        state[:, RATES] = rates
    return state
