"""What an exporter writes, read once from a policy file: the deterministic network as plain
float32 arrays, the cascade's velocity PID gains, and the provenance every exported file carries.

The network of a SAC actor [SPEC 7] at deployment is ``tanh(mean(body(obs)))``: the ReLU body
and the linear mean head; the ``log_sigma`` head only shapes exploration and is left out. Each
layer is a :class:`Dense` (``y = act(W x + b)``). A stateful policy (an adaptive controller with
a history or a recurrent state) would add its own layer kind whose state is an explicit input
and output of the exported function (ONNX ``state`` in, ``state_out`` out; in C a member of
``quadrl_policy_state``); the exporters only ever see this description, never the torch module.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadrl import __version__
from quadrl.controllers.gains import PIDGains
from quadrl.deploy import EXPORTABLE

OBS_SIZE = 12  # [SPEC 3]
ACTION_SIZE = 4  # [SPEC 3]

ACTION_MEANING = {
    "fully-learned": "normalized motor speeds a_i in [-1, 1], Omega_i = 5323 (1 + a_i) RPM, motors 1..4 (SPEC 1, 3)",
    "fixed": "normalized motor speeds a_i in [-1, 1], Omega_i = 5323 (1 + a_i) RPM, motors 1..4 (SPEC 1, 3)",
    "cascade": "world-frame velocity setpoints v_x, v_y, v_z (x 1 m/s) and yaw-rate setpoint (x 1 rad/s), "
               "each in [-1, 1], for the velocity PID whose gains are in velocity_gains (SPEC 3, 5)",
}
OBSERVATION_MEANING = (
    "[e_x, e_y, e_z, e_psi, phi, theta, u, v, w, p, q, r]: e = position - target on world axes (m, z up, "
    "clipped to length 1 m), e_psi = wrap(psi - psi_target) to [-pi, pi) (rad), roll and pitch (rad, ZYX Euler), "
    "body-frame velocity (m/s, x forward, y left, z up), body rates (rad/s) (SPEC 3)"
)


@dataclass(frozen=True)
class Dense:
    """``y = activation(weight @ x + bias)``; ``weight`` float32 ``(out, in)``."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str
    """``relu``, ``tanh`` or ``none``."""


@dataclass(frozen=True)
class ExportedPolicy:
    """A policy as the exporters see it."""

    controller: str
    layers: tuple[Dense, ...]
    """Observation (12) -> action (4), in order; the last ends in ``tanh``."""
    velocity_gains: PIDGains | None
    """The cascade's velocity PID (the gains the policy was trained with); None otherwise."""
    provenance: dict
    """Controller, policy file and its sha256, the policy file's metadata, quadrl version, commit."""

    def provenance_json(self) -> str:
        """The provenance as canonical JSON (sorted keys), the same bytes for the same input."""
        return json.dumps(self.provenance, sort_keys=True, default=_plain, allow_nan=False)


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set)):
        return list(value)
    return str(value)


def _finite_json(value):
    """JSON has no NaN: non-finite floats become null (as :func:`quadrl.io.write_json` does)."""
    if isinstance(value, dict):
        return {str(k): _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def layers_of(actor) -> tuple[Dense, ...]:
    """The deterministic network of a :class:`quadrl.rl.sac.Actor` as :class:`Dense` layers:
    its body (Linear, ReLU, ...) then the mean head with ``tanh``."""
    from torch import nn

    layers: list[Dense] = []
    for module in actor.body:
        if isinstance(module, nn.Linear):
            w = module.weight.detach().cpu().numpy().astype(np.float32)
            b = module.bias.detach().cpu().numpy().astype(np.float32)
            layers.append(Dense(w, b, "none"))
        elif isinstance(module, nn.ReLU) and layers and layers[-1].activation == "none":
            last = layers[-1]
            layers[-1] = Dense(last.weight, last.bias, "relu")
        else:
            raise ValueError(f"the actor's body holds a {type(module).__name__} where Linear and ReLU alternate; "
                             "the exporters know only SPEC 7's MLP")
    head = actor.mean
    layers.append(Dense(head.weight.detach().cpu().numpy().astype(np.float32),
                        head.bias.detach().cpu().numpy().astype(np.float32), "tanh"))
    width = OBS_SIZE
    for k, layer in enumerate(layers):
        if layer.weight.shape[1] != width or layer.bias.shape != (layer.weight.shape[0],):
            raise ValueError(f"layer {k} has weight {layer.weight.shape} and bias {layer.bias.shape} after a width of {width}")
        if not (np.all(np.isfinite(layer.weight)) and np.all(np.isfinite(layer.bias))):
            raise ValueError(f"layer {k} of the policy has non-finite weights; it cannot be exported")
        width = layer.weight.shape[0]
    if width != ACTION_SIZE:
        raise ValueError(f"the policy outputs {width} values; an exported policy outputs {ACTION_SIZE} (SPEC 9)")
    return tuple(layers)


def load_learned(controller: str, policy: str | Path | None = None):
    """``(LearnedController, path)`` for ``policy`` (default: the shipped policy of
    ``controller``): what ``quadrl.controllers.load(controller, policy=...)`` flies.

    ``ValueError`` (one line) for an unknown controller, a missing, empty or unreadable file, and
    a policy trained for another controller."""
    if controller not in EXPORTABLE:
        raise ValueError(f"controller {controller!r} cannot be exported; choose one of {list(EXPORTABLE)}")
    from quadrl.controllers.learned import LearnedController, shipped_policy_path

    path = Path(policy) if policy is not None else shipped_policy_path(controller)
    if not path.is_file():
        raise ValueError(f"policy file {path} does not exist" + ("" if path.exists() else
                         "; train one with `quadrl train --controller ...`"))
    if path.stat().st_size == 0:
        raise ValueError(f"policy file {path} is empty")
    try:
        learned = LearnedController(controller, path)
    except ValueError:
        raise
    except Exception as err:  # a file no loader can read: one line, not a traceback
        raise ValueError(f"policy file {path} could not be read as a policy ({type(err).__name__}: {err})") from None
    trained_for = learned.metadata.get("controller")
    if trained_for is not None and trained_for != controller:
        raise ValueError(f"policy file {path} holds a {trained_for!r} policy, not a {controller!r} one; "
                         f"use --controller {trained_for} or another --policy")
    return learned, path


def read_policy(controller: str, policy: str | Path | None = None) -> ExportedPolicy:
    """The :class:`ExportedPolicy` of ``policy`` (default: the shipped policy of ``controller``),
    read through the controller that flies it (:func:`load_learned`, with its errors)."""
    from quadrl.io import git_commit

    learned, path = load_learned(controller, policy)
    metadata = {k: v for k, v in learned.metadata.items() if k != "actor"}
    gains = learned.pid.gains if learned.pid is not None else None
    provenance = {
        "controller": controller,
        "policy_file": path.name,
        "policy_sha256": file_sha256(path),
        "policy_metadata": _finite_json(json.loads(json.dumps(metadata, default=_plain))),
        "quadrl_version": __version__,
        "commit": git_commit(),
        "observation": OBSERVATION_MEANING,
        "action": ACTION_MEANING[controller],
    }
    if gains is not None:
        provenance["velocity_gains"] = gains.to_dict()
        provenance["control_rate_hz"] = 40.0  # [SPEC 5] the velocity PID's dt is 1/40 s
    return ExportedPolicy(controller, layers_of(learned.actor), gains, provenance)
