"""The controller interface: batch-first, one call per control step for ``N`` vehicles.

A controller maps the observation of SPEC.md section 3 (``(N, 12)``, possibly noisy) to
normalized motor actions ``(N, 4)`` in [-1, 1]. Controllers that plan (the pose PID follows its
own trajectory) also read :class:`Targets`: where each vehicle is asked to go, and which
vehicles got a new target at this step.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

OBS_WIDTH = 12
"""Width of the observation of SPEC 3 that every controller reads."""


def check_observations(obs, n: int | None, controller: str) -> np.ndarray:
    """``obs`` as a float array ``(n, 12)``, or ``ValueError`` naming the controller, what came and
    what is allowed: a batch of another size than the one ``reset(n, dt)`` announced, another
    width, or a non-finite value (a NaN observation must never become a NaN action unnoticed)."""
    try:
        arr = np.asarray(obs, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{controller}: observations must be numbers of shape (N, {OBS_WIDTH}), got {type(obs).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != OBS_WIDTH:
        raise ValueError(f"{controller}: observations must have shape (N, {OBS_WIDTH}) (SPEC 3), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{controller}: got a batch of {arr.shape[0]} observations after reset({n}, dt); "
                         f"call reset with the batch size first")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"{controller}: observation [{i}, {j}] = {float(arr[i, j])} is not finite; controllers need finite observations")
    return arr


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
