"""The quadrotor's equations of motion, written once, and the fast batched integrator.

:func:`rotor_wrench` (rotor speeds -> body thrust and torque) is the one statement of the paper's
propeller law and plus-shape geometry; both the fast integrator and the reference integrator
(:mod:`quadrl.sim.reference`) call it. :func:`integrate` advances ``N`` vehicles over one control
step with commands held constant, by classic fourth-order Runge-Kutta on ``n_substeps`` equal
substeps, renormalizing the quaternion after each substep.

Beyond the paper's model (SPEC 10) the integrator takes two more inputs beside the commands,
both held over the control step: an external force on the centre of mass in the world frame
(wind), and a per-motor efficiency that scales each rotor's thrust and yaw reaction (a weak or
damaged motor). With zero force and unit efficiencies the arithmetic is exactly the paper
model's (adding 0.0 and multiplying by 1.0 are exact), so its results stay bit-for-bit the same.

Compiled with numba's NumPy error model: a vehicle whose state blows up (a division by a zero
quaternion norm) turns NaN, which the environments end as a ``non_finite`` failure, instead of
raising for the whole batch.

Written for numba because the per-vehicle work is a few hundred flops: NumPy's per-call
overhead would dominate at the batch sizes of a single Gymnasium environment (N = 1).
"""

from __future__ import annotations

import numba
import numpy as np

from quadrl.parallel import parallel_chunks
from quadrl.sim.vehicle import GRAVITY, YAW_DRAG_M


@numba.njit(cache=True, inline="always", error_model="numpy")
def rotor_wrench(k_T, arm, rpm1, rpm2, rpm3, rpm4, e1=1.0, e2=1.0, e3=1.0, e4=1.0):
    """Body-frame collective thrust and torques of the plus-shaped quadrotor (SPEC 1).

    ``T_i = e_i * k_T * Omega_i^2`` [paper Eq. thrust; ``e_i`` the motor efficiency of SPEC 10,
    1 in the paper's model]; motor 1 on +y, 2 on -x, 3 on -y, 4 on +x
    (the arm positions for which r_i x (0, 0, T_i) gives these torques in the body frame x forward,
    y left, z up);
    ``F = sum T_i`` along body z, ``tau = (L (T1 - T3), L (T2 - T4), b (T1 - T2 + T3 - T4))``.
    Returns ``(F, tau_x, tau_y, tau_z)`` in N and N m.
    """
    t1 = e1 * k_T * rpm1 * rpm1
    t2 = e2 * k_T * rpm2 * rpm2
    t3 = e3 * k_T * rpm3 * rpm3
    t4 = e4 * k_T * rpm4 * rpm4
    return (
        t1 + t2 + t3 + t4,
        arm * (t1 - t3),
        arm * (t2 - t4),
        YAW_DRAG_M * (t1 - t2 + t3 - t4),
    )


@numba.njit(cache=True, inline="always", error_model="numpy")
def _derivative(s, out, accel_per_thrust, ax, ay, az, tx, ty, tz, ixx, iyy, izz):
    """Time derivative of the 13-value state ``s`` (see :mod:`quadrl.sim.state`) into ``out``.

    ``accel_per_thrust`` is ``F / m``, ``(ax, ay, az)`` the external force over the mass (world
    frame); both and the torques are constant over the control step.
    p' = v;  v' = R e_z F/m + F_ext/m + g;  q' = q (x) (0, omega) / 2;  I omega' = tau - omega x I omega.
    """
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    wx, wy, wz = s[10], s[11], s[12]
    out[0] = s[3]
    out[1] = s[4]
    out[2] = s[5]
    out[3] = 2.0 * (qx * qz + qw * qy) * accel_per_thrust + ax
    out[4] = 2.0 * (qy * qz - qw * qx) * accel_per_thrust + ay
    out[5] = (1.0 - 2.0 * (qx * qx + qy * qy)) * accel_per_thrust - GRAVITY + az
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    out[10] = (tx - (izz - iyy) * wy * wz) / ixx
    out[11] = (ty - (ixx - izz) * wz * wx) / iyy
    out[12] = (tz - (iyy - ixx) * wx * wy) / izz


