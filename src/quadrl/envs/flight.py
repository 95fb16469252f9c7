"""The one flight loop: every vehicle of a vector environment flies once, from its reset to the
step its episode ends. The experiment protocol (:func:`quadrl.eval.protocol.fly_batch`), the
pose PID's tuning fitness (:func:`quadrl.tune.fitness.pose_scores`) and the training runs' test
flights (:mod:`quadrl.rl.train`) all fly through it, so a vehicle is flown, coasted and ended in
one way everywhere.

A vehicle whose episode has ended coasts on until the last one ends: it shows the controller a
neutral (zero) observation and gets zero actions, so its state, and the controller's memory of
it, stay finite, and the other vehicles' flights are untouched (vehicles and controllers act row
by row). Its result is taken at the step it ended (``FlightStep.ended``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class FlightStep:
    """What one step of :func:`fly_once` gave, all vehicles; the first one (``step == 0``) is the
    reset, with zero rewards and nothing ended."""

    step: int
    obs: np.ndarray
    """``(N, 12)`` the observations after the step (for an ended vehicle, its final one)."""
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict
    flying: np.ndarray
    """``(N,)`` vehicles still flying during this step (they ended at it or fly on)."""
    ended: np.ndarray
    """``(N,)`` vehicles whose episode ended at this step: their result is this step's."""


Act = Callable[[np.ndarray, dict], np.ndarray]
"""``act(obs, info) -> actions (N, 4)``: the observations of every vehicle (zeros for those that
have ended) and the ``info`` that came with them."""


def fly_once(env, act: Act, *, seed=None, options: dict | None = None,
             on_step: Callable[[FlightStep], None] | None = None) -> np.ndarray:
    """Reset ``env`` (``seed``, ``options`` as its ``reset``) and fly each of its vehicles until its
    episode ends (terminated or truncated), calling ``on_step`` after the reset and after every
    step. Returns ``(N,)`` the step at which each vehicle's flight ended.

    ``env`` is any vector environment of this package, wrapped or not (autoreset on or off: only
    each vehicle's first episode counts); every task of the package ends by its time limit."""
    obs, info = env.reset(seed=seed, options=options)
    n = env.num_envs
    flying = np.ones(n, dtype=bool)
    end_step = np.zeros(n, dtype=np.int64)
    nothing = np.zeros(n, dtype=bool)
    if on_step is not None:
        on_step(FlightStep(0, obs, np.zeros(n), nothing, nothing, info, flying.copy(), nothing))
    step = 0
    while flying.any():
        if flying.all():
            action = act(obs, info)
        else:
            action = np.array(act(np.where(flying[:, None], obs, np.zeros((), dtype=obs.dtype)), info), dtype=np.float64)
            action[~flying] = 0.0
        obs, reward, terminated, truncated, info = env.step(action)
        step += 1
        ended = flying & (terminated | truncated)
        end_step[ended] = step
        if on_step is not None:
            on_step(FlightStep(step, obs, reward, terminated, truncated, info, flying.copy(), ended))
        flying &= ~ended
    return end_step
