"""The half-turn symmetry of the plus-shaped quadrotor, and a policy averaged over it.

Why. Turn a flight by 180 degrees about the vertical through its target and relabel the motors
1 <-> 3, 2 <-> 4 (motor 1 on +y, 2 on -x, 3 on -y, 4 on +x, :func:`quadrl.sim.dynamics.rotor_wrench`;
1 and 3 spin the same way, so the yaw torque is kept): the physics are the same, and the SPEC 3
observation becomes

    (e_x, e_y, e_z, e_psi, phi, theta, u, v, w, p, q, r) -> (-e_x, -e_y, e_z, e_psi, -phi, -theta, -u, -v, w, -p, -q, r)

(the world turns by pi and the body frame with it, so the yaw error is kept; roll, pitch, the
horizontal body velocities and rates change sign). Call this map ``M`` on observations and ``P`` on
the motor actions (``a -> a[[2, 3, 0, 1]]``). A controller that respects the symmetry has
``pi(M x) = P pi(x)``; a trained network need not, and the shipped adaptive one does not: on the
paper's vehicles it comes to rest about 0.4 m off its target, always to +x (README "Adaptive
controller"). Averaging the network with its mirror image,

    pi_sym(x) = 0.5 * (pi(x) + P pi(M x))          (P and M are their own inverses)

gives a controller that respects it exactly (``pi_sym(M x) = P pi_sym(x)``, bit for bit: the sum
is the same two float32 numbers in the other order), and any constant bias the network has
toward one side cancels against its mirror: the resting offset goes, the vertical one (the axis
the half turn keeps) is the position integral's to take. It costs a second pass of the network
per step. What it buys was measured: README "Adaptive controller".

The adaptive controller's input row (:mod:`quadrl.policy.history`) mirrors entry by entry: each
observation of the window by ``M``, each past action by ``P``, the period as it is.
:func:`mirror_table` gives, for a row of width ``W``, the source column and sign of each mirrored
column, the one table the Python controller, the ONNX graph and the C code all read.
"""

from __future__ import annotations

import numpy as np

from quadrl.policy.history import ACT_WIDTH, OBS_WIDTH

HALF_TURN = "half-turn"
"""The one symmetry a policy file can ask for (metadata ``"symmetry": "half-turn"``)."""
SYMMETRIES = (HALF_TURN,)

OBS_SIGN = np.array([-1, -1, 1, 1, -1, -1, -1, -1, 1, -1, -1, 1], np.float32)
"""``M`` on one SPEC 3 observation: the sign of each of its 12 entries under the half turn [derived:
world turned by pi, body relabelled; checked against the simulator in tests/test_symmetry.py]."""
ACTION_SOURCE = np.array([2, 3, 0, 1], np.int64)
"""``P`` on the motor actions: mirrored action ``k`` is action ``ACTION_SOURCE[k]`` [derived: SPEC 1's
plus frame, motor 1 on +y, 2 on -x, 3 on -y, 4 on +x; 1 and 3 spin alike]."""

SYMMETRIC_CONTROLLERS = ("fully-learned", "fixed", "adaptive")
"""The learned controllers whose actions are the four motors (the cascade's are velocity setpoints)."""


def symmetry_from_metadata(metadata: dict, controller: str, where: str = "policy metadata") -> str | None:
    """The symmetry a policy file's metadata asks its controller to be averaged over
    (``symmetry``: :data:`HALF_TURN`), or None; one line naming the file and the field for
    anything else."""
    value = metadata.get("symmetry")
    if value is None:
        return None
    if value not in SYMMETRIES:
        raise ValueError(f"{where}: symmetry = {value!r} must be one of {list(SYMMETRIES)} or null")
    if controller not in SYMMETRIC_CONTROLLERS:
        raise ValueError(f"{where}: symmetry = {value!r} is for controllers that command the motors "
                         f"({', '.join(SYMMETRIC_CONTROLLERS)}), not {controller!r}")
    return value


def mirror_table(history: int | None) -> tuple[np.ndarray, np.ndarray]:
    """``(source, sign)`` for the actor's input row: mirrored column ``k`` is
    ``sign[k] * row[source[k]]``. ``history``: the adaptive window (:mod:`quadrl.policy.history`'s
    layout), None for the 12 values of the paper's policies."""
    if history is None:
        return np.arange(OBS_WIDTH, dtype=np.int64), OBS_SIGN.copy()
    k = int(history)
    width = OBS_WIDTH + k * (OBS_WIDTH + ACT_WIDTH) + 1
    source = np.arange(width, dtype=np.int64)
    sign = np.ones(width, np.float32)
    for j in range(k + 1):  # o_t, then o_(t-1) .. o_(t-K)
        sign[OBS_WIDTH * j : OBS_WIDTH * (j + 1)] = OBS_SIGN
    actions = OBS_WIDTH * (k + 1)
    for j in range(k):  # a_(t-1) .. a_(t-K): the motors relabelled, no sign
        start = actions + ACT_WIDTH * j
        source[start : start + ACT_WIDTH] = start + ACTION_SOURCE
    return source, sign


def mirror_rows(rows: np.ndarray, table: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``M`` on input rows ``(N, W)`` (float32), by :func:`mirror_table`'s ``table``."""
    source, sign = table
    return np.asarray(rows, np.float32)[:, source] * sign


def symmetric_actions(actions: np.ndarray, mirrored_actions: np.ndarray) -> np.ndarray:
    """``0.5 * (pi(x) + P pi(M x))`` in float32, from the network's actions on the rows and on their
    mirror images (the exports compute the same two float32 operations)."""
    a = np.asarray(actions, np.float32)
    b = np.asarray(mirrored_actions, np.float32)[:, ACTION_SOURCE]
    return np.float32(0.5) * (a + b)
