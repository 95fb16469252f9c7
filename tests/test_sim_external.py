"""SPEC 10's additions to the physics: an external force on the centre of mass, per-motor
efficiency, agile inertia and the inertia scale; each against its closed form and against the
reference integrator (the paper's Euler equations under VODE)."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl.sim import DEFAULT_SUBSTEP_S, GRAVITY, ReferenceSimulator, Simulator, Vehicles, fixed_vehicle, sample_vehicles
from quadrl.sim import state as st
from quadrl.sim.dynamics import rotor_wrench
from quadrl.sim.validation import fly_fast, fly_reference, max_errors, random_scenario
from quadrl.sim.vehicle import YAW_DRAG_M, agile_inertia_diagonal, inertia_diagonal


def test_constant_force_on_hovering_vehicle_matches_closed_form():
    """SPEC 10: a hovering vehicle with wind mean (w, 0, 0) and hover motors moves x = w g t^2 / 2."""
    w, t_end, hz = 0.1, 2.0, 40
    vehicle = fixed_vehicle()
    sim = Simulator(vehicle, 1 / hz)
    sim.reset(position=[[0.0, 0.0, 0.0]])
    sim.force[:] = [w * vehicle.m[0] * GRAVITY, 0.0, 0.0]
    ref = ReferenceSimulator(vehicle, 1 / hz, rtol=1e-11, atol=1e-12)
    ref.reset([0.0, 0.0, 0.0])
    hover = np.full(4, vehicle.hover_rpm[0])
    for _ in range(int(t_end * hz)):
        sim.step(hover[None])
        ref.step(hover, sim.force[0])
    expected = w * GRAVITY * t_end**2 / 2.0  # 1.962 m
    assert sim.state[0, 0] == pytest.approx(expected, rel=1e-9)
    assert ref.as_fast_state()[0] == pytest.approx(expected, rel=1e-7)
    # Height and attitude untouched: the force is horizontal, the thrust balances gravity.
    assert abs(sim.state[0, 2]) < 1e-9 and abs(ref.as_fast_state()[2]) < 1e-7
    np.testing.assert_allclose(sim.state[0, st.QUAT], [1, 0, 0, 0], atol=1e-12)


def test_weak_motor_torque_matches_closed_form():
    """One motor at efficiency e: its thrust and yaw reaction scale by e, so at hover speed motor 1
    gives roll torque L (e - 1) T and yaw torque b (e - 1) T."""
    k_T, arm, rpm, e = 2e-8, 0.3, 5000.0, 0.7
    thrust = k_T * rpm**2
    force, tx, ty, tz = rotor_wrench(k_T, arm, rpm, rpm, rpm, rpm, e, 1.0, 1.0, 1.0)
    assert force == pytest.approx((3 + e) * thrust, rel=1e-15)
    assert tx == pytest.approx(arm * (e - 1.0) * thrust, rel=1e-12)
    assert ty == 0.0
    assert tz == pytest.approx(YAW_DRAG_M * (e - 1.0) * thrust, rel=1e-12)
    # In the simulator: the initial angular acceleration is that torque over the inertia.
    vehicle = fixed_vehicle()
    dt = 1e-4
    sim = Simulator(vehicle, dt, max_substep=dt)
    sim.reset(position=[[0.0, 0.0, 0.0]])
    sim.efficiency[0, 0] = e
    hover = vehicle.hover_rpm[0]
    sim.step(np.full((1, 4), hover))
    t_hover = vehicle.thrust_coeff[0] * hover**2
    ixx, _, izz = vehicle.inertia[0]
    assert sim.state[0, 10] / dt == pytest.approx(vehicle.L[0] * (e - 1.0) * t_hover / ixx, rel=1e-6)
    assert sim.state[0, 12] / dt == pytest.approx(YAW_DRAG_M * (e - 1.0) * t_hover / izz, rel=1e-6)


def test_unit_efficiency_and_zero_force_are_the_paper_model_bit_for_bit():
    scenario = random_scenario(8, 1.0, 1 / 40, seed=3)
    plain = fly_fast(scenario, DEFAULT_SUBSTEP_S)
    sim = Simulator(scenario.vehicles, scenario.control_dt)
    sim.reset(position=scenario.start_position, euler=scenario.start_euler)
    sim.force[:] = 0.0
    sim.efficiency[:] = 1.0
    for k, rpm in enumerate(scenario.rpm):
        sim.step(rpm)
    np.testing.assert_array_equal(sim.state, plain[-1])


@pytest.mark.slow
def test_fast_matches_reference_with_force_and_efficiency():
    scenario = random_scenario(6, 2.0, 1 / 40, seed=1, effects=True)
    fast = fly_fast(scenario, DEFAULT_SUBSTEP_S)
    reference = fly_reference(scenario)
    # The effects matter: without them the flights end far apart.
    assert np.abs(fast[-1, :, st.POS] - fly_fast(random_scenario(6, 2.0, 1 / 40, seed=1), DEFAULT_SUBSTEP_S)[-1, :, st.POS]).max() > 0.05
    pos_err, att_err = max_errors(fast, reference)
    assert pos_err < 1e-7, pos_err
    assert att_err < 1e-7, att_err


@pytest.mark.slow
def test_agile_vehicles_match_reference_at_100_hz():
    """Agile vehicles turn up to 30x faster; at 100 Hz (two 5 ms substeps) RK4 still agrees with
    the tight reference far below the tasks' tolerances."""
    scenario = random_scenario(6, 1.0, 1 / 100, seed=2, vehicles="agile", spread=0.02)
    fast = fly_fast(scenario, DEFAULT_SUBSTEP_S)
    reference = fly_reference(scenario)
    assert np.abs(fast[:, :, st.RATES]).max() > 0.5  # they do turn
    pos_err, att_err = max_errors(fast, reference)
    assert pos_err < 1e-5, pos_err
    assert att_err < 1e-5, att_err


