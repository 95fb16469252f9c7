"""Learned controllers: a trained SAC actor, deterministic (``tanh`` of its mean), 40 Hz.

``fully-learned`` and ``fixed`` map the observation straight to the four motors; ``cascade``
maps it to velocity setpoints that the velocity PID turns into motor commands (paper 3.1).
Policies are the ``policy.pt`` files ``quadrl train`` writes; the shipped ones live in
``quadrl/data/policies``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch

from quadrl.controllers.base import Targets
from quadrl.controllers.gains import PIDGains, gains_from_dict
from quadrl.controllers.pose_pid import VelocityPID
from quadrl.controllers.velocity_commands import velocity_setpoints
from quadrl.rl.sac import Actor

LEARNED = ("fully-learned", "fixed", "cascade")


def shipped_policy_path(name: str) -> Path:
    return Path(str(resources.files("quadrl") / "data" / "policies" / f"{name}.pt"))


def load_actor(path: str | Path) -> tuple[Actor, dict]:
    path = Path(path)
    if not path.exists():
        raise ValueError(f"policy file {path} does not exist; train one with `quadrl train --controller ...`")
    saved = torch.load(path, weights_only=False, map_location="cpu")
    actor = Actor(12, 4, tuple(saved["hidden"]))
    actor.load_state_dict(saved["actor"])
    actor.eval()
    return actor, {k: v for k, v in saved.items() if k != "actor"}


def _trained_gains(metadata: dict) -> PIDGains | None:
    """The velocity gains a cascade policy was trained with (policy files from before they
    were recorded used the shipped ``tuned-velocity``: None)."""
    saved = metadata.get("velocity_gains")
    return gains_from_dict(saved, where="the policy file's velocity_gains") if saved else None


class LearnedController:
    """A trained actor as a batch controller."""

    def __init__(self, name: str = "fully-learned", policy: str | Path | None = None):
        if name not in LEARNED:
            raise ValueError(f"learned controller {name!r} must be one of {LEARNED}")
        self.name = name
        self.actor, self.metadata = load_actor(policy or shipped_policy_path(name))
        self.pid = VelocityPID(_trained_gains(self.metadata)) if name == "cascade" else None

    def reset(self, n: int, dt: float) -> None:
        if self.pid is not None:
            self.pid.reset(n, dt)

    @torch.no_grad()
    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        action = self.actor.deterministic(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy()
        if self.pid is None:
            return action
        velocity, yaw_rate = velocity_setpoints(action)
        return self.pid.track(obs, velocity, yaw_rate, targets)
