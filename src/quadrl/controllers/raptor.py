"""RAPTOR, the foundation policy for quadrotor control (PyPI ``foundation-policy``, MIT), as an
outside peer: a GRU policy trained over about 1000 simulated quadrotors at 100 Hz, with
torque-to-inertia 40-1200 rad/s^2 and thrust-to-weight 1.5-5 (SPEC 10).

The adapter maps our SPEC 3 observation to its 22 inputs and its 4 outputs to our motors:

- Frames: both FLU, world z up. Its body frame is ours yawed by +45 degrees (``Q = Rz(+45)``),
  which makes our plus frame its X frame. We also present the world yawed by -45 degrees, so that
  our target attitude (yaw 0) is its identity [chosen: it flies to the identity rotation; with the
  world as it is, it would settle at our yaw -45 degrees, outside the course's steadiness test].
  Gravity is along z, so this change of world axes changes no physics.
- Inputs: position relative to the target, the body-to-world rotation matrix row by row, the
  world-frame velocity, body rates and its own previous action: ``Q^T e``, ``Q^T R Q``, ``Q^T v``,
  ``Q^T omega``, ``a_prev``.
- Outputs, ordered front-right, back-right, back-left, front-left (yaw reactions -z, +z, -z, +z):
  our motors 4, 3, 2, 1 (yaw reactions of ours 1-4: +, -, +, -), so our action is its action
  reversed; ``Omega = 10646 (a + 1) / 2`` RPM is exactly our ``5323 (1 + a)``, so values pass as
  they are.
- The hidden state and the previous action (zeros) are reset with every episode (:meth:`reset`).
"""

from __future__ import annotations

import importlib.util

import numpy as np

from quadrl.controllers.base import Targets, check_observations
from quadrl.envs.observation import BODY_RATES, BODY_VEL, E_POS, EULER_ERROR

INSTALL_HINT = "RAPTOR needs the optional extra: pip install 'quadrl[peers]' (PyPI foundation-policy)"

_C, _S = np.cos(np.pi / 4), np.sin(np.pi / 4)
FRAME_YAW = np.array([[_C, -_S, 0.0], [_S, _C, 0.0], [0.0, 0.0, 1.0]])
"""``Q = Rz(+45 degrees)``: RAPTOR's body axes in ours [SPEC 10]."""


def raptor_available() -> bool:
    """Whether the ``foundation-policy`` package is installed (without importing it)."""
    return importlib.util.find_spec("foundation_policy") is not None


def rotation_matrices(euler: np.ndarray) -> np.ndarray:
    """Body-to-world rotations ``(N, 3, 3)`` of ZYX Euler angles ``(N, 3)`` (roll, pitch, yaw)."""
    phi, theta, psi = euler[:, 0], euler[:, 1], euler[:, 2]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.stack([
        np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], axis=-1),
        np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], axis=-1),
        np.stack([-st, ct * sf, ct * cf], axis=-1),
    ], axis=1)


def raptor_observation(obs: np.ndarray, previous_action: np.ndarray) -> np.ndarray:
    """Our ``(N, 12)`` observations and RAPTOR's previous actions ``(N, 4)`` -> its ``(N, 22)`` inputs."""
    euler = obs[:, EULER_ERROR]
    rot = rotation_matrices(euler)
    q = FRAME_YAW
    velocity_world = np.einsum("nij,nj->ni", rot, obs[:, BODY_VEL])
    return np.concatenate([
        obs[:, E_POS] @ q,  # Q^T e, row-vector form
        (q.T @ rot @ q).reshape(-1, 9),
        velocity_world @ q,
        obs[:, BODY_RATES] @ q,
        previous_action,
    ], axis=1)


class RaptorController:
    """The RAPTOR foundation policy as a batch controller (direct motor commands)."""

    name = "raptor"

    def __init__(self):
        try:
            from foundation_policy import Raptor
        except ImportError:
            raise ValueError(INSTALL_HINT) from None
        self.policy = Raptor()
        self.n: int | None = None

    def reset(self, n: int, dt: float) -> None:
        self.n = int(n)
        self.policy.reset()
        self.previous = np.zeros((self.n, 4))

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        obs = check_observations(obs, self.n, self.name)
        action = np.asarray(self.policy.evaluate_step(raptor_observation(obs, self.previous)), dtype=np.float64)
        action = np.clip(action, -1.0, 1.0)
        self.previous = action
        return action[:, ::-1].astype(np.float32)
