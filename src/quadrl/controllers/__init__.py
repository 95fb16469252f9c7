"""Controllers by name: ``quadrl.controllers.load("pose-pid")`` returns a ready controller.

``hover`` (open loop, every motor at 5323 RPM), ``pose-pid`` (tuned gains; ``gains="paper-pose"``
for the paper's), ``velocity-pid`` (holds zero velocity; the cascade's inner loop), and the SAC
policies ``fully-learned``, ``fixed`` and ``cascade`` (``policy=PATH`` for one of your own).
"""

from __future__ import annotations

from typing import Callable

from quadrl.controllers.base import Controller, HoverController, Targets
from quadrl.controllers.pose_pid import PosePID, VelocityPID


def _learned(name: str) -> Callable[..., Controller]:
    def factory(policy=None) -> Controller:
        from quadrl.controllers.learned import LearnedController  # imports torch only when needed

        return LearnedController(name, policy)

    return factory


_FACTORIES: dict[str, Callable[..., Controller]] = {
    "hover": HoverController,
    "pose-pid": PosePID,
    "velocity-pid": VelocityPID,
    "fully-learned": _learned("fully-learned"),
    "fixed": _learned("fixed"),
    "cascade": _learned("cascade"),
}


def available() -> list[str]:
    """Names :func:`load` accepts."""
    return sorted(_FACTORIES)


def register(name: str, factory: Callable[..., Controller]) -> None:
    """Make ``load(name)`` call ``factory()``."""
    _FACTORIES[name] = factory


def load(name: str, **kwargs) -> Controller:
    """A ready controller by name (see :func:`available`)."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(f"controller {name!r} is unknown; choose one of {available()}") from None
    return factory(**kwargs)


__all__ = ["Controller", "HoverController", "PosePID", "Targets", "VelocityPID", "available", "load", "register"]
