"""The fast simulator against closed-form motions: hover, free fall, constant body torque,
torque-free rotation; batching, mid-flight parameter changes, saturation and input checks."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl.sim import DEFAULT_SUBSTEP_S, GRAVITY, MAX_RPM, Simulator, Vehicles, fixed_vehicle, sample_vehicles
from quadrl.sim import state as st
from quadrl.sim.dynamics import rotor_wrench
from quadrl.sim.simulator import substeps_for
from quadrl.sim.vehicle import YAW_DRAG_M

DT = 1.0 / 40.0


def _fly(sim: Simulator, rpm: np.ndarray, steps: int) -> np.ndarray:
    """States ``(steps + 1, N, 13)`` under a constant command."""
    out = [sim.state.copy()]
    for _ in range(steps):
        out.append(sim.step(rpm).copy())
    return np.stack(out)


# ---------------------------------------------------------------------------------------------
# Rotor model


def test_rotor_wrench_geometry():
    # The SPEC torques are r_i x (0, 0, T_i) for motors at +y, -x, -y, +x (body x forward, y left,
    # z up) plus the yaw drag b (T1 - T2 + T3 - T4).
    k_T, arm = 1.3e-7, 0.27
    rpm = np.array([4000.0, 5500.0, 6100.0, 3000.0])
    thrusts = k_T * rpm**2
    positions = arm * np.array([[0, 1, 0], [-1, 0, 0], [0, -1, 0], [1, 0, 0]], dtype=float)
    torque = sum(np.cross(p, [0.0, 0.0, t]) for p, t in zip(positions, thrusts))
    torque[2] = YAW_DRAG_M * (thrusts[0] - thrusts[1] + thrusts[2] - thrusts[3])
    force, tx, ty, tz = rotor_wrench(k_T, arm, *rpm)
    assert force == pytest.approx(thrusts.sum(), rel=1e-15)
    np.testing.assert_allclose([tx, ty, tz], torque, rtol=1e-14, atol=1e-15)
    assert YAW_DRAG_M == 0.0245


def test_substeps_for():
    # The default is whatever the convergence test chose; the rule is "ceil(dt / max_substep)".
    n = substeps_for(1 / 40)  # the fewest substeps no longer than the default
    assert (1 / 40) / n <= DEFAULT_SUBSTEP_S * (1 + 1e-9)
    assert n == 1 or (1 / 40) / (n - 1) > DEFAULT_SUBSTEP_S * (1 + 1e-9)
    assert substeps_for(1 / 20) == 2 * substeps_for(1 / 40)
    assert substeps_for(1 / 40, 1 / 200) == 5
    assert substeps_for(1 / 20, 1 / 200) == 10
    assert substeps_for(1 / 40, 0.0101) == 3  # 2.48 -> 3: never longer than max_substep
    assert substeps_for(1 / 40, 1 / 40) == 1
    assert substeps_for(1 / 40, 1.0) == 1
    assert substeps_for(1 / 40, 1 / 120) == 3
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="control_dt"):
            substeps_for(bad)
        with pytest.raises(ValueError, match="max_substep"):
            substeps_for(1 / 40, bad)


# ---------------------------------------------------------------------------------------------
# Closed-form motions


def test_hover_rpm_gives_zero_acceleration():
    vehicles = Vehicles.concatenate([fixed_vehicle(), sample_vehicles("training", 5, np.random.default_rng(1))])
    sim = Simulator(vehicles, DT)
    yaw = np.linspace(-2.5, 2.5, len(vehicles))
    sim.reset(position=np.linspace([-1, 0.5, 1.0], [1, -0.5, 0.2], len(vehicles)), euler=np.stack([0 * yaw, 0 * yaw, yaw], -1))
    start = sim.state.copy()
    rpm = np.repeat(vehicles.hover_rpm[:, None], 4, axis=1)
    states = _fly(sim, rpm, 400)  # 10 s
    # Thrust equals m g up to rounding (1e-16 relative): 10 s of that is ~1e-13 m.
    np.testing.assert_allclose(states - start, 0.0, atol=1e-9)
    # The fixed vehicle at the paper's 5323 RPM (0.12 RPM above its exact hover speed) climbs
    # with a = g ((5323 / hover)^2 - 1), not more.
    fixed = Simulator(fixed_vehicle(), DT)
    fixed.reset(position=[[0.0, 0.0, 0.0]])
    z = _fly(fixed, np.full((1, 4), 5323.0), 40)[-1, 0, 2]
    a = GRAVITY * ((5323.0 / fixed_vehicle().hover_rpm[0]) ** 2 - 1.0)
    assert z == pytest.approx(0.5 * a * 1.0**2, rel=1e-9)
    assert 0 < z < 5e-4


def test_free_fall():
    vehicles = Vehicles.concatenate([fixed_vehicle(), sample_vehicles("training", 3, np.random.default_rng(2))])
    sim = Simulator(vehicles, DT)
    z0 = np.array([1.5, 0.0, -0.7, 3.0])
    pos0 = np.stack([np.array([0.3, -0.2, 0.1, 0.0]), np.array([0.0, 1.0, 0.5, -0.4]), z0], -1)
    # Attitude and rates do not matter with the motors off.
    sim.reset(position=pos0, euler=[[0.3, -0.2, 1.0]] * 4, rates=[[0.5, -1.0, 2.0]] * 4)
    states = _fly(sim, np.zeros((4, 4)), 80)  # 2 s
    t = DT * np.arange(81)[:, None]
    # RK4 integrates the quadratic exactly: only rounding remains.
    np.testing.assert_allclose(states[..., 2], z0 - 0.5 * GRAVITY * t**2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(states[..., 5], -GRAVITY * t + 0 * z0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(states[..., 0:2], np.broadcast_to(pos0[:, :2], (81, 4, 2)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(states[..., 3:5], 0.0, atol=1e-12)
    np.testing.assert_allclose(sim.time, 2.0, rtol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_body_torque_from_rest(axis):
    """A torque about one body axis only, from rest: that rate grows as tau t / I (exact), the
    others stay zero. The translation (thrust) does not enter the rotational equations."""
    v = fixed_vehicle()
    w = v.hover_rpm[0]
    e = 0.2
    hi, lo = w * np.sqrt(1 + e), w * np.sqrt(1 - e)
    # Roll: T1 > T3, T2 = T4; pitch: T2 > T4, T1 = T3; yaw: T1 = T3 > T2 = T4. The thrust split
    # keeps T1 + T3 = T2 + T4 for roll and pitch, so the yaw drag term cancels.
    rpm = {0: [hi, w, lo, w], 1: [w, hi, w, lo], 2: [hi, lo, hi, lo]}[axis]
    force, *tau = rotor_wrench(v.thrust_coeff[0], v.L[0], *rpm)
    tau = np.array(tau)
    assert abs(tau[axis]) > 0.05  # N m: roll/pitch 0.35, yaw 0.058
    others = [i for i in range(3) if i != axis]
    assert np.all(np.abs(tau[others]) <= 1e-12 * abs(tau[axis])), tau
    assert force == pytest.approx(4 * v.thrust_coeff[0] * w**2, rel=1e-12)

    sim = Simulator(v, DT)
    sim.reset(position=[[0.0, 0.0, 0.0]])
    states = _fly(sim, np.array([rpm]), 40)  # 1 s
    t = DT * np.arange(41)
    expected = tau[axis] * t / v.inertia[0, axis]
    np.testing.assert_allclose(states[:, 0, st.RATES.start + axis], expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(states[:, 0, [st.RATES.start + i for i in others]], 0.0, atol=1e-12)
    # And the attitude angle about that axis is tau t^2 / (2 I) (small enough to stay unwrapped).
    angle = st.quaternion_to_euler(states[:, 0, st.QUAT])[:, axis]
    np.testing.assert_allclose(angle, 0.5 * tau[axis] * t**2 / v.inertia[0, axis], rtol=1e-9, atol=1e-12)


def _momentum_energy(state: np.ndarray, inertia: np.ndarray):
    rot = st.quaternion_to_matrix(state[:, st.QUAT])
    w = state[:, st.RATES]
    momentum = np.einsum("nij,nj->ni", rot, inertia * w)  # world frame R I omega
    energy = 0.5 * np.sum(w * inertia * w, axis=-1)
    return momentum, energy


@pytest.mark.parametrize("asymmetric", [False, True], ids=["vehicle-inertia", "asymmetric-inertia"])
def test_torque_free_rotation_conserves_momentum_and_energy(asymmetric):
    rng = np.random.default_rng(30)
    vehicles = Vehicles.concatenate([fixed_vehicle(), sample_vehicles("training", 3, rng)])
    if asymmetric:
        # White-box: the model's inertia always has Ixx = Iyy; a rigid body with three distinct
        # moments (tumbling about the intermediate axis) is a harder test of the integrator.
        vehicles.inertia[:] = [[0.1, 0.2, 0.35], [0.05, 0.3, 0.32], [0.2, 0.11, 0.4], [0.3, 0.2, 0.1]]
    rates = rng.uniform(-4.0, 4.0, (4, 3))
    rates[0] = [1.1, -2.3, 3.7]  # non-symmetric-looking, all components distinct
    sim = Simulator(vehicles, DT)
    sim.reset(position=np.zeros((4, 3)), euler=rng.uniform(-0.5, 0.5, (4, 3)), rates=rates)
    m0, e0 = _momentum_energy(sim.state, vehicles.inertia)
    worst_m = worst_e = 0.0
    for _ in range(200):  # 5 s at the default substep
        s = sim.step(np.zeros((4, 4)))
        m, e = _momentum_energy(s, vehicles.inertia)
        worst_m = max(worst_m, float((np.linalg.norm(m - m0, axis=-1) / np.linalg.norm(m0, axis=-1)).max()))
        worst_e = max(worst_e, float((np.abs(e - e0) / e0).max()))
    # Measured 1e-8 (vehicle) and 3e-8 (asymmetric) at the default substep (1/120 s when written),
    # |omega| up to 5 rad/s: RK4's O(h^4) drift; 1/40 s per substep fails the asymmetric case.
    assert worst_m < 1e-6, worst_m
    assert worst_e < 1e-6, worst_e
    # The body rates really did change (else conservation would be trivial).
    assert np.abs(sim.state[:, st.RATES] - rates).max() > 0.1


# ---------------------------------------------------------------------------------------------
# Batching and mid-flight parameter changes


def test_batch_equals_vehicles_flown_alone():
    rng = np.random.default_rng(40)
    n, steps = 6, 40
    vehicles = sample_vehicles("training", n, rng)
    pos = rng.uniform(-1, 1, (n, 3))
    euler = rng.uniform(-0.3, 0.3, (n, 3))
    vel = rng.uniform(-0.5, 0.5, (n, 3))
    rates = rng.uniform(-1, 1, (n, 3))
    rpm = vehicles.hover_rpm[None, :, None] + rng.uniform(-800, 800, (steps, n, 4))
    rpm[5:10, 2] = 2e4  # one saturating vehicle
    together = Simulator(vehicles, DT)
    together.reset(position=pos, euler=euler, velocity=vel, rates=rates)
    batch = np.stack([together.step(r).copy() for r in rpm])
    for i in range(n):
        alone = Simulator(vehicles.take(i), DT)
        alone.reset(position=pos[i], euler=euler[i], velocity=vel[i], rates=rates[i])
        single = np.stack([alone.step(r[i : i + 1]).copy()[0] for r in rpm])
        np.testing.assert_array_equal(batch[:, i], single, err_msg=f"vehicle {i}")
    assert np.abs(batch[-1, :, st.RATES]).max() > 0.1  # the vehicles moved


def test_mass_change_takes_effect_at_next_step():
    vehicles = sample_vehicles("training", 3, np.random.default_rng(41))
    sim = Simulator(vehicles, DT)
    sim.reset(position=np.zeros((3, 3)))
    hover_old = np.repeat(vehicles.hover_rpm[:, None], 4, axis=1)
    for _ in range(10):
        sim.step(hover_old)
    np.testing.assert_allclose(sim.state[:, st.VEL], 0.0, atol=1e-12)
    m_old = vehicles.m[1]
    inertia_before = vehicles.inertia.copy()
    vehicles.update(1, m=1.3 * m_old, r=vehicles.r[1] + 0.1)  # payload pick-up, in place
    assert not np.array_equal(vehicles.inertia[1], inertia_before[1])
    np.testing.assert_array_equal(vehicles.inertia[[0, 2]], inertia_before[[0, 2]])
    z0 = sim.state[:, 2].copy()
    sim.step(hover_old)
    a = -GRAVITY * (1.0 - m_old / vehicles.m[1])  # old hover thrust lifts only m_old g
    assert sim.state[1, 5] == pytest.approx(a * DT, rel=1e-9)
    assert sim.state[1, 2] - z0[1] == pytest.approx(0.5 * a * DT**2, rel=1e-9)
    np.testing.assert_allclose(sim.state[[0, 2], 5], 0.0, atol=1e-12)
    # The new hover speed holds the heavier vehicle again.
    v1 = sim.state[1, 5]
    sim.step(np.repeat(vehicles.hover_rpm[:, None], 4, axis=1))
    assert sim.state[1, 5] == pytest.approx(v1, abs=1e-12)


def test_inertia_change_takes_effect_at_next_step():
    v = fixed_vehicle()
    sim = Simulator(v, DT)
    sim.reset(position=[[0.0, 0.0, 0.0]])
    w = v.hover_rpm[0]
    rpm = np.array([[w * np.sqrt(1.1), w, w * np.sqrt(0.9), w]])
    p1 = sim.step(rpm)[0, 10]
    ixx_old = v.inertia[0, 0]
    v.update(0, r=0.2)  # hub radius up: Ixx up, mass unchanged
    p2 = sim.step(rpm)[0, 10] - p1
    assert p2 == pytest.approx(p1 * ixx_old / v.inertia[0, 0], rel=1e-9)


# ---------------------------------------------------------------------------------------------
# Saturation and bad inputs


def test_rpm_above_max_behaves_as_max_and_negative_as_zero():
    vehicles = sample_vehicles("training", 2, np.random.default_rng(42))

    def fly(rpm):
        sim = Simulator(vehicles, DT)
        sim.reset(position=np.zeros((2, 3)), euler=[[0.1, -0.2, 0.3]] * 2)
        return _fly(sim, np.asarray(rpm, dtype=float), 10)

    clipped = [[MAX_RPM, 0.0, MAX_RPM, 3000.0], [0.0, 0.0, 5000.0, MAX_RPM]]
    raw = [[2e4, -100.0, 1e9, 3000.0], [-1e9, -0.0, 5000.0, MAX_RPM + 1e-6]]
    np.testing.assert_array_equal(fly(raw), fly(clipped))
    # And the clip is real: just below the limit is different.
    assert not np.array_equal(fly([[MAX_RPM - 1, 0.0, MAX_RPM, 3000.0]] * 2), fly(clipped[:1] * 2))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_rpm_raises_and_leaves_state(bad):
    sim = Simulator(sample_vehicles("training", 2, np.random.default_rng(0)), DT)
    sim.reset(position=np.zeros((2, 3)))
    before = sim.state.copy()
    rpm = np.full((2, 4), 5000.0)
    rpm[1, 2] = bad
    with pytest.raises(ValueError) as info:
        sim.step(rpm)
    msg = str(info.value)
    assert "rpm[1, 2]" in msg and "finite" in msg
    np.testing.assert_array_equal(sim.state, before)
    np.testing.assert_array_equal(sim.time, 0.0)


@pytest.mark.parametrize("shape", [(4,), (2,), (1, 4), (2, 3), (3, 4), (2, 4, 1)])
def test_wrong_rpm_shape_raises(shape):
    sim = Simulator(sample_vehicles("training", 2, np.random.default_rng(0)), DT)
    with pytest.raises(ValueError) as info:
        sim.step(np.full(shape, 5000.0))
    assert "rpm must have shape (2, 4)" in str(info.value)


def test_simulator_rejects_bad_construction_and_reset():
    with pytest.raises(TypeError, match="Vehicles"):
        Simulator({"m": 1.0}, DT)
    with pytest.raises(ValueError, match="control_dt"):
        Simulator(fixed_vehicle(), 0.0)
    sim = Simulator(fixed_vehicle(), DT)
    with pytest.raises(ValueError, match="initial state"):
        sim.reset(position=[[0.0, float("nan"), 0.0]])


def test_reset_subset_and_views():
    sim = Simulator(sample_vehicles("training", 3, np.random.default_rng(1)), DT, max_substep=DEFAULT_SUBSTEP_S)
    sim.reset(position=np.ones((3, 3)))
    sim.step(np.zeros((3, 4)))
    sim.reset(1, position=[0.0, 0.0, 2.0], euler=[0.0, 0.0, 0.5], velocity=[1.0, 0.0, 0.0], rates=[0.0, 0.0, 0.2])
    np.testing.assert_allclose(sim.time, [DT, 0.0, DT])
    np.testing.assert_allclose(sim.position()[1], [0.0, 0.0, 2.0])
    np.testing.assert_allclose(sim.euler()[1], [0.0, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(sim.body_velocity()[1], [np.cos(0.5), -np.sin(0.5), 0.0], atol=1e-15)
    np.testing.assert_allclose(sim.rates()[1], [0.0, 0.0, 0.2])
    assert sim.position()[0, 2] < 1.0  # the others kept falling
