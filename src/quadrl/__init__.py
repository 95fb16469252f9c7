"""quadrl: robust, parameter-agnostic low-level quadrotor control.

Importing the package registers the Gymnasium environments ``quadrl/Waypoint-v0`` and
``quadrl/PayloadCourse-v0`` (by entry-point strings: the simulator loads on the first ``make``).
The subpackages load on first use, so ``import quadrl; quadrl.controllers.load("pose-pid")``
works and ``import quadrl`` stays light (``quadrl --help`` is instant).
"""

import importlib
import importlib.util

__version__ = "0.1.0"


def _register_envs() -> None:
    """Register the environments without importing them (``quadrl.envs.register_envs`` does the
    same, idempotently, when the simulator loads)."""
    import gymnasium

    from quadrl.names import ENV_ENTRY_POINTS

    for env_id, (single, vector) in ENV_ENTRY_POINTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=single, vector_entry_point=vector)


def __getattr__(name: str):
    """``quadrl.controllers`` (any subpackage or module) imported on first use."""
    if not name.startswith("_") and importlib.util.find_spec(f"quadrl.{name}") is not None:
        return importlib.import_module(f"quadrl.{name}")
    raise AttributeError(f"module 'quadrl' has no attribute {name!r}")


_register_envs()
