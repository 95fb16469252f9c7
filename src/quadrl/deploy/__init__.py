"""Deploying a learned controller: ``export(controller, fmt, out)`` writes its policy as an ONNX
model, as a dependency-free C99 ``.h``/``.c`` pair (the cascade with its velocity PID), or as a
safetensors policy file (the project's own format, :mod:`quadrl.policy.file`; this converts a
legacy ``.pt`` policy), the same bytes for the same input. ``quadrl export`` is this function on
the command line.

Every export takes SPEC 3's 12 values and flies what ``quadrl.controllers.load(controller)``
flies: by default the network with the position integral outside it
(:mod:`quadrl.policy.integral`), and for the adaptive controller its window of recent
observations and actions (:mod:`quadrl.policy.history`) and, where its policy file asks for one, its
motor allocation (:mod:`quadrl.policy.allocation`), which the ONNX and C exports keep as their state
(:mod:`quadrl.deploy.onnx_export`, :mod:`quadrl.deploy.c_export`); ``integral=False`` exports the
network alone (``load(controller, integral=False)``, the paper's controller). A C export of the
default can also be built without it (``-DQUADRL_POLICY_NO_INTEGRAL``).

Importing this package is cheap (no torch, no onnx): the CLI reads its choices from here.
"""

from __future__ import annotations

import os
from pathlib import Path

from quadrl.deploy.formats import EXPORTABLE, FORMATS


def output_paths(fmt: str, out: str | Path) -> list[Path]:
    """The files ``export`` writes for ``--out``: ``[out]`` for ONNX and safetensors, ``[NAME.c,
    NAME.h]`` for C."""
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is unknown; choose one of {list(FORMATS)}")
    if fmt == "safetensors" and Path(out).suffix != ".safetensors":
        raise ValueError(f"--out {out}: a safetensors policy file is NAME.safetensors")
    if fmt == "c":
        from quadrl.deploy.c_export import c_paths

        return list(c_paths(out))
    return [Path(out)]


def check_writable(path: str | Path) -> None:
    """``ValueError`` unless ``path`` can be written as a file: not a folder, and its nearest
    existing parent a folder this process may write into (missing folders are created)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output {path} is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"output {path} exists and cannot be overwritten (no write permission)")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"output {path} cannot be written: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"output {path} cannot be written: no write permission in {parent}")


def export(controller: str, fmt: str, out: str | Path, policy: str | Path | None = None,
           integral: bool = True, control_hz: float | None = None, symmetry: bool = True,
           allocation: bool = True) -> list[Path]:
    """Export ``controller``'s policy (``policy``: a policy file; default the shipped one) as
    ``fmt`` to ``out``; returns the files written. ``integral`` (ONNX and C): with the position
    integral (default) or the network alone; a safetensors policy file holds only the network
    (the integral is chosen where it is loaded), so it refuses ``integral=False`` rather than
    pretend to store it. ``control_hz`` (ONNX and C): the rate the export's state is stepped at
    (the integral, the cascade's PID, the adaptive window's period entry), 40 Hz by default; the
    adaptive controller was trained at 40 and 100 Hz. ``symmetry`` (ONNX and C): the mirror average
    the policy file asks for (:mod:`quadrl.policy.symmetry`; default) or the network as trained.
    ``allocation`` (ONNX and C): the motor allocation the policy file asks for
    (:mod:`quadrl.policy.allocation`; default) or the network's commands as they are. The output
    paths are checked before the policy is read, so a bad ``out`` fails at once."""
    if controller not in EXPORTABLE:
        raise ValueError(f"controller {controller!r} cannot be exported; choose one of {list(EXPORTABLE)}")
    if not isinstance(integral, bool):
        raise ValueError(f"integral = {integral!r} must be True or False")
    if not isinstance(symmetry, bool):
        raise ValueError(f"symmetry = {symmetry!r} must be True or False")
    if not isinstance(allocation, bool):
        raise ValueError(f"allocation = {allocation!r} must be True or False")
    if fmt == "safetensors" and not allocation:
        raise ValueError("a safetensors policy file keeps the motor allocation its metadata asks for; fly the commands "
                         "as they are with quadrl.controllers.load(NAME, policy=PATH, allocation=False)")
    if fmt == "safetensors" and not symmetry:
        raise ValueError("a safetensors policy file keeps the symmetry its metadata asks for; fly the network as "
                         "trained with quadrl.controllers.load(NAME, policy=PATH, symmetry=False)")
    if fmt == "safetensors" and control_hz is not None:
        raise ValueError("a safetensors policy file holds the network alone, which has no control rate; "
                         "--control-hz is for onnx and c")
    if fmt == "safetensors" and not integral:
        raise ValueError("a safetensors policy file holds the network alone whatever integral says; fly it "
                         "without the integral with quadrl.controllers.load(NAME, policy=PATH, integral=False)")
    paths = output_paths(fmt, out)
    for path in paths:
        check_writable(path)

    if fmt == "safetensors":
        from quadrl.deploy.policy import load_learned
        from quadrl.policy.file import save_policy

        learned, _ = load_learned(controller, policy)
        metadata = {k: v for k, v in learned.metadata.items() if k not in ("format", "version")}
        save_policy(paths[0], learned.actor, metadata)
        return paths

    from quadrl.deploy.policy import read_policy
    from quadrl.io import atomic_write_bytes, atomic_write_text

    exported = read_policy(controller, policy, integral, control_hz, symmetry, allocation)
    if fmt == "onnx":
        from quadrl.deploy.onnx_export import to_onnx

        atomic_write_bytes(paths[0], to_onnx(exported))
    else:
        from quadrl.deploy.c_export import to_c

        source, header = paths
        h_text, c_text = to_c(exported, source.stem)
        atomic_write_text(header, h_text)
        atomic_write_text(source, c_text)
    return paths


__all__ = ["EXPORTABLE", "FORMATS", "check_writable", "export", "output_paths"]
