"""Controllers by name: ``quadrl.controllers.load("pose-pid")`` returns a ready controller.

``hover`` (open loop, every motor at 5323 RPM), ``pose-pid`` (tuned gains; ``gains="paper-pose"``
for the paper's, or ``gains=PATH`` of a gains file), ``velocity-pid`` (holds zero velocity; the
cascade's inner loop), the SAC policies ``fully-learned``, ``fixed`` and ``cascade`` of the
paper and ``adaptive`` (history-based, both vehicle families; ``policy=PATH`` for one of your own).
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Callable

from quadrl.controllers.base import Controller, HoverController, Targets
from quadrl.controllers.pose_pid import DEFAULT_POSE_GAINS, DEFAULT_VELOCITY_GAINS, PosePID, VelocityPID


def _learned(name: str) -> Callable[..., Controller]:
    def factory(policy=None, integral=True, symmetry=True, allocation=True) -> Controller:
        from quadrl.controllers.learned import LearnedController  # imports torch only when needed

        return LearnedController(name, policy, integral=integral, symmetry=symmetry, allocation=allocation)

    return factory


def _raptor() -> Controller:
    from quadrl.controllers.raptor import RaptorController  # the optional extra, only when asked for

    return RaptorController()


_FACTORIES: dict[str, Callable[..., Controller]] = {
    "hover": HoverController,
    "pose-pid": PosePID,
    "velocity-pid": VelocityPID,
    "fully-learned": _learned("fully-learned"),
    "fixed": _learned("fixed"),
    "cascade": _learned("cascade"),
    "adaptive": _learned("adaptive"),
    "raptor": _raptor,
}


_SHIPPED_GAINS = {"pose-pid": (DEFAULT_POSE_GAINS,), "velocity-pid": (DEFAULT_VELOCITY_GAINS,), "cascade": (DEFAULT_VELOCITY_GAINS,)}
"""The shipped gains each controller flies by default (the cascade's velocity PID, where its policy
file records none)."""


def shipped_files(name: str) -> tuple[Path, ...]:
    """The files ``load(name)`` reads by default (policy, gains, RAPTOR's checkpoint), so that a
    cached result of the shipped controller can tell it was flown with other ones (a re-shipped
    policy). Empty for ``hover``, a registered controller and RAPTOR without its extra."""
    from quadrl.controllers.gains import shipped_gains_path

    files = [shipped_gains_path(g) for g in _SHIPPED_GAINS.get(name, ())]
    if name in ("fully-learned", "fixed", "cascade", "adaptive"):
        from quadrl.controllers.learned import shipped_policy_path

        files.insert(0, shipped_policy_path(name))
    elif name == "raptor":
        import importlib.util

        spec = importlib.util.find_spec("foundation_policy")
        if spec is not None and spec.origin:
            files.append(Path(spec.origin).parent / "blob" / "checkpoint.h5")
    return tuple(files)


def available() -> list[str]:
    """Names :func:`load` accepts."""
    return sorted(_FACTORIES)


def register(name: str, factory: Callable[..., Controller]) -> None:
    """Make ``load(name)`` call ``factory()``."""
    _FACTORIES[name] = factory


def _keywords(factory: Callable[..., Controller]) -> list[str] | None:
    """The keywords ``factory`` accepts; None when it takes any."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature to read: let the factory judge
        return None
    if any(p.kind is p.VAR_KEYWORD for p in parameters):
        return None
    return [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def load(name: str, **kwargs) -> Controller:
    """A ready controller by name (see :func:`available`); ``kwargs`` go to its factory
    (``gains=`` for the PIDs; ``policy=``, ``integral=``, ``symmetry=`` and ``allocation=`` for the learned controllers)."""
    try:
        factory = _FACTORIES[name]
    except (KeyError, TypeError):  # TypeError: an unhashable name
        raise ValueError(f"controller {name!r} is unknown; choose one of {available()}") from None
    accepted = _keywords(factory)
    unknown = sorted(set(kwargs) - set(accepted)) if accepted is not None else []
    if unknown:
        raise ValueError(f"controller {name!r} takes no keyword {', '.join(unknown)}; "
                         f"it accepts {', '.join(accepted) if accepted else 'none'}")
    return factory(**kwargs)


__all__ = ["Controller", "HoverController", "PosePID", "Targets", "VelocityPID", "available", "load", "register", "shipped_files"]
