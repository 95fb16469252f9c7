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
from quadrl.envs.gym_envs import ENV_CLASSES
from quadrl.envs.tasks import TASKS, PayloadCourseTask, Phase, TaskSpec, WaypointTask, get_task

ENV_IDS = tuple(spec.env_id for spec in TASKS.values())


def register_envs() -> None:
    """Register the environments of :data:`TASKS` with Gymnasium (idempotent)."""
    for name, spec in TASKS.items():
        single, vector = ENV_CLASSES[name]
        if spec.env_id not in gymnasium.registry:
            gymnasium.register(
                id=spec.env_id,
                entry_point=f"quadrl.envs.gym_envs:{single.__name__}",
                vector_entry_point=f"quadrl.envs.gym_envs:{vector.__name__}",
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
    "TASKS",
    "TaskSpec",
    "get_task",
    "QuadrotorCore",
    "QuadrotorEnv",
    "QuadrotorVectorEnv",
    "WaypointEnv",
    "WaypointTask",
    "WaypointVectorEnv",
    "register_envs",
]
