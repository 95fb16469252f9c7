"""The controller interface: batch-first, one call per control step for ``N`` vehicles.

A controller maps the observation of SPEC.md section 3 (``(N, 12)``, possibly noisy) to
normalized motor actions ``(N, 4)`` in [-1, 1]. Controllers that plan (the pose PID follows its
own trajectory) also read :class:`Targets`: where each vehicle is asked to go, and which
vehicles got a new target at this step.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np


class Targets(NamedTuple):
    """What a controller may know about the task's targets, per vehicle."""

    position: np.ndarray
    """``(N, 3)`` target position, world frame (m)."""
    yaw: np.ndarray
    """``(N,)`` target yaw (rad)."""
    changed: np.ndarray
    """``(N,)`` bool: the target is new at this step (episode start or next waypoint)."""


@runtime_checkable
class Controller(Protocol):
    """A batch controller. ``reset(n, dt)`` before the first step of ``N`` new flights at a
    control period of ``dt`` seconds; then ``act`` once per step."""

    name: str

    def reset(self, n: int, dt: float) -> None: ...

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray: ...


class HoverController:
    """Every motor at the fixed vehicle's hover speed (action 0), whatever it observes: the
    trivial open-loop controller, a floor for every other one and a fixture for tests."""

    name = "hover"

    def reset(self, n: int, dt: float) -> None:
        self.n = n

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        return np.zeros((obs.shape[0], 4), dtype=np.float32)
