"""Policy files: a trained actor's tensors in safetensors, its metadata as JSON in the header.

Nothing in a policy file is code: safetensors holds raw little-endian tensors and a JSON header,
and reading one runs no unpickler. The header's metadata has one key, ``quadrl``, whose value is
a JSON object::

    {"format": "quadrl-policy", "version": 1, "controller": "cascade", "hidden": [256, 256],
     "obs_dim": 12, "act_dim": 4, "preset": "fast", "seed": 0, "episodes": 1200,
     "wall_time_s": ..., "velocity_gains": {...} (cascade) or null}

and the tensors are the :class:`quadrl.policy.actor.Actor`'s ``state_dict`` (``body.0.weight``, ...,
``mean.bias``, ``log_sigma.bias``), float32. :func:`load_policy` checks all of it and answers a
damaged or foreign file with one line naming the file, what is wrong and what is expected.

Policies of quadrl before 0.2 were torch pickles (``.pt``); :func:`load_policy` still reads one
with ``torch.load(weights_only=True)`` (which refuses anything but tensors and plain
containers), and ``python -m quadrl.policy.file OLD.pt NEW.safetensors`` converts one.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import struct
import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from quadrl.policy.actor import Actor
from quadrl.policy.history import input_width

FORMAT = "quadrl-policy"
VERSION = 1
SUFFIX = ".safetensors"
OBS_DIM = 12  # [SPEC 3]
ACT_DIM = 4  # [SPEC 3]
CONTROLLERS = ("fully-learned", "fixed", "cascade", "adaptive")
_MAX_HEADER = 1 << 20
"""A policy's header is a few kB; a longer one is not a policy (and is not read)."""


def shipped_policy_path(name: str) -> Path:
    """Where the shipped policy of controller ``name`` lies in the package (it may not exist)."""
    return Path(str(resources.files("quadrl") / "data" / "policies" / f"{name}{SUFFIX}"))

EXPECTED = "a policy.safetensors written by `quadrl train` (or a shipped policy)"


def _fail(path: Path, what: str) -> ValueError:
    return ValueError(f"policy file {path}: {what}; expected {EXPECTED}")


def as_policy_path(policy: Any, what: str = "policy") -> Path:
    """``policy`` (str or os.PathLike) as a Path, or one line saying why not."""
    if isinstance(policy, bool) or not isinstance(policy, (str, os.PathLike)):
        raise ValueError(f"{what} = {policy!r} must be a file path (str or pathlib.Path), not {type(policy).__name__}")
    path = Path(policy)
    if str(policy) == "":
        raise ValueError(f"{what} = '' is empty; give a policy file ({SUFFIX})")
    return path


def actor_shapes(hidden: list[int], obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> dict[str, tuple[int, ...]]:
    """The tensor names and shapes of an actor with these hidden sizes (built on the ``meta``
    device: nothing is allocated, whatever a file claims)."""
    with torch.device("meta"):
        actor = Actor(obs_dim, act_dim, tuple(hidden))
    return {k: tuple(v.shape) for k, v in actor.state_dict().items()}


def save_policy(path: str | Path, actor: torch.nn.Module, metadata: dict) -> Path:
    """Write ``actor``'s tensors and ``metadata`` (JSON-able; ``controller`` and ``hidden``
    required) to ``path`` atomically. The same actor and metadata give the same bytes."""
    from safetensors.torch import save

    from quadrl.io import atomic_write_bytes

    meta = {"format": FORMAT, "version": VERSION, "obs_dim": expected_obs_dim(metadata), "act_dim": ACT_DIM, **metadata}
    for key in ("controller", "hidden"):
        if key not in meta:
            raise ValueError(f"save_policy: metadata must hold {key!r}")
    meta["hidden"] = [int(h) for h in meta["hidden"]]
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in actor.state_dict().items()}
    header = json.dumps(meta, sort_keys=True, allow_nan=False, default=_plain)
    data = save(tensors, metadata={"quadrl": header})
    _check(Path(path), *_parse(Path(path), data))  # never write a file load_policy would refuse
    return atomic_write_bytes(path, data)


