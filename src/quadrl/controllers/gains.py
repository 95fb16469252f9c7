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


def validate_gains(controller: str, gains: dict, trajectory: dict, where: str = "gains") -> None:
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"{where}: controller = {controller!r} must be one of {CONTROLLER_KINDS}")
    missing = [k for k in GAIN_NAMES if k not in gains]
    if missing:
        raise ValueError(f"{where}: missing gain(s) {missing}; a gains file needs all of {list(GAIN_NAMES)}")
    unknown = sorted(set(gains) - set(GAIN_NAMES))
    if unknown:
        raise ValueError(f"{where}: unknown gain(s) {unknown}; allowed: {list(GAIN_NAMES)}")
    for name in GAIN_NAMES:
        value = np.asarray(gains[name], dtype=np.float64)
        if not np.all(np.isfinite(value)) or np.any(value < 0.0):
            raise ValueError(f"{where}: gain {name} = {gains[name]!r} must be finite and >= 0")
    if controller == "pose-pid":
        missing = [k for k in TRAJECTORY_NAMES if k not in trajectory]
        if missing:
            raise ValueError(f"{where}: the pose PID needs trajectory parameter(s) {missing} (T_e in s, r_t in [0, 0.5])")
        te = np.asarray(trajectory["T_e"], dtype=np.float64)
        rt = np.asarray(trajectory["r_t"], dtype=np.float64)
        if not np.all(np.isfinite(te)) or np.any(te <= 0.0):
            raise ValueError(f"{where}: trajectory T_e = {trajectory['T_e']!r} s must be finite and > 0")
        if not np.all(np.isfinite(rt)) or np.any(rt < 0.0) or np.any(rt > 0.5):
            raise ValueError(f"{where}: trajectory r_t = {trajectory['r_t']!r} must be in [0, 0.5]")


def load_gains(path: str | Path) -> PIDGains:
    """Read and validate a gains file; errors name the file and the field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"gains file {path} does not exist") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"gains file {path} is not valid JSON: {err}") from None
    return gains_from_dict(data, where=f"gains file {path}")


def gains_from_dict(data: dict, where: str = "gains") -> PIDGains:
    """Validate a gains-file dict (as :meth:`PIDGains.to_dict` writes it, or as a policy file
    keeps it) and build the gains; errors name ``where`` and the field."""
    if not isinstance(data, dict) or "gains" not in data or not isinstance(data["gains"], dict):
        raise ValueError(f"{where}: expected an object with a 'gains' table")
    controller = data.get("controller")
    trajectory = data.get("trajectory") or {}
    validate_gains(controller, data["gains"], trajectory, where=where)
    return PIDGains(controller, dict(data["gains"]), dict(trajectory), data.get("provenance", {}))


def save_gains(path: str | Path, gains: PIDGains) -> Path:
    return write_json(path, gains.to_dict())


def shipped_gains_path(name: str) -> Path:
    """Path of a gains file shipped with the package (``quadrl/data/gains/NAME.json``)."""
    path = Path(str(resources.files("quadrl") / "data" / "gains" / f"{name}.json"))
    if not path.exists():
        available = sorted(p.stem for p in path.parent.glob("*.json"))
        raise ValueError(f"no shipped gains named {name!r}; available: {available}")
    return path
