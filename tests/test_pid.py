"""PID building blocks, the pose and velocity PIDs, and gains files."""

import json

import numpy as np
import pytest

from quadrl.controllers import load
from quadrl.controllers.base import Targets
from quadrl.controllers.gains import GAIN_NAMES, load_gains, shipped_gains_path
from quadrl.controllers.pid import ALLOCATION, INTEGRAL_LIMIT, PIDTerm, TrapezoidalTrajectory, allocate, tilt_setpoints
from quadrl.controllers.pose_pid import PosePID, VelocityPID
from quadrl.envs.observation import Measurement
from quadrl.sim import Simulator, fixed_vehicle, normalized_to_rpm
from quadrl.sim.dynamics import rotor_wrench
from quadrl.sim.state import VEL


def test_allocation_matrix_matches_spec():
    np.testing.assert_array_equal(ALLOCATION, [[1, 1, 0, 1], [1, 0, 1, -1], [1, -1, 0, 1], [1, 0, -1, -1]])
    np.testing.assert_allclose(allocate(np.array([[0.2, 0.1, 0.0, 0.0]])), [[0.3, 0.2, 0.1, 0.2]])
    np.testing.assert_array_equal(allocate(np.array([[2.0, 0.0, 0.0, 0.0]])), [[1.0] * 4])  # saturates


@pytest.mark.parametrize("axis,torque_index", [(1, 1), (2, 2), (3, 3)])
def test_allocation_produces_the_commanded_torque_sign(axis, torque_index):
    """A positive roll / pitch / yaw command makes a positive body torque about x / y / z;
    the others stay small (not zero: thrust is quadratic in speed, so +-10% on opposite motors
    leaves a 1% yaw imbalance)."""
    delta = np.zeros((1, 4))
    delta[0, axis] = 0.1
    rpm = normalized_to_rpm(allocate(delta))[0]
    wrench = rotor_wrench(1e-7, 0.3, *rpm)
    assert wrench[torque_index] > 0
    assert all(abs(wrench[k]) < 0.02 * wrench[torque_index] for k in (1, 2, 3) if k != torque_index)


