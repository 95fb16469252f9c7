"""The stateful shell around the pure integrator: ``N`` vehicles, their states, one control step
at a time.

>>> from quadrl.sim import Simulator, fixed_vehicle
>>> sim = Simulator(fixed_vehicle(), control_dt=1 / 40)
>>> sim.reset(position=[[0.0, 0.0, 1.0]])
>>> state = sim.step([[5323.0] * 4])        # hovers
"""

from __future__ import annotations

import math

import numpy as np

from quadrl._checks import check_finite, check_shape
from quadrl.sim import state as st
from quadrl.sim.dynamics import integrate
from quadrl.sim.motors import saturate_rpm
from quadrl.sim.vehicle import MAX_RPM, Vehicles

DEFAULT_SUBSTEP_S = 1.0 / 120.0
"""Longest RK4 substep (s) [chosen by the convergence test against the reference integrator
(:mod:`quadrl.sim.reference`): benchmarks/integrator_convergence.py measures the error at each
substep (its table is README's "Integrator validation") and tests/test_sim_reference.py guards
it; the largest substep whose error stays within a few nanometres of the tightly toleranced
reference, also under aggressive commands; 3 substeps per 40 Hz control step, 6 per 20 Hz step]."""


def substeps_for(control_dt: float, max_substep: float = DEFAULT_SUBSTEP_S) -> int:
    """The number of equal substeps of at most ``max_substep`` seconds in ``control_dt``."""
    if not (math.isfinite(control_dt) and control_dt > 0.0):
        raise ValueError(f"control_dt = {control_dt!r} s must be finite and > 0")
    if not (math.isfinite(max_substep) and max_substep > 0.0):
        raise ValueError(f"max_substep = {max_substep!r} s must be finite and > 0")
    return max(1, math.ceil(control_dt / max_substep - 1e-9))


class Simulator:
    """``N`` quadrotors flown together. ``state`` is ``(N, 13)`` float64 (layout in
    :mod:`quadrl.sim.state`); ``vehicles`` may be changed in place between steps
    (:meth:`Vehicles.update`), e.g. for a payload pick-up.

    :meth:`step` takes rotor speeds in RPM, ``(N, 4)``. Out-of-range finite speeds are clipped to
    ``[0, motor_cap]`` (motor saturation); non-finite ones raise ``ValueError``.

    Three per-vehicle inputs beside the commands, for the disturbance effects of SPEC 10, read at
    every step and changed in place by whoever drives the simulator: ``motor_cap`` ``(N,)`` RPM
    (default the paper's 10646), ``force`` ``(N, 3)`` N on the centre of mass, world frame
    (default 0), ``efficiency`` ``(N, 4)`` per-motor thrust factor (default 1).
    """

    def __init__(self, vehicles: Vehicles, control_dt: float, max_substep: float = DEFAULT_SUBSTEP_S):
        if not isinstance(vehicles, Vehicles):
            raise TypeError(f"vehicles must be a quadrl.sim.Vehicles batch, got {type(vehicles).__name__}")
        self.vehicles = vehicles
        self.control_dt = float(control_dt)
        self.n_substeps = substeps_for(self.control_dt, max_substep)
        self.state = st.make_state(np.zeros((len(vehicles), 3)))
        self.time = np.zeros(len(vehicles))
        self.motor_cap = np.full(len(vehicles), MAX_RPM)
        self.capped = False
        """Whether ``motor_cap`` is in use (set by whoever writes it)."""
        self.force = np.zeros((len(vehicles), 3))
        self.efficiency = np.ones((len(vehicles), 4))

    @property
    def n(self) -> int:
        return len(self.vehicles)

    def reset(self, index=slice(None), *, position, euler=None, velocity=None, rates=None) -> None:
        """Place the vehicles at ``index`` at rest (or at the given velocities and rates)."""
        idx = np.arange(self.n)[index]
        new = st.make_state(np.broadcast_to(position, (np.size(idx), 3)), euler, velocity, rates)
        check_finite("initial state", new)
        self.state[idx] = new
        self.time[idx] = 0.0

    def step(self, rpm) -> np.ndarray:
        """Advance every vehicle by one control step with ``rpm`` held; returns ``state`` (a view
        of the simulator's own array: copy it to keep it)."""
        rpm = np.asarray(rpm, dtype=np.float64)
        check_shape("rpm", rpm, (self.n, 4))
        check_finite("rpm", rpm)
        # The paper's cap is one number; a per-vehicle cap (the rpm_max effect) only when set.
        rpm = saturate_rpm(rpm, self.motor_cap[:, None] if self.capped else MAX_RPM)
        integrate(self.state, np.ascontiguousarray(rpm), self.vehicles, self.control_dt, self.n_substeps, self.force, self.efficiency)
        self.time += self.control_dt
        return self.state

    # Sensor views: what a flight computer reports, derived from the state.
    def euler(self) -> np.ndarray:
        return st.quaternion_to_euler(self.state[:, st.QUAT])

    def body_velocity(self) -> np.ndarray:
        return st.body_velocity(self.state)

    def position(self) -> np.ndarray:
        return self.state[:, st.POS]

    def rates(self) -> np.ndarray:
        return self.state[:, st.RATES]
