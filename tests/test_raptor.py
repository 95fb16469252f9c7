"""The RAPTOR adapter (SPEC 10): its frame and motor mapping, tested by what must follow from it,
and by flight on vehicles inside its training range."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl import controllers
from quadrl.controllers import raptor as raptor_module
from quadrl.controllers.raptor import FRAME_YAW, raptor_observation, rotation_matrices


def test_level_vehicle_at_our_yaw_zero_is_its_identity():
    obs = np.zeros((1, 12))
    x = raptor_observation(obs, np.zeros((1, 4)))
    np.testing.assert_allclose(x[0, 3:12].reshape(3, 3), np.eye(3), atol=1e-15)


def test_mapping_is_a_rotation_about_z_of_every_vector():
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 0.3, (50, 12))
    x = raptor_observation(obs, np.zeros((50, 4)))
    # Lengths and heights are what they were (a yaw of the frames, nothing else).
    np.testing.assert_allclose(np.linalg.norm(x[:, 0:3], axis=1), np.linalg.norm(obs[:, 0:3], axis=1))
    np.testing.assert_allclose(x[:, 2], obs[:, 2])
    np.testing.assert_allclose(x[:, 20 - 1 - 2], obs[:, 11])  # yaw rate unchanged
    rot = x[:, 3:12].reshape(-1, 3, 3)
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    # Our motor 4 (front, +x) sits at its front-right: -45 degrees in its body frame.
    arm = FRAME_YAW.T @ np.array([1.0, 0.0, 0.0])
    assert np.degrees(np.arctan2(arm[1], arm[0])) == pytest.approx(-45.0)


def test_rotation_matrices_agree_with_the_simulators_euler_convention():
    from quadrl.sim import state as st

    euler = np.array([[0.1, -0.2, 0.7], [-0.3, 0.25, -2.0]])
    np.testing.assert_allclose(rotation_matrices(euler), np.stack([st.euler_to_matrix(e) for e in euler]), atol=1e-14)


def test_without_the_extra_load_says_how_to_install(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_foundation_policy(name, *args, **kwargs):
        if name.startswith("foundation_policy"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_foundation_policy)
    with pytest.raises(ValueError, match=r"pip install 'quadrl\[peers\]'"):
        controllers.load("raptor")


needs_raptor = pytest.mark.skipif(not raptor_module.raptor_available(), reason="the peers extra is not installed")


@needs_raptor
def test_raptor_flies_agile_vehicles_inside_its_training_range():
    from quadrl.eval.protocol import EvaluationConfig, evaluate

    result = evaluate(controllers.load("raptor"), EvaluationConfig(task="waypoint", vehicles="agile-waypoint", successes=20,
                                                                    max_tests=20, batch_size=20), progress=False)
    assert result.summary["control_hz"] == 100.0
    assert result.summary["success_rate"] >= 0.95
    assert result.summary["horizontal_error_mean"] < 0.15
    assert result.summary["vertical_error_mean"] < 0.15


@needs_raptor
def test_raptor_state_resets_per_episode():
    c = controllers.load("raptor")
    obs = np.random.default_rng(1).normal(0, 0.2, (3, 12)).astype(np.float32)
    c.reset(3, 0.01)
    first = [c.act(obs, None) for _ in range(5)]
    c.reset(3, 0.01)
    again = [c.act(obs, None) for _ in range(5)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    assert not np.array_equal(first[0], first[4])  # it does have a memory