@numba.njit(cache=True, inline="always", error_model="numpy")
def _advance_vehicle(state, i, rpm, mass, arm, k_T, inertia, force, efficiency, h, n_substeps, y, tmp, k1, k2, k3, k4):
    """RK4 over ``n_substeps`` substeps of length ``h`` for vehicle ``i``, in place."""
    thrust, tx, ty, tz = rotor_wrench(k_T[i], arm[i], rpm[i, 0], rpm[i, 1], rpm[i, 2], rpm[i, 3],
                                      efficiency[i, 0], efficiency[i, 1], efficiency[i, 2], efficiency[i, 3])
    a = thrust / mass[i]
    ax, ay, az = force[i, 0] / mass[i], force[i, 1] / mass[i], force[i, 2] / mass[i]
    ixx, iyy, izz = inertia[i, 0], inertia[i, 1], inertia[i, 2]
    for j in range(13):
        y[j] = state[i, j]
    for _ in range(n_substeps):
        _derivative(y, k1, a, ax, ay, az, tx, ty, tz, ixx, iyy, izz)
        for j in range(13):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        _derivative(tmp, k2, a, ax, ay, az, tx, ty, tz, ixx, iyy, izz)
        for j in range(13):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        _derivative(tmp, k3, a, ax, ay, az, tx, ty, tz, ixx, iyy, izz)
        for j in range(13):
            tmp[j] = y[j] + h * k3[j]
        _derivative(tmp, k4, a, ax, ay, az, tx, ty, tz, ixx, iyy, izz)
        for j in range(13):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        norm = np.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        for j in range(6, 10):
            y[j] /= norm
    for j in range(13):
        state[i, j] = y[j]


@numba.njit(cache=True, error_model="numpy")
def _integrate_range(state, rpm, mass, arm, k_T, inertia, force, efficiency, dt, n_substeps, start, stop):
    h = dt / n_substeps
    work = np.empty((6, 13))
    for i in range(start, stop):
        _advance_vehicle(state, i, rpm, mass, arm, k_T, inertia, force, efficiency, h, n_substeps,
                         work[0], work[1], work[2], work[3], work[4], work[5])


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _integrate_parallel(state, rpm, mass, arm, k_T, inertia, force, efficiency, dt, n_substeps, chunks):
    # Vehicles are independent, so splitting the batch into chunks changes no number.
    n = state.shape[0]
    size = (n + chunks - 1) // chunks
    for c in numba.prange(chunks):
        _integrate_range(state, rpm, mass, arm, k_T, inertia, force, efficiency, dt, n_substeps,
                         c * size, min(n, (c + 1) * size))


def integrate(state: np.ndarray, rpm: np.ndarray, vehicles, dt: float, n_substeps: int,
              force: np.ndarray | None = None, efficiency: np.ndarray | None = None) -> None:
    """Advance ``state`` ``(N, 13)`` in place by ``dt`` seconds with rotor speeds ``rpm``
    ``(N, 4)`` (already saturated) held constant, using ``n_substeps`` RK4 substeps.

    ``vehicles`` is a :class:`~quadrl.sim.vehicle.Vehicles` batch of the same ``N``; its current
    mass, arm, thrust coefficient and inertia are read at every call. ``force`` ``(N, 3)`` is an
    external force (N) on each centre of mass, world frame; ``efficiency`` ``(N, 4)`` scales each
    rotor's thrust and yaw reaction (SPEC 10). Both default to the paper's model (none, all 1).
    Large batches are split over the threads of :func:`quadrl.parallel.sim_threads`.
    """
    n = state.shape[0]
    if force is None:
        force = np.zeros((n, 3))
    if efficiency is None:
        efficiency = np.ones((n, 4))
    args = (state, rpm, vehicles.m, vehicles.L, vehicles.thrust_coeff, vehicles.inertia, force, efficiency,
            float(dt), int(n_substeps))
    threads = parallel_chunks(n)
    if threads > 1:
        _integrate_parallel(*args, threads)
    else:
        _integrate_range(*args, 0, n)
