"""``quadrl render``'s flight: one test of the protocol flown by a controller and drawn by the
environments' renderer (:class:`quadrl.envs.render.FlightRenderer`) through the protocol's
per-step callback, so the renderer stays below the protocol and flies nothing itself.
"""

from __future__ import annotations

import numpy as np

from quadrl.envs.render import FlightRenderer
from quadrl.eval.protocol import EvaluationConfig, fly_batch


def render_flight(controller, task: str = "payload", *, seed: int = 0, fps: float = 10.0, disturbances: bool | None = None,
                  size_px: int = 480) -> tuple[list[np.ndarray], dict]:
    """Fly test 0 of ``quadrl evaluate --task TASK --seed SEED`` (the same vehicle and start, the
    protocol's own flight loop) and draw it every ``control_hz / fps`` steps, the first and the
    last state included. Returns the frames and the flight's row as ``quadrl evaluate`` writes it,
    with its number of control ``steps``."""
    config = EvaluationConfig(task=task, disturbances=disturbances, seed=seed, successes=1, max_tests=1, batch_size=1)
    if not fps > 0:
        raise ValueError(f"fps = {fps!r} must be > 0")
    frames: list[np.ndarray] = []
    drawing: dict = {}

    def draw(core, ended: np.ndarray) -> None:
        if not drawing:  # the reset: the task's control rate is known from here on
            control_hz = round(1.0 / core.dt)
            if fps > control_hz:
                raise ValueError(f"fps = {fps!r} must be in (0, {control_hz}] (the control rate)")
            drawing.update(renderer=FlightRenderer(core, 0, size_px=size_px), stride=max(1, round(control_hz / fps)), dt=core.dt)
        if ended[0] or int(core.steps[0]) % drawing["stride"] == 0:
            frames.append(drawing["renderer"].frame())

    rows, _ = fly_batch(controller, config, 0, 1, on_step=draw)
    return frames, {**rows[0], "steps": round(rows[0]["duration"] / drawing["dt"])}
