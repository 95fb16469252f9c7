"""Learned controllers: a trained SAC actor, deterministic (``tanh`` of its mean), 40 Hz.

``fully-learned`` and ``fixed`` map the observation straight to the four motors; ``cascade``
maps it to velocity setpoints that the velocity PID turns into motor commands (paper 3.1);
``adaptive`` maps the observation and a window of its last observations and actions to the four
motors, at any control rate (trained at 40 and 100 Hz, :mod:`quadrl.rl.adaptive`).
Policies are the ``policy.safetensors`` files ``quadrl train`` writes (format in
:mod:`quadrl.policy.file`: tensors and a JSON header, nothing that runs code); the shipped
ones live in ``quadrl/data/policies``. A file may ask for its network to be averaged with its
mirror images under the vehicle's symmetries (``symmetry``, :mod:`quadrl.policy.symmetry`;
the shipped adaptive policy does): :meth:`LearnedController.actions`.

A row's action does not depend on the batch it is computed in: see :data:`INFERENCE_BLOCK`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from quadrl.controllers.base import Targets, check_observations
from quadrl.controllers.gains import PIDGains, gains_from_dict
from quadrl.controllers.pose_pid import VelocityPID
from quadrl.controllers.velocity_commands import velocity_to_motors
from quadrl.policy.actor import Actor
from quadrl.policy.file import ACT_DIM, as_policy_path, load_policy, shipped_policy_path
from quadrl.policy.inputs import ActorInputs
from quadrl.policy.allocation import AllocationSettings, MotorAllocation
from quadrl.policy.integral import IntegralSettings, PositionIntegral
from quadrl.policy.symmetry import averaged_actions, mirror_tables, symmetry_from_metadata

PAPER_LEARNED = ("fully-learned", "fixed", "cascade")
"""The paper's three learned controllers [paper 3.1]."""
LEARNED = (*PAPER_LEARNED, "adaptive")
"""Every learned controller: the paper's three and the adaptive one, which also reads a window of
its recent observations and actions (:mod:`quadrl.policy.history`)."""

INFERENCE_BLOCK = 128
"""Rows per forward pass of the actor [chosen]. The matrix kernels oneDNN/MKL pick depend on the
number of rows (1-7 rows take other kernels than 128), which moved a row's action by up to
7.5e-7 with the batch size and flipped a payload completion time. Every batch is run as blocks
of exactly this many rows, the last one padded with zeros, so each row's action is the same bit
for bit at every batch size (tests/test_batch_determinism.py). 128 is the protocol's batch size:
there the blocks cost nothing and give the actions of before; a single vehicle pays for a
128-row pass (measured on the 2-core CPU, fully-learned: 0.27 ms per step at batch 128 before
and after; 0.1 ms before, 0.3 ms after at batch 1)."""


def load_actor(path: str | Path, controller: str | None = None) -> tuple[Actor, dict]:
    """The actor of a policy file and the file's metadata. ``controller``: refuse a policy
    trained for another one. ``ValueError`` (one line) for a missing, damaged or foreign file."""
    state, metadata = load_policy(path, controller)
    actor = Actor(metadata["obs_dim"], ACT_DIM, tuple(metadata["hidden"]))
    actor.load_state_dict(state)
    actor.eval()
    actor.requires_grad_(False)
    return actor, metadata


def _trained_gains(metadata: dict, path: Path) -> PIDGains | None:
    """The velocity gains a cascade policy was trained with (policy files from before they
    were recorded used the shipped ``tuned-velocity``: None)."""
    saved = metadata.get("velocity_gains")
    return gains_from_dict(saved, where=f"policy file {path}: velocity_gains") if saved else None


