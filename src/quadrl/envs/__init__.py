"""The paper's tasks as Gymnasium environments (registered on ``import quadrl``)."""

import gymnasium

from quadrl.envs.core import BOX_HALF_WIDTH_M, CoreConfig, Failure, QuadrotorCore
from quadrl.envs.gym_envs import (
    PayloadCourseEnv,
    PayloadCourseVectorEnv,
    QuadrotorEnv,
    QuadrotorVectorEnv,
    WaypointEnv,
    WaypointVectorEnv,
)
from quadrl.envs.tasks import PayloadCourseTask, Phase, WaypointTask

ENV_IDS = ("quadrl/Waypoint-v0", "quadrl/PayloadCourse-v0")


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent)."""
    for env_id, single, vector in (
        (ENV_IDS[0], "WaypointEnv", "WaypointVectorEnv"),
        (ENV_IDS[1], "PayloadCourseEnv", "PayloadCourseVectorEnv"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"quadrl.envs.gym_envs:{single}",
                vector_entry_point=f"quadrl.envs.gym_envs:{vector}",
            )


register_envs()

__all__ = [
    "BOX_HALF_WIDTH_M",
    "ENV_IDS",
    "CoreConfig",
    "Failure",
    "PayloadCourseEnv",
    "PayloadCourseTask",
    "PayloadCourseVectorEnv",
    "Phase",
    "QuadrotorCore",
    "QuadrotorEnv",
    "QuadrotorVectorEnv",
    "WaypointEnv",
    "WaypointTask",
    "WaypointVectorEnv",
    "register_envs",
]
