"""Controllers by name: ``quadrl.controllers.load("hover")`` returns a ready controller."""

from __future__ import annotations

from typing import Callable

from quadrl.controllers.base import Controller, HoverController, Targets

_FACTORIES: dict[str, Callable[..., Controller]] = {
    "hover": HoverController,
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


__all__ = ["Controller", "HoverController", "Targets", "available", "load", "register"]