@torch.no_grad()
def blocked_deterministic(actor: Actor, obs: np.ndarray, block: int = INFERENCE_BLOCK) -> np.ndarray:
    """``actor.deterministic`` of every row of ``obs`` ``(N, width)``, computed in blocks of exactly
    ``block`` rows (the last zero-padded), as float32 ``(N, 4)``: the same bits for a row
    whatever ``N`` is."""
    n = obs.shape[0]
    rows = -(-n // block) * block
    padded = torch.zeros((rows, obs.shape[1]), dtype=torch.float32)
    padded[:n] = torch.from_numpy(np.asarray(obs, dtype=np.float32))
    out = torch.empty((rows, ACT_DIM), dtype=torch.float32)
    for start in range(0, rows, block):
        out[start : start + block] = actor.deterministic(padded[start : start + block])
    return out[:n].numpy()


class LearnedController:
    """A trained actor as a batch controller.

    ``integral`` (default True): the policy reads the target shifted by the integral of its
    position error (:mod:`quadrl.policy.integral`), which removes the steady-state
    offset a static policy holds on vehicles other than the fixed one. False flies the network
    alone, as the paper does.

    ``symmetry`` (default True): average the network with its mirror image where the policy file
    asks for it (:mod:`quadrl.policy.symmetry`); False flies the network as trained.

    ``allocation`` (default True): re-scale the motor commands by in-flight estimates of the
    motors' efficiencies where the policy file asks for it (:mod:`quadrl.policy.allocation`);
    False sends the commands as they are."""

    def __init__(self, name: str = "fully-learned", policy: str | Path | None = None, integral: bool = True,
                 symmetry: bool = True, allocation: bool = True):
        if name not in LEARNED:
            raise ValueError(f"learned controller {name!r} must be one of {LEARNED}")
        if not isinstance(integral, (bool, np.bool_)):
            raise ValueError(f"integral = {integral!r} must be True or False")
        if not isinstance(symmetry, (bool, np.bool_)):
            raise ValueError(f"symmetry = {symmetry!r} must be True or False")
        if not isinstance(allocation, (bool, np.bool_)):
            raise ValueError(f"allocation = {allocation!r} must be True or False")
        self.name = name
        path = shipped_policy_path(name) if policy is None else as_policy_path(policy)
        if policy is None and not path.exists() and name not in PAPER_LEARNED:
            raise ValueError(f"no {name!r} policy is shipped yet: train one with `quadrl train --controller {name}` "
                             f"and load it with policy=PATH (quadrl evaluate/stress/render --policy PATH)")
        self.actor, self.metadata = load_actor(path, name)
        self.pid = VelocityPID(_trained_gains(self.metadata, path)) if name == "cascade" else None
        self.history = int(self.metadata.get("history", 0)) if name == "adaptive" else None
        """The adaptive controller's window (control steps); None for the paper's controllers."""
        self.use_integral = bool(integral)
        self.integral_settings = IntegralSettings.from_metadata(self.metadata, where=f"policy file {path}")
        """The integral's K, R, L: the policy file's ``position_integral``, else the module's."""
        asked = symmetry_from_metadata(self.metadata, name, where=f"policy file {path}")
        self.symmetry = asked if symmetry else None
        """The symmetry the policy file asks the network to be averaged over (``"half-turn"`` or
        ``"half-turn+diagonals"``, :mod:`quadrl.policy.symmetry`) where ``symmetry`` is True, else None."""
        self.allocation_input = self.metadata.get("allocation_input") is True
        """Whether the actor reads the allocation's estimated deficits (a policy trained with them)."""
        if self.allocation_input and not allocation:
            raise ValueError(f"policy file {path} reads its motor allocation's estimates (allocation_input): "
                             "it cannot be flown without its allocation")
        self.mirror = mirror_tables(self.symmetry, self.history, self.allocation_input) if self.symmetry is not None else None
        """The maps the network is averaged over besides the identity (:func:`~quadrl.policy.symmetry.mirror_tables`), or None."""
        asked_allocation = AllocationSettings.from_metadata(self.metadata, where=f"policy file {path}")
        self.allocation_settings = asked_allocation if allocation else None
        """The motor allocation's K, T, G and F where the policy file asks for one and ``allocation`` is True, else None."""
        self.allocation: MotorAllocation | None = None
        """The motors' efficiency estimates of the flights since :meth:`reset` (None without an allocation)."""
        self.inputs: ActorInputs | None = None
        self.n: int | None = None

    @property
    def integral(self) -> PositionIntegral | None:
        """The position integral of the flights since :meth:`reset` (None without one); the
        exports' parity checks compare their state with it."""
        return None if self.inputs is None else self.inputs.integral

    def reset(self, n: int, dt: float) -> None:
        self.n = n
        self.allocation = None if self.allocation_settings is None else MotorAllocation(n, dt, self.allocation_settings)
        self.inputs = ActorInputs(n, dt, history=self.history, integral=self.use_integral, settings=self.integral_settings,
                                  allocation=self.allocation if self.allocation_input else None)
        if self.pid is not None:
            self.pid.reset(n, dt)

    def actions(self, rows: np.ndarray) -> np.ndarray:
        """The policy's actions ``(N, 4)`` on the input rows its actor reads (:class:`ActorInputs`):
        the network's, or where the file asks for it, their average with the mirror image's."""
        if self.mirror is None:
            return blocked_deterministic(self.actor, rows)
        # One pass over the rows and their mirror images together: a row's action does not depend
        # on its block (INFERENCE_BLOCK), and one vehicle then pays for one 128-row block, not two or four.
        return averaged_actions(lambda x: blocked_deterministic(self.actor, x), rows, self.mirror)

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        obs = check_observations(obs, self.n, self.name)
        action = self.actions(self.inputs.rows(obs))
        self.inputs.acted(action)  # the window holds the policy's own commands, not the re-scaled ones
        motors = action if self.pid is None else velocity_to_motors(self.pid, obs, action, targets)
        return motors if self.allocation is None else self.allocation.allocate(motors, obs)
