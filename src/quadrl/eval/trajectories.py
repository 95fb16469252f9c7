"""The one trajectory file format: what ``quadrl evaluate --trajectories`` and ``quadrl
reproduce`` write as ``trajectories.npz``, and read back.

Arrays: ``test`` (the test numbers, in flight order), ``success`` (bool), ``dt`` (the control
period, s), and for flight ``k`` (its place in that order, not its test number)
``position_k``, ``euler_k`` and ``error_k``, float32 ``(T, 3)``: world position (m), roll, pitch
and yaw (rad), and position minus target (m), one row per control step, and ``action_k``, float32
``(T - 1, 4)``: the motor commands in [-1, 1] the controller gave at each step (row ``t`` flies from
row ``t`` of the others to row ``t + 1``). Files written before the actions were recorded read
without them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRAJECTORY_KEYS = ("position", "euler", "error")
"""The per-flight state arrays of a trajectory file, ``(T, 3)`` each."""
ACTION_KEY = "action"
"""The per-flight motor commands, ``(T - 1, 4)`` (absent from files of before they were recorded)."""


def write_trajectories(path: str | Path, trajectories: list[dict]) -> Path:
    """Write the protocol's recorded flights (:func:`quadrl.eval.protocol.evaluate` with
    ``record_trajectories``) atomically to ``path``."""
    from quadrl.io import write_npz

    if not trajectories:
        raise ValueError("no trajectories to write: evaluate with record_trajectories=True")
    arrays = {"test": np.array([t["test"] for t in trajectories]), "success": np.array([t["success"] for t in trajectories]),
              "dt": np.array(trajectories[0]["dt"])}
    for k, flight in enumerate(trajectories):
        arrays.update({f"{key}_{k}": np.asarray(flight[key]).astype(np.float32) for key in TRAJECTORY_KEYS})
        if ACTION_KEY in flight:
            arrays[f"{ACTION_KEY}_{k}"] = np.asarray(flight[ACTION_KEY]).astype(np.float32)
    return write_npz(path, **arrays)


def read_trajectories(path: str | Path) -> list[dict]:
    """The flights of a trajectory file, as the protocol records them (float64 arrays)."""
    with np.load(path) as data:
        return [{"test": int(test), "success": bool(ok), "dt": float(data["dt"]),
                 **{key: data[f"{key}_{k}"].astype(np.float64) for key in TRAJECTORY_KEYS},
                 **({ACTION_KEY: data[f"{ACTION_KEY}_{k}"].astype(np.float64)} if f"{ACTION_KEY}_{k}" in data.files else {})}
                for k, (test, ok) in enumerate(zip(data["test"], data["success"]))]
