"""The fast integrator against the reference (the paper's Euler-angle equations under SciPy's
VODE BDF), on random vehicles and commands (SPEC 1: the substep is chosen by this comparison)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadrl.sim import DEFAULT_SUBSTEP_S, ReferenceSimulator, fixed_vehicle, sample_vehicles
from quadrl.sim import state as st
from quadrl.sim.validation import attitude_error, fly_fast, fly_reference, max_errors, random_scenario

# Acceptance: what the tasks need (the 0.15 m / 0.15 rad waypoint tolerances are 1000x larger).
POSITION_TOL_M = 1e-4
ATTITUDE_TOL_RAD = 1e-4
# Regression guards: RK4 at the default substep (1/120 s when written) against VODE at rtol 1e-11
# measured 2.6e-9 m and 1.3e-10 rad on this scenario (benchmarks/integrator_convergence.py). Of
# that, 2.5e-9 m is the reference's own floor: the error stays 2.51e-9 m from 1/200 s down to
# 1/800 s. One RK4 step per control step gives 1.1e-7 m, model errors (a sign, an inertia term)
# far more: 3e-8 m is 10x above the measurement and catches both. Attitude is less sensitive to
# the substep here (3.7e-10 rad at one step per control step), so its guard, 1e-8 rad, only
# catches model errors.
REGRESSION_POS_M = 3e-8
REGRESSION_ATT_RAD = 1e-8


@pytest.fixture(scope="module")
def flights():
    scenario = random_scenario(20, 2.0, 1 / 40, seed=0)
    fast = fly_fast(scenario, DEFAULT_SUBSTEP_S)
    reference = fly_reference(scenario)  # rtol 1e-11, atol 1e-12: ~9 s
    return scenario, fast, reference


@pytest.mark.slow
def test_fast_matches_tight_reference(flights):
    scenario, fast, reference = flights
    assert fast.shape == reference.shape == (81, 20, 13)
    # The scenario is not trivial: the vehicles tilt and move.
    assert np.abs(reference[-1, :, st.POS] - reference[0, :, st.POS]).max() > 0.05
    assert attitude_error(reference[0, :, st.QUAT], reference[-1, :, st.QUAT]).max() > 0.05
    pos_err, att_err = max_errors(fast, reference)
    assert pos_err < POSITION_TOL_M, pos_err
    assert att_err < ATTITUDE_TOL_RAD, att_err
    assert pos_err < REGRESSION_POS_M, pos_err
    assert att_err < REGRESSION_ATT_RAD, att_err
    # Velocities and rates agree too (not only the integrated quantities).
    np.testing.assert_allclose(fast[..., st.VEL], reference[..., st.VEL], atol=1e-6)
    np.testing.assert_allclose(fast[..., st.RATES], reference[..., st.RATES], atol=1e-6)


@pytest.mark.slow
def test_comparison_resolves_more_than_default_vode_error(flights):
    """The fast integrator is closer to the tight reference than VODE at its default rtol 1e-6 is:
    the comparison measures the integrator, not the reference's own tolerance."""
    scenario, fast, reference = flights
    k = 5  # a subset keeps it cheap (~1 s)
    sub = dataclasses.replace(
        scenario,
        vehicles=scenario.vehicles.take(slice(0, k)),
        start_position=scenario.start_position[:k],
        start_euler=scenario.start_euler[:k],
        rpm=scenario.rpm[:, :k],
    )
    default = fly_reference(sub, rtol=1e-6)
    default_pos, default_att = max_errors(default, reference[:, :k])
    fast_pos, fast_att = max_errors(fast[:, :k], reference[:, :k])
    assert default_pos > 10 * fast_pos, (default_pos, fast_pos)
    assert default_att > 10 * fast_att, (default_att, fast_att)
    # And the default is still a fair reference for the acceptance tolerances above.
    assert default_pos < POSITION_TOL_M


def test_coarse_substep_is_detected():
    """One RK4 step per 40 Hz control step is measurably worse than the default: the comparison
    would catch a substep-count regression. Cheap: 2 vehicles, 1 s of the aggressive commands
    (spread 0.4), where one step per control step is ~100x worse than the default substep."""
    scenario = random_scenario(2, 1.0, 1 / 40, seed=1, spread=0.4)
    reference = fly_reference(scenario, rtol=1e-10)
    fine = max_errors(fly_fast(scenario, DEFAULT_SUBSTEP_S), reference)
    coarse = max_errors(fly_fast(scenario, 1 / 40), reference)
    assert coarse[0] > 20 * fine[0], (coarse, fine)
    assert fine[0] < 1e-6


def test_reference_hover_and_free_fall():
    v = fixed_vehicle()
    ref = ReferenceSimulator(v, 1 / 40, rtol=1e-10)
    ref.reset([0.0, 0.0, 1.0], euler=[0.0, 0.0, 0.4])
    for _ in range(40):
        ref.step(np.full(4, v.hover_rpm[0]))
    np.testing.assert_allclose(ref.as_fast_state()[st.POS], [0.0, 0.0, 1.0], atol=1e-9)
    ref.reset([0.0, 0.0, 1.0])
    for _ in range(40):
        ref.step(np.zeros(4))
    assert ref.as_fast_state()[2] == pytest.approx(1.0 - 0.5 * 9.81, rel=1e-8)
    assert ref.as_fast_state()[5] == pytest.approx(-9.81, rel=1e-8)


def test_reference_rejects_bad_input():
    with pytest.raises(ValueError, match="one vehicle"):
        ReferenceSimulator(sample_vehicles("training", 2, np.random.default_rng(0)), 1 / 40)
    ref = ReferenceSimulator(fixed_vehicle(), 1 / 40)
    ref.reset([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="rpm"):
        ref.step([5000.0, float("nan"), 5000.0, 5000.0])


def test_attitude_error_small_angles():
    # The atan2 form resolves 1e-10 rad, which the acceptance test relies on.
    q0 = st.euler_to_quaternion(np.array([0.1, -0.2, 0.3]))
    for angle in (1e-10, 1e-6, 0.3):
        q1 = st.euler_to_quaternion(np.array([0.1 + angle, -0.2, 0.3]))
        # Rotating roll by `angle` after yaw and pitch is a rotation by `angle` about body x.
        assert float(attitude_error(q0, q1)) == pytest.approx(angle, rel=1e-5)
        assert float(attitude_error(q0, -q1)) == pytest.approx(angle, rel=1e-5)  # q and -q agree