def test_tilt_setpoints_follow_yaw():
    # Yaw 0: a +x command pitches forward (positive pitch); a +y command rolls left (negative roll).
    roll, pitch = tilt_setpoints(np.array([[0.1, 0.0], [0.0, 0.1]]), np.zeros(2))
    np.testing.assert_allclose(pitch, [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(roll, [0.0, -0.1], atol=1e-12)
    # Yaw 90 degrees: world +x is the vehicle's right, so it rolls right (positive roll).
    roll, pitch = tilt_setpoints(np.array([[0.1, 0.0]]), np.array([np.pi / 2]))
    np.testing.assert_allclose([roll[0], pitch[0]], [0.1, 0.0], atol=1e-12)
    roll, pitch = tilt_setpoints(np.array([[10.0, 0.0]]), np.zeros(1))
    assert pitch[0] == pytest.approx(np.radians(30.0))  # clipped to the lean limit


def test_pid_term_anti_windup():
    pid = PIDTerm(kp=1.0, ki=2.0, kd=0.5, n=2)
    u = pid(np.array([1.0, -1.0]), np.array([0.2, 0.0]), dt=0.1)
    np.testing.assert_allclose(u, [1.0 + 2.0 * 0.1 + 0.5 * 0.2, -1.0 - 2.0 * 0.1])
    for _ in range(1000):
        u = pid(np.array([1.0, -1.0]), np.zeros(2), dt=0.1)
    np.testing.assert_allclose(pid.ki * pid.integral, [INTEGRAL_LIMIT, -INTEGRAL_LIMIT])
    u = pid(np.array([-1.0, 1.0]), np.zeros(2), dt=0.1)  # unwinds at once when the error flips
    np.testing.assert_allclose(pid.ki * pid.integral, [INTEGRAL_LIMIT - 0.2, -INTEGRAL_LIMIT + 0.2])


@pytest.mark.parametrize("r_t", [0.0, 0.2, 0.335, 0.5])
def test_trapezoidal_trajectory_closed_forms(r_t):
    te, delta = 8.0, np.array([[2.0, -1.0, 0.5, 0.3]])
    traj = TrapezoidalTrajectory(np.zeros((1, 4)), delta, te, r_t)
    v_max = delta / (te * (1.0 - r_t))
    ta = r_t * te
    t = np.linspace(0.0, te + 1.0, 2001)
    pos = np.array([traj(np.array([ti]))[0][0] for ti in t])
    vel = np.array([traj(np.array([ti]))[1][0] for ti in t])
    np.testing.assert_allclose(pos[-1], delta[0], atol=1e-12)  # arrives, and stays
    np.testing.assert_allclose(vel[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(np.array([te / 2]))[1][0], v_max[0], rtol=1e-9)  # cruise speed
    if r_t > 0:
        k = np.argmin(np.abs(t - ta / 2))
        np.testing.assert_allclose(pos[k], 0.5 * (v_max[0] / ta) * t[k] ** 2, rtol=1e-9)
    # Velocity is the derivative of position (away from r_t = 0's jumps at the start and end).
    smooth = (np.abs(t - te) > 0.02) & (t > 0.02)
    np.testing.assert_allclose(np.gradient(pos, t, axis=0)[smooth], vel[smooth], atol=2e-2 * np.abs(v_max).max())


def _fly_velocity(setpoint, yaw_rate_sp, seconds=4.0):
    v = fixed_vehicle()
    sim = Simulator(v, 1 / 40)
    sim.reset(position=np.zeros((1, 3)))
    pid = VelocityPID()  # the shipped, CMA-ES-tuned gains
    pid.reset(1, sim.control_dt)
    m = Measurement(1)
    targets = Targets(np.zeros((1, 3)), np.zeros(1), np.zeros(1, bool))
    velocities, yaw_rates = [], []
    for _ in range(int(seconds * 40)):
        m.update(sim.state, np.zeros((1, 3)), np.zeros(1))
        action = pid.track(m.obs, np.array([setpoint]), np.array([yaw_rate_sp]), targets)
        sim.step(normalized_to_rpm(action))
        velocities.append(sim.state[0, VEL].copy())
        yaw_rates.append(sim.state[0, 12])
    return np.array(velocities), np.array(yaw_rates)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_velocity_pid_tracks_a_step_in_each_axis(axis):
    """Tuned gains, fixed vehicle, 1 m/s step: within 0.01 m/s over the last second of 4 s
    (the other axes within 0.01 m/s of zero)."""
    sp = np.zeros(3)
    sp[axis] = 1.0
    vel, _ = _fly_velocity(sp, 0.0)
    np.testing.assert_array_less(np.abs(vel[-40:] - sp), 0.01)  # measured: 2e-5 m/s


def test_velocity_pid_tracks_a_yaw_rate_step():
    _, yaw_rate = _fly_velocity(np.zeros(3), 1.0)
    np.testing.assert_array_less(np.abs(yaw_rate[-40:] - 1.0), 0.01)  # measured: 3e-5 rad/s


def test_pose_pid_flies_the_fixed_vehicle_to_a_waypoint():
    import gymnasium

    env = gymnasium.make("quadrl/Waypoint-v0", mode="experiment").unwrapped
    obs, info = env.reset(seed=0, options={"vehicle": {"d": 10.0, "r": 0.1, "L": 0.3, "m": 1.2}, "position": [0.6, -0.5, 0.5], "euler": [0.1, -0.1, 0.5]})
    pid = PosePID("paper-pose")
    pid.reset(1, env.core.dt)
    first = True
    for _ in range(500):
        action = pid.act(obs[None], Targets(np.zeros((1, 3)), np.zeros(1), np.array([first])))[0]
        first = False
        obs, _, term, trunc, info = env.step(action)
        assert not term
    assert np.linalg.norm(obs[:3]) < 0.05 and abs(obs[3]) < 0.05


def test_shipped_gains_load_by_name():
    paper = load_gains(shipped_gains_path("paper-pose"))
    assert paper.gains["kp_xy"] == 0.52 and paper.trajectory == {"T_e": 10.0, "r_t": 0.335}
    assert load("pose-pid", gains="paper-pose").gains.gains == paper.gains
    assert load("velocity-pid", gains="paper-velocity").gains.kp_yaw == 9.78
    with pytest.raises(ValueError, match="no shipped gains"):
        shipped_gains_path("nonexistent")
    with pytest.raises(ValueError, match="cannot drive"):
        PosePID("paper-velocity")


def _write(tmp_path, data):
    path = tmp_path / "g.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "mutate,fragment",
    [
        (lambda d: d["gains"].pop("kd_yaw"), "missing gain"),
        (lambda d: d["gains"].update(kp_z=-1.0), "kp_z"),
        (lambda d: d["gains"].update(ki_rp=float("nan")), "ki_rp"),
        (lambda d: d["gains"].update(kq=1.0), "unknown gain"),
        (lambda d: d["trajectory"].update(r_t=0.7), "r_t"),
        (lambda d: d.pop("trajectory"), "trajectory"),
        (lambda d: d.update(controller="lqr"), "controller"),
    ],
)
def test_bad_gains_files(tmp_path, mutate, fragment):
    data = json.loads(shipped_gains_path("paper-pose").read_text())
    mutate(data)
    with pytest.raises(ValueError, match=fragment):
        load_gains(_write(tmp_path, data))


def test_unreadable_gains_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_gains(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{kp: 1")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_gains(bad)


def test_gain_names_are_the_papers_twelve():
    assert len(GAIN_NAMES) == 12 and len(set(GAIN_NAMES)) == 12
