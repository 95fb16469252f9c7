"""Vehicle parameters, derived quantities, validation and the parameter distributions (SPEC 1-2).

The SPEC numbers are written out literally here (not read back from ``quadrl.sim.vehicle``), so a
wrong constant or bound in the code fails these tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadrl.sim import (
    DISTRIBUTIONS,
    GRAVITY,
    HOVER_RPM_FIXED,
    MAX_RPM,
    Vehicles,
    fixed_vehicle,
    get_distribution,
    sample_vehicles,
)
from quadrl.sim.vehicle import PROP_PITCH_IN, inertia_diagonal, thrust_coefficient

# SPEC 2, column by column: d range, then (lo, hi) of r, L, m as functions of d.
SPEC_SETS = {
    "training": dict(
        d=(6.0, 12.0),
        r=lambda d: (0.05 + 0 * d, 0.15 + 0 * d),
        L=lambda d: (0.0167 * d + 0.05, 0.0334 * d + 0.05),
        m=lambda d: (0.1 * d - 0.3, 0.265 * d - 0.9),
    ),
    "fixed": dict(
        d=(10.0, 10.0),
        r=lambda d: (0.10 + 0 * d, 0.10 + 0 * d),
        L=lambda d: (0.30 + 0 * d, 0.30 + 0 * d),
        m=lambda d: (1.2 + 0 * d, 1.2 + 0 * d),
    ),
    "waypoint-experiment": dict(
        d=(6.0, 12.0),
        r=lambda d: (0.10 + 0 * d, 0.10 + 0 * d),
        L=lambda d: (0.025 * d + 0.05, 0.025 * d + 0.05),
        m=lambda d: (0.1 * d - 0.3, 0.265 * d - 0.9),
    ),
    "payload-experiment": dict(
        d=(6.0, 12.0),
        r=lambda d: (0.10 + 0 * d, 0.10 + 0 * d),
        L=lambda d: (0.025 * d + 0.05, 0.025 * d + 0.05),
        m=lambda d: (0.1 * d - 0.3, 0.2 * d - 0.66),
    ),
}

# Uniform draws are low + (high - low) * U: allow a few ulps of rounding at the bounds.
BOUND_TOL = 1e-12
N_SAMPLES = 20_000


# ---------------------------------------------------------------------------------------------
# Constants and derived quantities


def test_constants_match_spec():
    assert HOVER_RPM_FIXED == 5323.0
    assert MAX_RPM == 10646.0
    assert GRAVITY == 9.81
    assert PROP_PITCH_IN == 3.126


def test_fixed_vehicle_hovers_at_5323_rpm():
    v = fixed_vehicle()
    assert len(v) == 1
    # [paper 4.1]: the fixed vehicle hovers at 5323 RPM; the derived pitch must reproduce it.
    assert abs(v.hover_rpm[0] - 5323.0) < 1.0, v.hover_rpm
    # Hover means four rotors lift exactly m g.
    assert 4 * v.thrust_coeff[0] * v.hover_rpm[0] ** 2 == pytest.approx(1.2 * 9.81, rel=1e-12)


def test_thrust_coefficient_is_the_paper_formula():
    # T = 4.392e-8 * Omega * d^3.5 / sqrt(alpha) * (4.23e-4 * Omega * alpha), written out for one
    # rotor at an arbitrary speed.
    for d, omega in ((6.0, 3000.0), (10.0, 5323.0), (12.0, 9000.0)):
        thrust = 4.392e-8 * omega * d**3.5 / math.sqrt(3.126) * (4.23e-4 * omega * 3.126)
        assert float(thrust_coefficient(d)) * omega**2 == pytest.approx(thrust, rel=1e-13)


def test_inertia_formula_of_fixed_vehicle():
    v = fixed_vehicle()
    m, r, L = 1.2, 0.10, 0.30
    ixx = 2 * m * r**2 / 5 + 2 * m * L**2
    izz = 2 * m * r**2 / 5 + 4 * m * L**2
    np.testing.assert_allclose(v.inertia[0], [ixx, ixx, izz], rtol=1e-14)
    np.testing.assert_allclose(v.inertia[0], [0.2208, 0.2208, 0.4368], rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# Validation: ValueError naming the field and the allowed range


@pytest.mark.parametrize("field, doc", [("d", "propeller diameter d"), ("r", "hub radius r"), ("L", "arm length L"), ("m", "mass m")])
@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf"), -float("inf")])
def test_constructor_rejects_nonfinite_or_nonpositive(field, doc, bad):
    params = dict(d=[10.0, 8.0], r=[0.1, 0.1], L=[0.3, 0.25], m=[1.2, 0.8])
    params[field] = [params[field][0], bad]
    with pytest.raises(ValueError) as info:
        Vehicles(**params)
    msg = str(info.value)
    assert doc in msg  # names the field
    assert "vehicle 1" in msg  # and which vehicle
    assert "finite and > 0" in msg  # and the allowed range


def test_constructor_rejects_vehicle_too_heavy_to_hover():
    d = 8.0
    max_mass = 4 * float(thrust_coefficient(d)) * 10646.0**2 / 9.81
    with pytest.raises(ValueError) as info:
        Vehicles(d, 0.1, 0.3, max_mass * 1.001)
    msg = str(info.value)
    assert "mass m" in msg
    assert "allowed range" in msg
    assert f"(0, {max_mass:.4g})" in msg  # the range itself, from the motor limit
    # Just below the limit it is accepted and needs nearly full throttle to hover.
    v = Vehicles(d, 0.1, 0.3, max_mass * 0.999)
    assert v.hover_rpm[0] < MAX_RPM
    assert v.hover_rpm[0] > 0.999 * MAX_RPM


def test_constructor_rejects_mismatched_lengths_and_2d():
    with pytest.raises(ValueError, match="same length"):
        Vehicles([10.0, 8.0], [0.1, 0.1, 0.1], 0.3, 1.2)
    with pytest.raises(ValueError, match="1-D"):
        Vehicles(np.full((2, 2), 10.0), 0.1, 0.3, 1.2)


def test_scalars_broadcast_to_batch():
    v = Vehicles([10.0, 8.0, 12.0], 0.1, 0.3, 1.2)
    assert len(v) == 3
    np.testing.assert_array_equal(v.m, [1.2, 1.2, 1.2])
    np.testing.assert_array_equal(v.r, [0.1, 0.1, 0.1])


def _snapshot(v: Vehicles) -> dict[str, np.ndarray]:
    return {k: getattr(v, k).copy() for k in Vehicles.__slots__}


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(m=-1.0),
        dict(m=float("nan")),
        dict(r=0.0),
        dict(L=float("inf")),
        dict(d=8.0, m=1e3),  # valid d, mass too heavy: d must not change either
        dict(d=float("nan"), m=1.0),
    ],
)
def test_update_with_bad_value_leaves_batch_unchanged(kwargs):
    v = sample_vehicles("training", 4, np.random.default_rng(3))
    before = _snapshot(v)
    with pytest.raises(ValueError):
        v.update([1, 2], **kwargs)
    after = _snapshot(v)
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)


def test_update_recomputes_derived_for_those_indices_only():
    v = sample_vehicles("training", 5, np.random.default_rng(4))
    before = _snapshot(v)
    idx = np.array([1, 3])
    m_new = v.m[idx] * 1.3
    r_new = v.r[idx] + 0.1
    v.update(idx, m=m_new, r=r_new)
    untouched = np.array([0, 2, 4])
    for k in Vehicles.__slots__:
        np.testing.assert_array_equal(getattr(v, k)[untouched], before[k][untouched], err_msg=k)
    np.testing.assert_array_equal(v.m[idx], m_new)
    np.testing.assert_array_equal(v.r[idx], r_new)
    np.testing.assert_array_equal(v.d[idx], before["d"][idx])
    np.testing.assert_array_equal(v.L[idx], before["L"][idx])
    np.testing.assert_allclose(v.inertia[idx], inertia_diagonal(m_new, r_new, v.L[idx]), rtol=1e-15)
    np.testing.assert_allclose(v.hover_rpm[idx], np.sqrt(m_new * 9.81 / (4 * v.thrust_coeff[idx])), rtol=1e-15)
    # Heavier: hover speed grows with sqrt(m).
    np.testing.assert_allclose(v.hover_rpm[idx], before["hover_rpm"][idx] * np.sqrt(1.3), rtol=1e-12)


def test_update_accepts_int_slice_and_mask():
    v = Vehicles([10.0, 10.0, 10.0], 0.1, 0.3, 1.2)
    v.update(0, m=1.0)
    v.update(slice(1, 2), m=1.1)
    v.update(np.array([False, False, True]), d=11.0)
    np.testing.assert_array_equal(v.m, [1.0, 1.1, 1.2])
    np.testing.assert_array_equal(v.d, [10.0, 10.0, 11.0])
    np.testing.assert_allclose(v.thrust_coeff[2], thrust_coefficient(11.0), rtol=1e-15)


def test_batch_owns_its_arrays():
    # Regression: the constructor used to keep the caller's float64 arrays, so update() wrote
    # into them (and failed on read-only inputs).
    d = np.array([10.0, 8.0])
    m = np.array([1.2, 0.8])
    v = Vehicles(d, 0.1, 0.3, m)
    v.update(0, d=9.0, m=1.0)
    np.testing.assert_array_equal(d, [10.0, 8.0])
    np.testing.assert_array_equal(m, [1.2, 0.8])
    read_only = np.broadcast_to(np.array([10.0]), (1,))
    w = Vehicles(read_only, 0.1, 0.3, 1.2)
    w.update(0, d=9.0)
    assert w.d[0] == 9.0


def test_take_copy_concatenate_are_independent():
    v = sample_vehicles("training", 4, np.random.default_rng(5))
    sub = v.take([2, 0])
    np.testing.assert_array_equal(sub.m, v.m[[2, 0]])
    sub.update(0, m=sub.m[0] * 1.1)
    assert v.m[2] != sub.m[0]
    both = Vehicles.concatenate([v, sub])
    assert len(both) == 6
    np.testing.assert_array_equal(both.inertia[:4], v.inertia)
    assert v.as_dict(1) == {"d": v.d[1], "r": v.r[1], "L": v.L[1], "m": v.m[1]}


# ---------------------------------------------------------------------------------------------
# Distributions


def test_distribution_names():
    assert set(DISTRIBUTIONS) == set(SPEC_SETS) | {"agile", "agile-waypoint", "agile-payload"}


def test_unknown_distribution_raises_naming_choices():
    with pytest.raises(ValueError) as info:
        sample_vehicles("trainnig", 3, np.random.default_rng(0))
    msg = str(info.value)
    assert "'trainnig'" in msg
    for name in SPEC_SETS:
        assert name in msg
    with pytest.raises(ValueError, match="unknown"):
        get_distribution("")


@pytest.mark.parametrize("n", [0, -1, 2.5])
def test_bad_sample_count_raises(n):
    with pytest.raises(ValueError, match="number of vehicles"):
        sample_vehicles("training", n, np.random.default_rng(0))


@pytest.mark.parametrize("name", sorted(SPEC_SETS))
def test_samples_respect_spec_bounds(name):
    spec = SPEC_SETS[name]
    v = sample_vehicles(name, N_SAMPLES, np.random.default_rng(11))
    d_lo, d_hi = spec["d"]
    assert np.all(v.d >= d_lo - BOUND_TOL) and np.all(v.d <= d_hi + BOUND_TOL)
    for field in ("r", "L", "m"):
        lo, hi = spec[field](v.d)  # bounds that depend on each vehicle's own d
        x = getattr(v, field)
        assert np.all(x >= lo - BOUND_TOL), (field, (x - lo).min())
        assert np.all(x <= hi + BOUND_TOL), (field, (hi - x).min())
        width = hi - lo
        if np.all(width > 0):
            # The draws fill the band: with 20000 uniform draws the extreme fractions lie within
            # 1e-3 of 0 and 1 with probability 1 - 2 e^-20.
            frac = (x - lo) / width
            assert frac.min() < 1e-3 and frac.max() > 1 - 1e-3, field
    if d_hi > d_lo:
        assert v.d.min() < d_lo + 0.01 and v.d.max() > d_hi - 0.01


def test_samples_draw_d_first_then_r_L_m():
    # SPEC 2: "Sample d first, then the bounds that depend on it". The draw is one row of four
    # uniform fractions per vehicle, (d, r, L, m), each mapped into its range at that vehicle's d.
    n = 50
    u = np.random.default_rng(21).uniform(0.0, 1.0, (n, 4))
    d = 6.0 + 6.0 * u[:, 0]
    r = 0.05 + 0.10 * u[:, 1]
    L = (0.0167 * d + 0.05) + (0.0167 * d) * u[:, 2]
    m = (0.1 * d - 0.3) + (0.165 * d - 0.6) * u[:, 3]
    v = sample_vehicles("training", n, np.random.default_rng(21))
    np.testing.assert_allclose(v.d, d, rtol=1e-14)
    np.testing.assert_allclose(v.r, r, rtol=1e-14)
    np.testing.assert_allclose(v.L, L, rtol=1e-14)
    np.testing.assert_allclose(v.m, m, rtol=1e-14)


def test_from_fractions_corners_and_overrides():
    dist = get_distribution("training")
    corners = dist.from_fractions(np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]]))
    np.testing.assert_allclose(corners.d, [6.0, 12.0])
    np.testing.assert_allclose(corners.r, [0.05, 0.15])
    np.testing.assert_allclose(corners.L, [0.0167 * 6 + 0.05, 0.0334 * 12 + 0.05])
    np.testing.assert_allclose(corners.m, [0.1 * 6 - 0.3, 0.265 * 12 - 0.9])
    # An overridden d moves the bounds of L and m with it.
    at_d = dist.from_fractions(np.array([[0.3, 0.5, 1.0, 0.0]]), d=9.0)
    assert at_d.d[0] == 9.0
    assert at_d.L[0] == pytest.approx(0.0334 * 9 + 0.05, rel=1e-14)
    assert at_d.m[0] == pytest.approx(0.1 * 9 - 0.3, rel=1e-14)
    assert dist.from_fractions(np.array([[0.5, 0.5, 0.5, 0.5]]), m=1.0).m[0] == 1.0
    with pytest.raises(ValueError, match="unknown vehicle parameter"):
        dist.from_fractions(np.array([[0.5, 0.5, 0.5, 0.5]]), mass=1.0)


@pytest.mark.parametrize("name", sorted(SPEC_SETS))
def test_same_seed_same_vehicles(name):
    a = sample_vehicles(name, 100, np.random.default_rng(7))
    b = sample_vehicles(name, 100, np.random.default_rng(7))
    c = sample_vehicles(name, 100, np.random.default_rng(8))
    for k in ("d", "r", "L", "m"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    if name != "fixed":
        assert not np.array_equal(a.m, c.m)


def test_fixed_set_is_exactly_the_fixed_vehicle():
    v = sample_vehicles("fixed", 10, np.random.default_rng(0))
    np.testing.assert_array_equal(v.d, 10.0)
    np.testing.assert_array_equal(v.r, 0.1)
    np.testing.assert_array_equal(v.L, 0.3)
    np.testing.assert_array_equal(v.m, 1.2)
    f = fixed_vehicle()
    assert (f.d[0], f.r[0], f.L[0], f.m[0]) == (10.0, 0.1, 0.3, 1.2)


@pytest.mark.parametrize("name", sorted(SPEC_SETS))
def test_every_sampled_vehicle_can_hover(name):
    v = sample_vehicles(name, N_SAMPLES, np.random.default_rng(12))
    assert np.all(v.hover_rpm < MAX_RPM), v.hover_rpm.max()
    # The heaviest corner of each set (d and m at their upper bounds) too, not only the samples.
    spec = SPEC_SETS[name]
    d_hi = spec["d"][1]
    m_hi = spec["m"](np.array([d_hi]))[1]
    assert Vehicles(d_hi, spec["r"](d_hi)[0], spec["L"](d_hi)[0], m_hi).hover_rpm[0] < MAX_RPM
    d_lo = spec["d"][0]
    m_hi_lo = spec["m"](np.array([d_lo]))[1]
    assert Vehicles(d_lo, spec["r"](d_lo)[0], spec["L"](d_lo)[0], m_hi_lo).hover_rpm[0] < MAX_RPM


def test_payload_vehicles_can_hover_with_payload():
    # SPEC 4: picking up the payload makes m <- 1.3 m and r <- r + 0.1.
    v = sample_vehicles("payload-experiment", N_SAMPLES, np.random.default_rng(13))
    v.update(slice(None), m=v.m * 1.3, r=v.r + 0.1)  # raises if any cannot hover
    assert np.all(v.hover_rpm < MAX_RPM), v.hover_rpm.max()
    # Worst case: the lightest propeller at its heaviest payload mass.
    for d in (6.0, 12.0):
        heaviest = Vehicles(d, 0.2, 0.025 * d + 0.05, 1.3 * (0.2 * d - 0.66))
        assert heaviest.hover_rpm[0] < MAX_RPM


def test_contains_matches_bounds():
    dist = get_distribution("training")
    assert dist.contains(10.0, 1.2)
    assert not dist.contains(10.0, 0.1 * 10 - 0.3 - 1e-6)
    assert not dist.contains(10.0, 0.265 * 10 - 0.9 + 1e-6)
    assert not dist.contains(5.9, 0.5)
    assert not dist.contains(12.1, 1.5)


def test_update_error_names_the_vehicle_by_its_batch_index():
    import re

    vehicles = sample_vehicles("training", 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match=re.escape("vehicle 3: mass")):
        vehicles.update(3, m=100.0)
    with pytest.raises(ValueError, match=re.escape("vehicle 4: mass")):
        vehicles.update(np.array([1, 4]), m=np.array([0.5, 100.0]))
