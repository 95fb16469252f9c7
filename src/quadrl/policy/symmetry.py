"""The symmetries of the plus-shaped quadrotor, and a policy averaged over them.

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

The diagonal reflections. Reflect a flight in the vertical plane x = y through its target: a
reflection turns every propeller's sense, and relabelling the motors 1 <-> 4, 2 <-> 3 (neighbours,
which spin opposite ways) gives the vehicle back, its yaw negated (the quaternion ``(w, x, y, z) ->
(w, -y, -x, -z)``, the body rates ``(p, q, r) -> (-q, -p, -r)``, the torques as ``rotor_wrench``
gives them: checked in tests/test_symmetry.py). It holds for every vehicle the simulator has
(``Ixx = Iyy``, four equal arms), the state exactly; the observation's Euler angles only to first
order in the tilt (ZYX angles of the reflected attitude are ZXY ones of the original: roll and
pitch trade places with a second-order correction, 0.01 rad at 0.2 rad of roll and pitch), so
the linear map below is the reflection of a near-level flight:

    (e_x, e_y, e_z, e_psi, phi, theta, u, v, w, p, q, r) -> (e_y, e_x, e_z, -e_psi, -theta, -phi, v, u, w, -q, -p, -r)

With the half turn it makes a group of four (the identity, the half turn, the reflections in x = y
and in x = -y; the maps commute). ``"half-turn+diagonals"`` averages the network over all four,

    pi_sym(x) = 0.25 * ((pi(x) + P_h pi(M_h x)) + (P_d pi(M_d x) + P_a pi(M_a x)))

a controller that respects the four maps bit for bit (each permutes the four terms within the
pairs or swaps the pairs, and float addition commutes), in which a bias of the yaw or between
roll and pitch cancels as well. It costs four passes of the network per step.

The adaptive controller's input row (:mod:`quadrl.policy.history`) mirrors entry by entry: each
observation of the window by ``M``, each past action by ``P``, the period as it is.
:func:`mirror_table` gives, for a row of width ``W``, the source column and sign of each mirrored
column, the one table the Python controller, the ONNX graph and the C code all read.
"""

from __future__ import annotations

import numpy as np

from quadrl.policy.history import ACT_WIDTH, DEFICIT_WIDTH, OBS_WIDTH, input_width

HALF_TURN = "half-turn"
"""Averaged over the half turn (metadata ``"symmetry": "half-turn"``)."""
HALF_TURN_AND_DIAGONALS = "half-turn+diagonals"
"""Averaged over the half turn and the two diagonal reflections (``"symmetry": "half-turn+diagonals"``)."""
SYMMETRIES = (HALF_TURN, HALF_TURN_AND_DIAGONALS)
"""What a policy file's ``symmetry`` may ask for."""

OBS_SIGN = np.array([-1, -1, 1, 1, -1, -1, -1, -1, 1, -1, -1, 1], np.float32)
"""``M`` on one SPEC 3 observation: the sign of each of its 12 entries under the half turn [derived:
world turned by pi, body relabelled; checked against the simulator in tests/test_symmetry.py]."""
ACTION_SOURCE = np.array([2, 3, 0, 1], np.int64)
"""``P`` on the motor actions: mirrored action ``k`` is action ``ACTION_SOURCE[k]`` [derived: SPEC 1's
plus frame, motor 1 on +y, 2 on -x, 3 on -y, 4 on +x; 1 and 3 spin alike]."""

DIAGONAL_OBS_SOURCE = np.array([1, 0, 2, 3, 5, 4, 7, 6, 8, 10, 9, 11], np.int64)
"""The reflection in x = y on one observation: the entry each mirrored entry reads (sign below) [derived]."""
DIAGONAL_OBS_SIGN = np.array([1, 1, 1, -1, -1, -1, 1, 1, 1, -1, -1, -1], np.float32)
"""The reflection in x = y on one observation: mirrored entry ``k`` is ``DIAGONAL_OBS_SIGN[k] *
obs[DIAGONAL_OBS_SOURCE[k]]`` [derived: e_x <-> e_y, u <-> v, roll <-> -pitch, rates ``(-q, -p, -r)``,
yaw error negated; to first order in the tilt, checked against the simulator in tests/test_symmetry.py]."""
DIAGONAL_ACTION_SOURCE = np.array([3, 2, 1, 0], np.int64)
"""The reflection's motors: 1 <-> 4, 2 <-> 3 [derived: neighbours spin opposite ways, as a reflection needs]."""


MAPS: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
    "half-turn": (np.arange(OBS_WIDTH, dtype=np.int64), OBS_SIGN, ACTION_SOURCE),
    "diagonal": (DIAGONAL_OBS_SOURCE, DIAGONAL_OBS_SIGN, DIAGONAL_ACTION_SOURCE),
    # the half turn after the diagonal reflection (they commute)
    "anti-diagonal": (DIAGONAL_OBS_SOURCE, DIAGONAL_OBS_SIGN * OBS_SIGN[DIAGONAL_OBS_SOURCE], ACTION_SOURCE[DIAGONAL_ACTION_SOURCE]),
}
"""Each map other than the identity as ``(obs_source, obs_sign, action_source)`` on one observation
and one action [derived: the constants above]."""

