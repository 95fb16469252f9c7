"""Gains files: the 12 PID gains (and, for the pose PID, the trajectory parameters) with their
provenance, as JSON. The paper's published gains are one such file, each tuning writes another.

.. code-block:: json

    {"controller": "pose-pid",
     "gains": {"kp_xy": 0.52, "ki_xy": 0.0, ...},
     "trajectory": {"T_e": 10.0, "r_t": 0.335},
     "provenance": {"source": "paper Table 7", ...}}
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from quadrl.io import write_json

GAIN_NAMES = (
    "kp_xy", "kp_z", "ki_xy", "ki_z", "kd_xy", "kd_z",
    "kp_rp", "kp_yaw", "ki_rp", "ki_yaw", "kd_rp", "kd_yaw",
)
"""The 12 searched gains, in the paper's order [paper 4.1.1, "Search dimensionality reduction"]."""

TRAJECTORY_NAMES = ("T_e", "r_t")
CONTROLLER_KINDS = ("pose-pid", "velocity-pid")

GAIN_RANGE = (0.0, 10.0)
"""Allowed value of every gain [SPEC 6: the search's upper bound of 10; 0 switches a term off].
The search's lower bounds (``kp_xy >= 0.1`` ...) bound CMA-ES, not a gains file."""

TRAJECTORY_RANGES = {"T_e": (1.0, 10.0), "r_t": (0.0, 0.5)}
"""Allowed trajectory parameters [SPEC 6]: duration ``T_e`` (s) and rise fraction ``r_t``."""

FILE_FIELDS = ("controller", "gains", "trajectory", "provenance")
"""The fields of a gains file."""


@dataclass
class PIDGains:
    """Gains of one PID controller; each value a float or a per-vehicle ``(N,)`` array."""

    controller: str
    gains: dict[str, float | np.ndarray]
    trajectory: dict[str, float | np.ndarray] = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        validate_gains(self.controller, self.gains, self.trajectory)

    def __getattr__(self, name):
        gains = self.__dict__.get("gains", {})
        if name in gains:
            return gains[name]
        trajectory = self.__dict__.get("trajectory", {})
        if name in trajectory:
            return trajectory[name]
        raise AttributeError(name)

    def vector(self) -> np.ndarray:
        """The search vector: 12 gains, then ``T_e, r_t`` for the pose PID."""
        names = GAIN_NAMES + (TRAJECTORY_NAMES if self.controller == "pose-pid" else ())
        return np.array([float(self.gains.get(k, self.trajectory.get(k))) for k in names])

    def to_dict(self) -> dict:
        out = {"controller": self.controller, "gains": {k: float(self.gains[k]) for k in GAIN_NAMES}}
        if self.trajectory:
            out["trajectory"] = {k: float(self.trajectory[k]) for k in TRAJECTORY_NAMES}
        out["provenance"] = self.provenance
        return out


def _show(value) -> str:
    """``repr(value)``, cut short: a message stays one readable line whatever came in."""
    try:
        text = repr(value)
    except ValueError:  # an integer too long to print
        text = f"<{type(value).__name__} too long to show>"
    return text if len(text) <= 60 else text[:57] + "..."


def _check_value(where: str, kind: str, name: str, value, bounds: tuple[float, float], unit: str = "") -> None:
    """``value`` a real number (or a 1-D array of them, one per vehicle) within ``bounds``."""
    lo, hi = bounds
    allowed = f"a number in [{lo:g}, {hi:g}]{unit}"
    if isinstance(value, np.ndarray) and value.ndim <= 1 and value.size > 0 and value.dtype.kind in "iuf":
        array = value.astype(np.float64)
    elif isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)):
        try:
            array = np.asarray(float(value))
        except OverflowError:  # an integer beyond the float range
            raise ValueError(f"{where}: {kind} {name} = {_show(value)} must be {allowed}") from None
    else:
        raise ValueError(f"{where}: {kind} {name} = {_show(value)} must be {allowed}, not {type(value).__name__}")
    bad = ~(np.isfinite(array) & (array >= lo) & (array <= hi))
    if bad.any():
        first = int(np.argmax(bad.ravel()))
        index = f"[{first}]" if array.ndim else ""
        raise ValueError(f"{where}: {kind} {name}{index} = {float(array.ravel()[first])!r} must be {allowed}")


