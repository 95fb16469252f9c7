"""The reference integrator: the paper's own method, one vehicle at a time.

The paper integrates its Euler-angle equations of motion [paper Eq. model_complete] with SciPy's
VODE (BDF, up to 500 internal steps), re-initialised at every control step:

    nu'    = -omega x nu + R^T g + F/m         (body-frame velocity)
    omega' = I^-1 (tau - omega x I omega)
    p'     = R nu
    Phi'   = S(Phi) omega                       (ZYX Euler angles)

This is an independent statement of the rigid-body motion (other frame, other attitude
representation, other integrator) used to validate :mod:`quadrl.sim.dynamics`; the rotor forces
come from the same :func:`~quadrl.sim.dynamics.rotor_wrench`. It is slow (about 500 control
steps/s) and singular at 90 degrees of pitch; nothing trains on it.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import ode

from quadrl._checks import check_finite
from quadrl.sim import state as st
from quadrl.sim.dynamics import rotor_wrench
from quadrl.sim.motors import saturate_rpm
from quadrl.sim.vehicle import GRAVITY, Vehicles

# Paper-form state: [nu (3), omega (3), p (3), Phi = (roll, pitch, yaw) (3)].
NU = slice(0, 3)
OMEGA = slice(3, 6)
P = slice(6, 9)
PHI = slice(9, 12)


def paper_rhs(t, y, mass, inertia, wrench, external_force=(0.0, 0.0, 0.0)):
    """Right-hand side of the paper's equations for one vehicle; ``wrench = (F, tau_x, tau_y, tau_z)``,
    ``external_force`` a world-frame force (N) on the centre of mass (SPEC 10's wind)."""
    nu, omega, phi = y[NU], y[OMEGA], y[PHI]
    rot = st.euler_to_matrix(phi)
    force = np.array([0.0, 0.0, wrench[0]]) + rot.T @ np.asarray(external_force, dtype=np.float64)
    torque = np.asarray(wrench[1:])
    dnu = -np.cross(omega, nu) + rot.T @ np.array([0.0, 0.0, -GRAVITY]) + force / mass
    domega = (torque - np.cross(omega, inertia * omega)) / inertia
    dp = rot @ nu
    dphi = st.euler_rates(phi[0], phi[1], omega)  # Phi' = S(phi, theta) omega
    return np.concatenate([dnu, domega, dp, dphi])


class ReferenceSimulator:
    """One vehicle integrated as the paper does. ``rtol``/``atol`` default to VODE's own;
    tighten them for validation."""

    def __init__(self, vehicle: Vehicles, control_dt: float, *, rtol: float = 1e-6, atol: float = 1e-12, nsteps: int = 500):
        if len(vehicle) != 1:
            raise ValueError(f"the reference integrator flies one vehicle at a time, got {len(vehicle)}")
        self.vehicle = vehicle
        self.control_dt = float(control_dt)
        self.rtol, self.atol, self.nsteps = rtol, atol, nsteps
        self.y = np.zeros(12)

    def reset(self, position, euler=(0.0, 0.0, 0.0), body_velocity=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)) -> None:
        self.y = np.concatenate([body_velocity, rates, position, euler]).astype(np.float64)

    def step(self, rpm, force=(0.0, 0.0, 0.0), efficiency=(1.0, 1.0, 1.0, 1.0)) -> np.ndarray:
        """One control step with ``rpm`` held, an external world-frame ``force`` (N) and per-motor
        ``efficiency`` (SPEC 10; defaults: the paper's model)."""
        rpm = saturate_rpm(np.asarray(rpm, dtype=np.float64).reshape(4))
        check_finite("rpm", rpm)
        force = np.asarray(force, dtype=np.float64).reshape(3)
        efficiency = np.asarray(efficiency, dtype=np.float64).reshape(4)
        check_finite("force", force)
        check_finite("efficiency", efficiency)
        v = self.vehicle
        wrench = rotor_wrench(v.thrust_coeff[0], v.L[0], *rpm, *efficiency)
        solver = ode(paper_rhs).set_integrator("vode", method="bdf", nsteps=self.nsteps, rtol=self.rtol, atol=self.atol)
        solver.set_initial_value(self.y, 0.0).set_f_params(v.m[0], v.inertia[0], wrench, force)
        self.y = solver.integrate(self.control_dt)
        if not solver.successful():
            raise RuntimeError(f"VODE failed with return code {solver.get_return_code()}")
        return self.y

    def as_fast_state(self) -> np.ndarray:
        """The current state in the fast simulator's layout, ``(13,)``."""
        rot = st.euler_to_matrix(self.y[PHI])
        return st.make_state(self.y[P], self.y[PHI], rot @ self.y[NU], self.y[OMEGA])[0]