ELEMENTS = {HALF_TURN: ("half-turn",), HALF_TURN_AND_DIAGONALS: ("half-turn", "diagonal", "anti-diagonal")}
"""The maps other than the identity each symmetry averages over, in the order the four-term sum
pairs them: ``(identity + half turn) + (diagonal + anti-diagonal)`` [derived: the group the
half turn and the reflection in x = y generate]."""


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


def mirror_table(history: int | None, element: str = "half-turn", deficits: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(source, sign)`` for the actor's input row: mirrored column ``k`` is
    ``sign[k] * row[source[k]]``. ``history``: the adaptive window (:mod:`quadrl.policy.history`'s
    layout), None for the 12 values of the paper's policies; ``element``: ``"half-turn"``,
    ``"diagonal"`` or ``"anti-diagonal"``; ``deficits``: the row ends with the allocation's four
    estimated deficits, which are the motors' and so relabelled as the actions are."""
    if element not in MAPS:
        raise ValueError(f"element = {element!r} must be one of {list(MAPS)}")
    obs_source, obs_sign, action_source = MAPS[element]
    if history is None:
        return obs_source.copy(), obs_sign.copy()
    k = int(history)
    width = input_width(k, deficits)
    source = np.arange(width, dtype=np.int64)
    sign = np.ones(width, np.float32)
    for j in range(k + 1):  # o_t, then o_(t-1) .. o_(t-K)
        source[OBS_WIDTH * j : OBS_WIDTH * (j + 1)] = OBS_WIDTH * j + obs_source
        sign[OBS_WIDTH * j : OBS_WIDTH * (j + 1)] = obs_sign
    actions = OBS_WIDTH * (k + 1)
    for j in range(k):  # a_(t-1) .. a_(t-K): the motors relabelled, no sign
        start = actions + ACT_WIDTH * j
        source[start : start + ACT_WIDTH] = start + action_source
    if deficits:
        start = width - DEFICIT_WIDTH
        source[start:] = start + action_source
    return source, sign


def mirror_tables(symmetry: str, history: int | None, deficits: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(source, sign, action_source)`` of each map ``symmetry`` averages over besides the
    identity (:data:`ELEMENTS`' order): the row's table (:func:`mirror_table`) and the motors of
    the network's action on the mirrored row (mirrored action ``k`` is its ``action_source[k]``)."""
    if symmetry not in ELEMENTS:
        raise ValueError(f"symmetry = {symmetry!r} must be one of {list(SYMMETRIES)}")
    return [(*mirror_table(history, name, deficits), MAPS[name][2].copy()) for name in ELEMENTS[symmetry]]


def mirror_rows(rows: np.ndarray, table: tuple[np.ndarray, ...]) -> np.ndarray:
    """``M`` on input rows ``(N, W)`` (float32), by :func:`mirror_table`'s ``table`` (or a
    :func:`mirror_tables` entry)."""
    source, sign = table[0], table[1]
    return np.asarray(rows, np.float32)[:, source] * sign


def symmetric_actions(actions: np.ndarray, mirrored_actions: list, action_sources: list) -> np.ndarray:
    """The average of the network's actions on the rows and, relabelled, on their mirror images, in
    float32 in the order the exports compute it: ``0.5 * (a + b[:, P])`` for the half turn,
    ``0.25 * ((a + b[:, P_h]) + (c[:, P_d] + d[:, P_a]))`` for the group of four.
    ``mirrored_actions``: one array per map (:func:`mirror_tables`' order); ``action_sources``:
    each map's motors."""
    if len(mirrored_actions) != len(action_sources):
        raise ValueError(f"{len(mirrored_actions)} mirrored actions for {len(action_sources)} maps")
    a = np.asarray(actions, np.float32)
    terms = [np.asarray(m, np.float32)[:, src] for m, src in zip(mirrored_actions, action_sources)]
    if len(terms) == 1:
        return np.float32(0.5) * (a + terms[0])
    if len(terms) == 3:
        return np.float32(0.25) * ((a + terms[0]) + (terms[1] + terms[2]))
    raise ValueError(f"{len(terms)} mirrored actions: a symmetry averages over 1 or 3 maps besides the identity")


def averaged_actions(network, rows: np.ndarray, tables: list) -> np.ndarray:
    """The network averaged over its mirror images: ``network`` (float32 rows ``(M, W)`` -> actions
    ``(M, 4)``) run once on the rows and their images under each of ``tables``
    (:func:`mirror_tables`) stacked, then :func:`symmetric_actions`."""
    rows = np.asarray(rows, np.float32)
    n = len(rows)
    every = network(np.concatenate([rows, *(mirror_rows(rows, t) for t in tables)]))
    return symmetric_actions(every[:n], [every[n * (j + 1) : n * (j + 2)] for j in range(len(tables))],
                             [t[2] for t in tables])