def _check_names(where: str, field_name: str, noun: str, table, names: tuple[str, ...]) -> None:
    """``table`` a dict with exactly the keys ``names``."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: {field_name!r} = {_show(table)} must be an object with {list(names)}")
    missing = [k for k in names if k not in table]
    if missing:
        raise ValueError(f"{where}: missing {noun} {missing}; a gains file needs all of {list(names)}")
    unknown = sorted(_show(k) for k in set(table) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown {noun} [{', '.join(unknown)}]; allowed: {list(names)}")


def validate_gains(controller: str, gains: dict, trajectory: dict, where: str = "gains") -> None:
    """Raise ``ValueError`` naming ``where``, the field, the value and the allowed range unless
    ``gains`` holds exactly the 12 gains and ``trajectory`` exactly ``T_e, r_t`` (pose PID) or
    nothing (velocity PID), each a number (or per-vehicle array) within SPEC 6's bounds."""
    if not isinstance(controller, str) or controller not in CONTROLLER_KINDS:
        raise ValueError(f"{where}: controller = {_show(controller)} must be one of {list(CONTROLLER_KINDS)}")
    _check_names(where, "gains", "gain(s)", gains, GAIN_NAMES)
    for name in GAIN_NAMES:
        _check_value(where, "gain", name, gains[name], GAIN_RANGE)
    if controller == "pose-pid":
        if not trajectory:
            raise ValueError(f"{where}: the pose PID needs trajectory parameter(s) {list(TRAJECTORY_NAMES)} "
                             f"(T_e in [1, 10] s, r_t in [0, 0.5])")
        _check_names(where, "trajectory", "trajectory parameter(s)", trajectory, TRAJECTORY_NAMES)
        _check_value(where, "trajectory", "T_e", trajectory["T_e"], TRAJECTORY_RANGES["T_e"], " s")
        _check_value(where, "trajectory", "r_t", trajectory["r_t"], TRAJECTORY_RANGES["r_t"])
    elif trajectory:
        raise ValueError(f"{where}: the velocity PID has no trajectory; remove 'trajectory' = {_show(trajectory)}")


def load_gains(path: str | os.PathLike) -> PIDGains:
    """Read and validate a gains file; errors name the file and the field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"gains file {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"gains file {path} is a directory; give a .json gains file") from None
    except UnicodeDecodeError:
        raise ValueError(f"gains file {path} is not UTF-8 text; a gains file is JSON") from None
    except OSError as err:
        raise ValueError(f"gains file {path} cannot be read: {err.strerror or err}") from None
    if not text.strip():
        raise ValueError(f"gains file {path} is empty; a gains file is a JSON object with {list(FILE_FIELDS)}")
    try:
        data = json.loads(text)
    except ValueError as err:  # JSONDecodeError, or an integer too long to read
        raise ValueError(f"gains file {path} is not valid JSON: {err}") from None
    except RecursionError:
        raise ValueError(f"gains file {path} is not a gains file: JSON nested too deeply") from None
    return gains_from_dict(data, where=f"gains file {path}")


def gains_from_dict(data: dict, where: str = "gains") -> PIDGains:
    """Validate a gains-file dict (as :meth:`PIDGains.to_dict` writes it, or as a policy file
    keeps it) and build the gains; errors name ``where`` and the field."""
    if not isinstance(data, dict) or "gains" not in data:
        raise ValueError(f"{where}: expected a JSON object with fields {list(FILE_FIELDS)}, got {_show(data)}")
    unknown = sorted(str(k) for k in set(data) - set(FILE_FIELDS))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; allowed: {list(FILE_FIELDS)}")
    provenance = data.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ValueError(f"{where}: 'provenance' must be an object, not {type(provenance).__name__}")
    controller, trajectory = data.get("controller"), data.get("trajectory", {})
    validate_gains(controller, data["gains"], trajectory, where=where)
    return PIDGains(controller, dict(data["gains"]), dict(trajectory or {}), provenance)


def save_gains(path: str | Path, gains: PIDGains) -> Path:
    return write_json(path, gains.to_dict())


def _shipped_dir() -> Path:
    return Path(str(resources.files("quadrl") / "data" / "gains"))


def shipped_gains_names() -> list[str]:
    """Names of the gains files shipped with the package (``paper-pose``, ``tuned-pose`` ...)."""
    return sorted(p.stem for p in _shipped_dir().glob("*.json"))


def shipped_gains_path(name: str) -> Path:
    """Path of a gains file shipped with the package (``quadrl/data/gains/NAME.json``)."""
    names = shipped_gains_names()
    if name not in names:
        raise ValueError(f"no shipped gains named {name!r}; shipped: {names}")
    return _shipped_dir() / f"{name}.json"


def gains_path(gains: str | os.PathLike) -> Path:
    """The gains file ``gains`` names: a shipped name (``paper-pose``) or a path to a file."""
    if isinstance(gains, str) and gains in shipped_gains_names():
        return shipped_gains_path(gains)
    if not isinstance(gains, (str, os.PathLike)) or not str(gains):
        raise ValueError(f"gains = {gains!r} must be a gains file or one of the shipped gains {shipped_gains_names()}")
    path = Path(gains)
    try:
        exists = path.exists()
    except (OSError, ValueError):  # a name the file system cannot hold
        exists = False
    if not exists:
        raise ValueError(f"no file or shipped gains named {str(gains)!r}; shipped: {shipped_gains_names()}")
    return path
