"""The adaptive controller's input: the SPEC 3 observation now, a window of the last ``K``
observations and actions before it, and the control period.

The same :class:`HistoryWindow` builds the input in training (:mod:`quadrl.rl.adaptive`) and in
flight (:class:`quadrl.policy.inputs.ActorInputs`, which
:class:`quadrl.controllers.learned.LearnedController` flies), so the two cannot drift apart.

Layout of one row (float32), for ``K = history`` steps:

=====================  ==========================================================
columns                meaning
=====================  ==========================================================
0-11                   the observation now, ``o_t`` (SPEC 3)
12 .. 12 + 12K - 1     ``o_(t-1), ..., o_(t-K)``, newest first
12 + 12K .. 12 + 16K   ``a_(t-1), ..., a_(t-K)``, newest first (normalized motors)
12 + 16K               the control period over 25 ms (1 at 40 Hz, 0.4 at 100 Hz)
13 + 16K .. 16 + 16K   only with ``allocation_input``: each motor's estimated deficit
                       ``1 - e`` (:mod:`quadrl.policy.allocation`; 0: healthy), as the
                       allocation held it when the actor acts
=====================  ==========================================================

Why a stacked window and not a recurrent encoder [chosen]: the replay buffer stays one row per
transition (no sequences, no burn-in of a hidden state), the network stays the MLP every other
learned controller flies (the same exports, the same batch-independent inference), and the
window is what the vehicle's response to its own commands needs: at 40 Hz, 8 steps are 0.2 s,
longer than the motor delay's time constant (36 ms) and the latencies of the stress suite
(up to 0.1 s). What the window buys is measured by training the same controller with ``K = 0``
(README, "Adaptive controller").

At the first step of an episode the window holds that first observation ``K`` times and the
hover action 0 (what a flight controller on the ground has seen: nothing has happened yet).
"""

from __future__ import annotations

import numpy as np

OBS_WIDTH = 12  # [SPEC 3]
ACT_WIDTH = 4  # [SPEC 3]
DEFICIT_WIDTH = 4
"""Columns of the motor allocation's estimated deficits (``allocation_input``) [derived: one per
motor, in the actions' order, SPEC 3]."""
HISTORY_RANGE = (0, 64)
"""History lengths accepted (control steps) [chosen: 64 steps are 1.6 s at 40 Hz, past any delay
worth inferring; 0 is the ablation without a history]."""
PERIOD_SCALE_S = 0.025
"""The control period enters as ``dt / 25 ms`` [chosen: 1 at the experiments' 40 Hz]."""


def check_history(history) -> int:
    """``history`` as an int in :data:`HISTORY_RANGE`, or one line saying what is allowed."""
    lo, hi = HISTORY_RANGE
    if isinstance(history, (bool, np.bool_)) or not isinstance(history, (int, np.integer)) or not lo <= history <= hi:
        raise ValueError(f"history = {history!r} must be a whole number of control steps in [{lo}, {hi}] (0: no history)")
    return int(history)


def period_entry(dt: float) -> np.float32:
    """The input row's last entry for a control period ``dt`` (s): ``float32(dt / 25 ms)``, the
    division in double (the exports compute it the same way)."""
    return np.float32(dt / PERIOD_SCALE_S)


def input_width(history: int, deficits: bool = False) -> int:
    """Width of the adaptive actor's input for a window of ``history`` steps (and, with
    ``deficits``, the allocation's four estimated deficits after it)."""
    return OBS_WIDTH + check_history(history) * (OBS_WIDTH + ACT_WIDTH) + 1 + (DEFICIT_WIDTH if deficits else 0)


class HistoryWindow:
    """The last ``history`` observations and actions of ``n`` vehicles, and the input rows they make."""

    def __init__(self, n: int, history: int, dt: float):
        self.n = int(n)
        self.history = check_history(history)
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s must be finite and > 0")
        self.period = period_entry(dt)
        self.observations = np.zeros((self.n, self.history, OBS_WIDTH), np.float32)
        self.actions = np.zeros((self.n, self.history, ACT_WIDTH), np.float32)

    def reset(self, index, obs: np.ndarray) -> None:
        """New episodes for the vehicles at ``index``, whose first observations are ``obs`` ``(len(index), 12)``."""
        index = np.atleast_1d(np.asarray(index, dtype=np.int64))
        self.observations[index] = np.asarray(obs, np.float32)[:, None, :]
        self.actions[index] = 0.0

    def inputs(self, obs: np.ndarray, estimates: np.ndarray | None = None) -> np.ndarray:
        """The ``(n, width)`` input rows for the observations now ``obs`` ``(n, 12)``; with
        ``estimates`` (the allocation's efficiencies ``(n, 4)``), their deficits ``1 - e`` last."""
        n = self.n
        parts = [
            np.asarray(obs, np.float32).reshape(n, OBS_WIDTH),
            self.observations.reshape(n, -1),
            self.actions.reshape(n, -1),
            np.full((n, 1), self.period, np.float32),
        ]
        if estimates is not None:
            parts.append((1.0 - np.asarray(estimates, np.float64)).astype(np.float32).reshape(n, DEFICIT_WIDTH))
        return np.concatenate(parts, axis=1)

    def push(self, obs: np.ndarray, action: np.ndarray) -> None:
        """Remember the observation ``obs`` the vehicles acted on and the ``action`` they took."""
        if self.history == 0:
            return
        self.observations[:, 1:] = self.observations[:, :-1]
        self.observations[:, 0] = obs
        self.actions[:, 1:] = self.actions[:, :-1]
        self.actions[:, 0] = np.clip(action, -1.0, 1.0)
