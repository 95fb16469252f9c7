"""Properties over the whole training set and any in-range command sequence (hypothesis), and the
attitude conversions of :mod:`quadrl.sim.state`."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
from hypothesis.extra.numpy import arrays

from quadrl.sim import MAX_RPM, Simulator, Vehicles, normalized_to_rpm
from quadrl.sim import state as st

# Deterministic (same examples every run, nothing written to .hypothesis/) so CI is reproducible.
PROPERTY_SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

CONTROL_DT = 1.0 / 40.0
CHUNKS = 30
HOLD_STEPS = 80  # 30 commands x 80 steps x 25 ms = 60 s of flight

fraction = hs.floats(0.0, 1.0, allow_nan=False)


@hs.composite
def training_vehicle(draw) -> Vehicles:
    """A vehicle anywhere in the training set of SPEC 2 (bounds included): d first, then r, L
    and m within the bounds that depend on d."""
    d = 6.0 + 6.0 * draw(fraction)
    r = 0.05 + 0.10 * draw(fraction)
    L_lo, L_hi = 0.0167 * d + 0.05, 0.0334 * d + 0.05
    m_lo, m_hi = 0.1 * d - 0.3, 0.265 * d - 0.9
    L = L_lo + (L_hi - L_lo) * draw(fraction)
    m = m_lo + (m_hi - m_lo) * draw(fraction)
    return Vehicles(d, r, L, m)


commands = arrays(np.float64, (CHUNKS, 4), elements=hs.floats(-1.0, 1.0, allow_nan=False))


@PROPERTY_SETTINGS
@given(vehicle=training_vehicle(), actions=commands, yaw=hs.floats(-np.pi, np.pi))
def test_any_training_vehicle_any_command_stays_finite_and_unit(vehicle, actions, yaw):
    assert vehicle.hover_rpm[0] < MAX_RPM
    sim = Simulator(vehicle, CONTROL_DT)
    sim.reset(position=[[0.0, 0.0, 0.0]], euler=[[0.0, 0.0, yaw]])
    states = np.empty((CHUNKS * HOLD_STEPS, st.STATE_SIZE))
    k = 0
    for action in actions:
        rpm = normalized_to_rpm(action)[None, :]
        for _ in range(HOLD_STEPS):
            states[k] = sim.step(rpm)[0]
            k += 1
    assert np.isfinite(states).all()
    quat = states[:, st.QUAT]
    assert np.abs(np.linalg.norm(quat, axis=-1) - 1.0).max() < 1e-9
    rot = st.quaternion_to_matrix(quat)
    gram = np.einsum("nki,nkj->nij", rot, rot)  # R^T R
    assert np.abs(gram - np.eye(3)).max() < 1e-9
    assert np.abs(np.linalg.det(rot) - 1.0).max() < 1e-9  # a rotation, not a reflection
    np.testing.assert_allclose(sim.time, CHUNKS * HOLD_STEPS * CONTROL_DT, rtol=1e-12)


@PROPERTY_SETTINGS
@given(vehicle=training_vehicle())
def test_any_training_vehicle_can_hover(vehicle):
    # SPEC 2: every vehicle of the set can hover, with margin to the motor limit.
    assert 0 < vehicle.hover_rpm[0] < 0.95 * MAX_RPM
    assert 4 * vehicle.thrust_coeff[0] * vehicle.hover_rpm[0] ** 2 == pytest.approx(vehicle.m[0] * 9.81, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Attitude conversions


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _random_euler(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n), rng.uniform(-np.pi, np.pi, n)],
        axis=-1,
    )


def test_euler_quaternion_round_trip():
    euler = _random_euler(20_000, 50)
    quat = st.euler_to_quaternion(euler)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-14)
    # arcsin near +-pi/2 amplifies rounding by 1/cos(pitch) <= 1e3: 1e-10 is ample.
    np.testing.assert_allclose(st.quaternion_to_euler(quat), euler, atol=1e-10)
    np.testing.assert_allclose(st.quaternion_to_euler(-quat), euler, atol=1e-10)  # double cover


def test_euler_to_matrix_is_rz_ry_rx():
    euler = _random_euler(500, 51)
    rot = st.euler_to_matrix(euler)
    for (roll, pitch, yaw), r in zip(euler, rot):
        np.testing.assert_allclose(r, _rz(yaw) @ _ry(pitch) @ _rx(roll), atol=1e-14)
    # And quaternion_to_matrix agrees for both signs of the quaternion.
    quat = st.euler_to_quaternion(euler)
    np.testing.assert_allclose(st.quaternion_to_matrix(-quat), rot, atol=1e-14)


def test_rotate_body_to_world_is_rz_ry_rx():
    euler = _random_euler(500, 54)
    vectors = np.random.default_rng(55).normal(size=(500, 3))
    out = st.rotate_body_to_world(euler, vectors)
    expected = np.stack([_rz(y) @ _ry(p) @ _rx(r) @ v for (r, p, y), v in zip(euler, vectors)])
    np.testing.assert_allclose(out, expected, atol=1e-13)


def test_sign_conventions():
    # Positive roll lifts the left side (body y, left) towards world z; positive pitch tips the
    # nose (body x) down; positive yaw turns body x towards world y (left). Right-handed, z up.
    r = st.euler_to_matrix(np.array([0.3, 0.0, 0.0]))
    assert r[2, 1] > 0  # body y gains a +z world component
    p = st.euler_to_matrix(np.array([0.0, 0.3, 0.0]))
    assert p[2, 0] < 0  # body x points down
    y = st.euler_to_matrix(np.array([0.0, 0.0, 0.3]))
    assert y[1, 0] > 0
    for m in (r, p, y):
        np.testing.assert_allclose(np.cross(m[:, 0], m[:, 1]), m[:, 2], atol=1e-15)


def test_body_velocity_and_tilt():
    rng = np.random.default_rng(52)
    n = 300
    euler = _random_euler(n, 53)
    velocity = rng.normal(size=(n, 3))
    state = st.make_state(rng.normal(size=(n, 3)), euler, velocity, rng.normal(size=(n, 3)))
    body = st.body_velocity(state)
    for i in range(n):
        r = _rz(euler[i, 2]) @ _ry(euler[i, 1]) @ _rx(euler[i, 0])
        np.testing.assert_allclose(body[i], r.T @ velocity[i], atol=1e-13)
        assert abs(st.tilt_cosine(state[i]) - r[2, 2]) < 1e-14  # R_33
    # Tilt cosine is cos(roll) cos(pitch): negative exactly when tilted past 90 degrees.
    np.testing.assert_allclose(st.tilt_cosine(state), np.cos(euler[:, 0]) * np.cos(euler[:, 1]), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(body, axis=-1), np.linalg.norm(velocity, axis=-1), rtol=1e-13)


def test_state_layout():
    assert (st.POS, st.VEL, st.QUAT, st.RATES) == (slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13))
    assert st.STATE_SIZE == 13
    s = st.make_state([[1.0, 2.0, 3.0]], velocity=[[4.0, 5.0, 6.0]], rates=[[7.0, 8.0, 9.0]])
    np.testing.assert_array_equal(s[0], [1, 2, 3, 4, 5, 6, 1, 0, 0, 0, 7, 8, 9])