def test_agile_inertia_is_beards_formula_with_separate_masses():
    m, f, r, L = 1.0, 0.2, 0.1, 0.3
    v = Vehicles(10.0, r, L, m, motor_fraction=f)
    hub, motors = (1 - f) * m, f * m
    expected = [0.4 * hub * r**2 + motors * L**2 / 2, 0.4 * hub * r**2 + motors * L**2 / 2, 0.4 * hub * r**2 + motors * L**2]
    np.testing.assert_allclose(v.inertia[0], expected, rtol=1e-15)
    np.testing.assert_allclose(agile_inertia_diagonal(np.array([m]), np.array([motors]), np.array([r]), np.array([L]))[0], expected)
    # A payload joins the hub: the motors keep their mass.
    v.update(0, m=1.3 * m, r=r + 0.1)
    hub = 1.3 * m - motors
    assert v.inertia[0, 2] == pytest.approx(0.4 * hub * (r + 0.1) ** 2 + motors * L**2, rel=1e-14)
    assert v.agile[0] and v.motor_fraction[0] == pytest.approx(f / 1.3)


def test_agile_sets_are_in_the_real_range_and_paper_sets_are_not():
    rng = np.random.default_rng(0)
    agile = sample_vehicles("agile", 2000, rng).torque_to_inertia()
    paper = sample_vehicles("training", 2000, rng).torque_to_inertia()
    assert 40 <= agile.min() and agile.max() <= 1200  # SPEC 10: real vehicles sit at 40-1200 rad/s^2
    assert paper.max() < 45


def test_inertia_scale_multiplies_every_term():
    v = Vehicles([10.0, 8.0], 0.1, 0.3, 1.0, inertia_scale=[1.0, 0.25])
    base = inertia_diagonal(np.array([1.0]), np.array([0.1]), np.array([0.3]))[0]
    np.testing.assert_array_equal(v.inertia[0], base)
    np.testing.assert_allclose(v.inertia[1], 0.25 * base, rtol=1e-15)
    v.update(1, inertia_scale=2.0)
    np.testing.assert_allclose(v.inertia[1], 2.0 * base, rtol=1e-15)


@pytest.mark.parametrize("kwargs, needle", [
    ({"motor_fraction": 0.0}, "motor mass fraction"),
    ({"motor_fraction": 1.0}, "motor mass fraction"),
    ({"inertia_scale": 0.0}, "inertia_scale"),
    ({"inertia_scale": np.inf}, "inertia_scale"),
])
def test_bad_vehicle_extras_are_refused(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        Vehicles(10.0, 0.1, 0.3, 1.2, **kwargs)
