"""Comparison of the fast integrator with the reference integrator (SPEC 1: the substep is
chosen by a convergence test). Used by the tests and by ``benchmarks/integrator_convergence.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadrl.sim import state as st
from quadrl.sim.reference import ReferenceSimulator
from quadrl.sim.simulator import Simulator
from quadrl.sim.vehicle import GRAVITY, HOVER_RPM_FIXED, Vehicles, sample_vehicles

COMMAND_SPREAD = 0.1
"""Half-width of the random normalized command around each vehicle's hover [chosen]: about
+-530 RPM, enough to tilt and translate the vehicle visibly in 2 s without leaving the region
where the reference's Euler angles are well defined."""


@dataclass(frozen=True)
class Scenario:
    """Random vehicles, near-hover starts and per-control-step random commands."""

    vehicles: Vehicles
    start_position: np.ndarray  # (N, 3)
    start_euler: np.ndarray  # (N, 3)
    rpm: np.ndarray  # (steps, N, 4)
    control_dt: float
    force: np.ndarray | None = None  # (steps, N, 3) world-frame external force (N), SPEC 10
    efficiency: np.ndarray | None = None  # (N, 4) per-motor efficiency, SPEC 10


def random_scenario(n_vehicles: int, duration_s: float, control_dt: float, seed: int, spread: float = COMMAND_SPREAD,
                    vehicles: str = "training", effects: bool = False) -> Scenario:
    """Random vehicles of the named set, near-hover starts and random commands; with ``effects``,
    also a random external force (up to 0.3 of each vehicle's weight per axis, new every control
    step) and random motor efficiencies in [0.5, 1]."""
    rng = np.random.default_rng(seed)
    vehicles = sample_vehicles(vehicles, n_vehicles, rng)
    steps = int(round(duration_s / control_dt))
    start_position = rng.uniform(-1.0, 1.0, (n_vehicles, 3))
    start_euler = rng.uniform(-0.05, 0.05, (n_vehicles, 3))
    hover = vehicles.hover_rpm[None, :, None]
    rpm = hover + HOVER_RPM_FIXED * rng.uniform(-spread, spread, (steps, n_vehicles, 4))
    if not effects:
        return Scenario(vehicles, start_position, start_euler, rpm, control_dt)
    weight = vehicles.m[None, :, None] * GRAVITY
    force = weight * rng.uniform(-0.3, 0.3, (steps, n_vehicles, 3))
    efficiency = rng.uniform(0.5, 1.0, (n_vehicles, 4))
    return Scenario(vehicles, start_position, start_euler, rpm, control_dt, force, efficiency)


def fly_fast(scenario: Scenario, max_substep: float) -> np.ndarray:
    """States ``(steps + 1, N, 13)`` of the fast simulator."""
    sim = Simulator(scenario.vehicles, scenario.control_dt, max_substep)
    sim.reset(position=scenario.start_position, euler=scenario.start_euler)
    if scenario.efficiency is not None:
        sim.efficiency[:] = scenario.efficiency
    out = [sim.state.copy()]
    for k, rpm in enumerate(scenario.rpm):
        if scenario.force is not None:
            sim.force[:] = scenario.force[k]
        out.append(sim.step(rpm).copy())
    return np.stack(out)


def fly_reference(scenario: Scenario, rtol: float = 1e-11, atol: float = 1e-12) -> np.ndarray:
    """States ``(steps + 1, N, 13)`` of the reference integrator, in the fast layout."""
    n = len(scenario.vehicles)
    out = np.empty((scenario.rpm.shape[0] + 1, n, st.STATE_SIZE))
    for i in range(n):
        ref = ReferenceSimulator(scenario.vehicles.take(i), scenario.control_dt, rtol=rtol, atol=atol)
        ref.reset(scenario.start_position[i], scenario.start_euler[i])
        out[0, i] = ref.as_fast_state()
        efficiency = (1.0, 1.0, 1.0, 1.0) if scenario.efficiency is None else scenario.efficiency[i]
        for k, rpm in enumerate(scenario.rpm[:, i]):
            force = (0.0, 0.0, 0.0) if scenario.force is None else scenario.force[k, i]
            ref.step(rpm, force, efficiency)
            out[k + 1, i] = ref.as_fast_state()
    return out


def attitude_error(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between two attitudes given as unit quaternions
    (``atan2`` form: accurate for tiny angles, where ``arccos`` of the dot product is not)."""
    wa, va = quat_a[..., :1], quat_a[..., 1:]
    wb, vb = quat_b[..., :1], quat_b[..., 1:]
    # Relative rotation conj(a) * b.
    w = np.sum(quat_a * quat_b, axis=-1)
    v = wa * vb - wb * va - np.cross(va, vb)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def max_errors(fast: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """Largest position error (m) and attitude error (rad) over all steps and vehicles."""
    pos = np.linalg.norm(fast[..., st.POS] - reference[..., st.POS], axis=-1).max()
    att = attitude_error(fast[..., st.QUAT], reference[..., st.QUAT]).max()
    return float(pos), float(att)
