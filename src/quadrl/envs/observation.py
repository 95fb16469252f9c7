"""The 12-value observation of SPEC.md section 3 and the per-step quantities the tasks score.

Observation layout (float32), named indices below:

=====  ===========  ======  ==================================================
index  name         unit    meaning
=====  ===========  ======  ==================================================
0-2    e_x/e_y/e_z  m       position minus target, world axes
3      e_psi        rad     wrap(yaw - target yaw), in [-pi, pi)
4      phi          rad     roll
5      theta        rad     pitch
6-8    u/v/w        m/s     body-frame velocity
9-11   p/q/r        rad/s   body angular rates
=====  ===========  ======  ==================================================

One numba kernel computes it from the simulator state together with the norms the reward and
the termination need, so an environment step costs one pass over the batch.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadrl.sim.state import POS, QUAT, RATES, STATE_SIZE, VEL

E_X, E_Y, E_Z, E_PSI, PHI, THETA, U, V, W, P, Q, R = range(12)
E_POS = slice(E_X, E_Z + 1)
ATTITUDE = slice(PHI, THETA + 1)
BODY_VEL = slice(U, W + 1)
BODY_RATES = slice(P, R + 1)
OBS_SIZE = 12
OBS_FLOAT_MAX = float(np.finfo(np.float32).max)
"""Observations are float32: a value beyond its range is as lost as NaN [derived: float32's largest finite value]."""
OBS_NAMES = ("e_x", "e_y", "e_z", "e_psi", "phi", "theta", "u", "v", "w", "p", "q", "r")
EULER_ERROR = (PHI, THETA, E_PSI)
"""Roll, pitch and the yaw error: the ZYX Euler angles relative to the target's heading, in
that order (``obs[:, EULER_ERROR]`` is ``(N, 3)``)."""
_X, _VX, _QW, _P = POS.start, VEL.start, QUAT.start, RATES.start
"""Where the simulator state's position, velocity, quaternion and body rates start (:mod:`quadrl.sim.state`)."""


@numba.njit(cache=True, inline="always", error_model="numpy")
def wrap_angle(a):
    """Wrap an angle (rad) to [-pi, pi) (inside the numba kernels; :func:`wrap_angles` outside)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angles(angle) -> np.ndarray:
    """:func:`wrap_angle` for NumPy arrays of any shape: angles (rad) wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(cache=True, error_model="numpy")
def _observe(state, target_pos, target_yaw, obs, err_norm, tilt_norm, yaw_err_abs, tilt_cos, max_abs_pos, finite):
    for i in range(state.shape[0]):
        px, py, pz = state[i, _X], state[i, _X + 1], state[i, _X + 2]
        vx, vy, vz = state[i, _VX], state[i, _VX + 1], state[i, _VX + 2]
        w, x, y, z = state[i, _QW], state[i, _QW + 1], state[i, _QW + 2], state[i, _QW + 3]
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        sinp = 2.0 * (w * y - z * x)
        sinp = min(1.0, max(-1.0, sinp))
        pitch = math.asin(sinp)
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        # Body velocity = R^T v, with R the body -> world rotation of q.
        r00 = 1.0 - 2.0 * (y * y + z * z)
        r01 = 2.0 * (x * y - w * z)
        r02 = 2.0 * (x * z + w * y)
        r10 = 2.0 * (x * y + w * z)
        r11 = 1.0 - 2.0 * (x * x + z * z)
        r12 = 2.0 * (y * z - w * x)
        r20 = 2.0 * (x * z - w * y)
        r21 = 2.0 * (y * z + w * x)
        r22 = 1.0 - 2.0 * (x * x + y * y)
        ex = px - target_pos[i, 0]
        ey = py - target_pos[i, 1]
        ez = pz - target_pos[i, 2]
        epsi = wrap_angle(yaw - target_yaw[i])
        obs[i, E_X] = ex
        obs[i, E_Y] = ey
        obs[i, E_Z] = ez
        obs[i, E_PSI] = epsi
        obs[i, PHI] = roll
        obs[i, THETA] = pitch
        obs[i, U] = r00 * vx + r10 * vy + r20 * vz
        obs[i, V] = r01 * vx + r11 * vy + r21 * vz
        obs[i, W] = r02 * vx + r12 * vy + r22 * vz
        obs[i, P] = state[i, _P]
        obs[i, Q] = state[i, _P + 1]
        obs[i, R] = state[i, _P + 2]
        err_norm[i] = math.sqrt(ex * ex + ey * ey + ez * ez)
        tilt_norm[i] = math.sqrt(roll * roll + pitch * pitch)
        yaw_err_abs[i] = abs(epsi)
        tilt_cos[i] = r22
        max_abs_pos[i] = max(abs(px), abs(py), abs(pz))
        # Finite, and within float32 (the observation's type): NaN fails every comparison.
        ok = True
        for j in range(STATE_SIZE):
            if not abs(state[i, j]) < OBS_FLOAT_MAX:
                ok = False
        for j in range(OBS_SIZE):
            if not abs(obs[i, j]) < OBS_FLOAT_MAX:
                ok = False
        finite[i] = 1.0 if ok else 0.0


class Measurement:
    """The true (noise-free) observation of a batch and the norms derived from it, refreshed in
    place by :meth:`update`. Float64; the environment casts what it returns to float32."""

    __slots__ = ("obs", "error_norm", "tilt_norm", "yaw_error_abs", "tilt_cos", "max_abs_position", "_finite")

    def __init__(self, n: int):
        self.obs = np.zeros((n, OBS_SIZE))
        self.error_norm = np.zeros(n)
        """``|e_pos|`` (m)."""
        self.tilt_norm = np.zeros(n)
        """``|(phi, theta)|`` (rad)."""
        self.yaw_error_abs = np.zeros(n)
        """``|e_psi|`` (rad)."""
        self.tilt_cos = np.zeros(n)
        """Cosine of the tilt of body z from world z; < 0 past 90 degrees."""
        self.max_abs_position = np.zeros(n)
        """``max(|x|, |y|, |z|)`` (m), for the box bounds."""
        self._finite = np.ones(n)

    @property
    def finite(self) -> np.ndarray:
        """``(N,)`` bool: the state and the observation are finite and within float32's range."""
        return self._finite > 0.5

    def any_non_finite(self) -> bool:
        return self._finite.min() < 0.5

    def update(self, state: np.ndarray, target_pos: np.ndarray, target_yaw: np.ndarray, index=None) -> None:
        """Recompute from ``state``: every vehicle, or only those at ``index`` (an index array)."""
        fields = (self.obs, self.error_norm, self.tilt_norm, self.yaw_error_abs, self.tilt_cos, self.max_abs_position, self._finite)
        if index is None:
            _observe(state, target_pos, target_yaw, *fields)
            return
        part = tuple(np.empty((len(index),) + f.shape[1:]) for f in fields)
        _observe(state[index], target_pos[index], target_yaw[index], *part)
        for whole, sub in zip(fields, part):
            whole[index] = sub


def clip_target_error(obs: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale the position error ``obs[:, E_POS]`` to length ``max_norm`` where it is longer
    (in place; returns ``obs``) [paper 4.2: learned controllers see the target at most 1 m away]."""
    e = obs[:, E_POS]
    norm = np.linalg.norm(e, axis=1)
    scale = np.where(norm > max_norm, max_norm / np.maximum(norm, 1e-12), 1.0)
    obs[:, E_POS] = e * scale[:, None]
    return obs
