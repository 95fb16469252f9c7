"""quadrl: robust, parameter-agnostic low-level quadrotor control.

Importing the package registers the Gymnasium environments ``quadrl/Waypoint-v0`` and
``quadrl/PayloadCourse-v0``.
"""

__version__ = "0.1.0"

from quadrl import envs as _envs  # noqa: E402,F401  (registers the environments)