def expected_obs_dim(meta: dict) -> int:
    """The actor input width a policy's metadata implies: SPEC 3's 12, or the adaptive
    controller's window (:func:`quadrl.policy.history.input_width` of its ``history``, with the
    allocation's deficits where ``allocation_input`` is true)."""
    if meta.get("controller") == "adaptive":
        return input_width(meta.get("history"), meta.get("allocation_input") is True)
    return OBS_DIM


def _plain(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"policy metadata value {value!r} ({type(value).__name__}) is not JSON data")


def load_policy(path: str | Path, controller: str | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """``(state_dict, metadata)`` of a policy file, checked: a safetensors file with quadrl
    metadata, the tensors an actor of its hidden sizes has, finite float32 values, and (when
    ``controller`` is given) a policy of that controller. ``ValueError`` (one line) otherwise."""
    path = as_policy_path(path)
    if not path.exists():
        raise ValueError(f"policy file {path} does not exist; train one with `quadrl train --controller ...` "
                         f"or leave policy out for the shipped one")
    if path.is_dir():
        raise _fail(path, "is a directory")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise _fail(path, f"cannot be read ({e.strerror or e})") from None
    if not data:
        raise _fail(path, "is empty (0 bytes)")
    if data[8:9] != b"{" and (data[:4] == b"PK\x03\x04" or data[:1] == b"\x80"):  # a torch zip or an old torch pickle
        state, meta = _legacy(path, data)
    else:
        state, meta = _parse(path, data)
    _check(path, state, meta)
    if controller is not None and meta["controller"] != controller:
        raise ValueError(f"policy file {path} holds a {meta['controller']!r} policy, not a {controller!r} one; "
                         f"load it as {meta['controller']!r} or give a {controller!r} policy")
    return state, meta


def _parse(path: Path, data: bytes) -> tuple[dict[str, torch.Tensor], dict]:
    """Tensors and quadrl metadata of safetensors bytes (shape checks in :func:`_check`)."""
    from safetensors.torch import load

    if len(data) < 8:
        raise _fail(path, f"is {len(data)} bytes long, too short for a safetensors header (truncated?)")
    (n,) = struct.unpack("<Q", data[:8])
    if n > min(_MAX_HEADER, len(data) - 8):
        raise _fail(path, f"is not a safetensors file (header length {n} for a {len(data)}-byte file: truncated or not this format)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise _fail(path, "is not a safetensors file (its header is not JSON: damaged or not this format)") from None
    raw = header.get("__metadata__", {}).get("quadrl") if isinstance(header, dict) and isinstance(header.get("__metadata__"), dict) else None
    if raw is None:
        raise _fail(path, "is a safetensors file without quadrl metadata (another program's file?)")
    try:
        meta = json.loads(raw)
    except (TypeError, json.JSONDecodeError):
        raise _fail(path, "has quadrl metadata that is not JSON") from None
    try:
        state = load(data)
    except Exception as e:  # safetensors' own checks (offsets past the end, overlapping tensors, ...)
        raise _fail(path, f"is damaged or truncated ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'unreadable'})") from None
    return state, meta


def _legacy(path: Path, data: bytes) -> tuple[dict[str, torch.Tensor], dict]:
    """A ``.pt`` policy of quadrl < 0.2, read with ``weights_only=True`` (no code runs)."""
    how = f"convert a trusted one with `python -m quadrl.policy.file {path} {path.with_suffix(SUFFIX)}`"
    try:
        saved = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as e:  # the restricted unpickler refuses anything but tensors and plain data
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"policy file {path}: a PyTorch pickle that torch.load(weights_only=True) refuses ({first[:160]}); "
                         f"quadrl never unpickles code: {how}, or re-save its actor with quadrl.policy.file.save_policy") from None
    if not (isinstance(saved, dict) and isinstance(saved.get("actor"), dict) and "hidden" in saved):
        raise _fail(path, "is a PyTorch file but not a quadrl policy (no 'actor' and 'hidden' entries)")
    warnings.warn(f"{path} is a legacy .pt policy, read with torch.load(weights_only=True); {how}", stacklevel=3)
    meta = {"format": FORMAT, "version": 0, "obs_dim": OBS_DIM, "act_dim": ACT_DIM,
            **{k: v for k, v in saved.items() if k != "actor"}}
    return dict(saved["actor"]), meta


def _check(path: Path, state: dict, meta: Any) -> None:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _fail(path, f"has metadata of format {meta.get('format') if isinstance(meta, dict) else meta!r}, not {FORMAT!r}")
    if not isinstance(meta.get("version"), int) or meta["version"] > VERSION:
        raise _fail(path, f"is version {meta.get('version')!r} of the format; this quadrl reads up to {VERSION}")
    if meta.get("controller") not in CONTROLLERS:
        raise _fail(path, f"names controller {meta.get('controller')!r}, not one of {list(CONTROLLERS)}")
    hidden = meta.get("hidden")
    if not (isinstance(hidden, list) and hidden and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden)):
        raise _fail(path, f"has hidden = {hidden!r}; it must be a list of positive layer sizes")
    try:
        obs_dim = expected_obs_dim(meta)
    except ValueError as e:
        raise _fail(path, f"has an adaptive window that is not one ({e})") from None
    if "position_integral" in meta:  # the integral constants this policy flies with (quadrl.policy.integral)
        from quadrl.policy.integral import IntegralSettings

        IntegralSettings.from_metadata(meta, where=f"policy file {path}")
    if "motor_allocation" in meta:  # the commands re-scaled by the motors' estimated efficiencies (quadrl.policy.allocation)
        from quadrl.policy.allocation import AllocationSettings

        AllocationSettings.from_metadata(meta, where=f"policy file {path}")
    if "allocation_input" in meta:  # the actor reads the allocation's estimated deficits (quadrl.policy.history)
        value = meta["allocation_input"]
        if value is not True or meta.get("controller") != "adaptive":
            raise _fail(path, f"has allocation_input = {value!r}; it is true or absent, and only an adaptive policy's")
        if "motor_allocation" not in meta:
            raise _fail(path, "has allocation_input = true but no motor_allocation to read the deficits from")
    if "symmetry" in meta:  # the network averaged with its mirror image (quadrl.policy.symmetry)
        from quadrl.policy.symmetry import symmetry_from_metadata

        symmetry_from_metadata(meta, meta["controller"], where=f"policy file {path}")
    if (meta.get("obs_dim"), meta.get("act_dim")) != (obs_dim, ACT_DIM):
        raise _fail(path, f"maps {meta.get('obs_dim')!r} observations to {meta.get('act_dim')!r} actions, not {obs_dim} to {ACT_DIM}")
    expected = actor_shapes(hidden, obs_dim)
    got = {k: tuple(v.shape) for k, v in state.items()}
    if set(got) != set(expected):
        missing, extra = sorted(set(expected) - set(got)), sorted(set(got) - set(expected))
        raise _fail(path, f"does not hold an actor of hidden sizes {hidden}: missing tensors {missing}, unexpected {extra}")
    for name, shape in expected.items():
        tensor = state[name]
        if got[name] != shape or tensor.dtype != torch.float32:
            raise _fail(path, f"tensor {name} is {tensor.dtype} {list(got[name])}, an actor of hidden sizes {hidden} has float32 {list(shape)}")
        if not torch.isfinite(tensor).all():
            raise _fail(path, f"tensor {name} holds non-finite values")
    gains = meta.get("velocity_gains")
    if gains is not None and not isinstance(gains, dict):
        raise _fail(path, f"has velocity_gains = {gains!r}; it must be a gains dict or null")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m quadrl.policy.file",
                                     description="convert a legacy quadrl .pt policy to .safetensors (read with weights_only=True)")
    parser.add_argument("source", help="policy file (.pt or .safetensors)")
    parser.add_argument("target", help=f"the {SUFFIX} file to write")
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            state, meta = load_policy(args.source)
        actor = Actor(meta["obs_dim"], ACT_DIM, tuple(meta["hidden"]))
        actor.load_state_dict(state)
        keep = {k: v for k, v in meta.items() if k not in ("format", "version")}
        print(save_policy(args.target, actor, keep))
    except (ValueError, OSError) as e:
        parser.exit(2, f"error: {e}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
