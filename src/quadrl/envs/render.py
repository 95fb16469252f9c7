"""Pictures of a flight: one vehicle of a :class:`~quadrl.envs.core.QuadrotorCore` drawn in 3-D
(its plus-shaped frame at its attitude, the rotors to scale, its trail, the waypoints and, on
the payload course, the phase), and frames written as a GIF animation.

``render_mode="rgb_array"`` on the environments returns :meth:`FlightRenderer.frame`;
``quadrl render`` writes the GIF of :func:`quadrl.eval.render.render_flight`, which flies the
controller with the protocol and draws through this renderer (the renderer flies nothing).
Drawing uses matplotlib's Agg canvas (no display needed) and Pillow (matplotlib's own
dependency) writes the GIF.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from quadrl.envs.core import BOX_HALF_WIDTH_M
from quadrl.envs.tasks import PayloadCourseTask, Phase
from quadrl.sim import state as st

INCH_M = 0.0254
LAYOUT_IN = 4.8
ROTOR_COLOURS = ("tab:red", "tab:blue", "tab:blue", "tab:blue")  # the rotor at body +x (motor 4) marks the nose
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 24)


class FlightRenderer:
    """Draws vehicle ``index`` of ``core`` as an RGB array; keeps the trail between calls."""

    def __init__(self, core, index: int = 0, size_px: int = 480, trail_points: int = 400):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if not 0 <= index < core.n:
            raise ValueError(f"index = {index!r} must be in [0, {core.n - 1}] (the core has {core.n} vehicles)")
        if size_px < 64:
            raise ValueError(f"size_px = {size_px!r} must be >= 64")
        self.core = core
        self.index = index
        self.trail_points = int(trail_points)
        self.trail: list[np.ndarray] = []
        self._trail_step = -1
        # One layout (a 4.8 in square) at every size: smaller pictures scale it down whole, so the
        # title with the time stays inside the frame and consecutive frames stay distinct.
        self.figure = Figure(figsize=(LAYOUT_IN, LAYOUT_IN), dpi=size_px / LAYOUT_IN)
        self.canvas = FigureCanvasAgg(self.figure)
        ax = self.figure.add_subplot(projection="3d")
        half = BOX_HALF_WIDTH_M
        ax.set(xlim=(-half, half), ylim=(-half, half), zlim=(-half, half), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        ax.set_box_aspect((1, 1, 1))
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_ticks(np.linspace(-half, half, 5))
        self.ax = ax
        self._arms = [ax.plot([], [], [], color="0.2", lw=2)[0] for _ in range(2)]
        self._rotors = [ax.plot([], [], [], color=c, lw=1.5)[0] for c in ROTOR_COLOURS]
        self._trail_line = ax.plot([], [], [], color="tab:orange", lw=1, alpha=0.8)[0]
        self._target = ax.plot([], [], [], "x", color="tab:green", ms=9, mew=2)[0]
        task = core.task
        if isinstance(task, PayloadCourseTask):
            for point, label in ((task.PICKUP, "P"), (task.DROP, "D")):
                ax.scatter(*point, color="tab:purple", s=30)
                ax.text(*point, f" {label}", color="tab:purple")
        self._title = ax.set_title("")

    def _body_points(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of the four arm tips and of the four rotor discs' rims."""
        i = self.index
        vehicles = self.core.vehicles
        arm, radius = float(vehicles.L[i]), float(vehicles.d[i]) * INCH_M / 2.0
        rotation = st.quaternion_to_matrix(self.core.sim.state[i : i + 1, st.QUAT])[0]
        position = self.core.sim.state[i, st.POS]
        # The arm tips at body +x (the nose), +y, -x, -y: motors 4, 1, 2, 3. SPEC 1's torques
        # (tau_x = L (T1 - T3), tau_y = L (T2 - T4)) put motor 1 on +y, 2 on -x, 3 on -y and 4
        # on +x, as quadrl.sim.dynamics.rotor_wrench and the allocation Delta of SPEC 5 do.
        tips = arm * np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0]])
        rim = np.stack([radius * np.cos(_CIRCLE), radius * np.sin(_CIRCLE), np.zeros_like(_CIRCLE)], axis=1)
        rotors = tips[:, None, :] + rim[None, :, :]
        return position + tips @ rotation.T, position + rotors @ rotation.T

    def frame(self) -> np.ndarray:
        """The current picture, ``(H, W, 3)`` uint8."""
        i = self.index
        core = self.core
        position = core.sim.state[i, st.POS].copy()
        step = int(core.steps[i])
        if step < self._trail_step:  # a new episode
            self.trail.clear()
        if step != self._trail_step:
            self.trail.append(position)
            self.trail = self.trail[-self.trail_points :]
            self._trail_step = step
        tips, rotors = self._body_points()
        for line, (a, b) in zip(self._arms, ((0, 2), (1, 3))):
            line.set_data_3d(*np.stack([tips[a], tips[b]], axis=1))
        for line, rim in zip(self._rotors, rotors):
            line.set_data_3d(*rim.T)
        trail = np.array(self.trail)
        self._trail_line.set_data_3d(*trail.T)
        self._target.set_data_3d(*core.target_position[i : i + 1].T)
        title = f"t = {step * core.dt:5.2f} s   m = {core.vehicles.m[i]:.2f} kg   d = {core.vehicles.d[i]:.1f} in"
        if isinstance(core.task, PayloadCourseTask):
            phase = Phase(int(core.task.phase[i]))
            title += f"\n{phase.label.replace('_', ' ')}" + ("   (payload on board)" if phase is Phase.TO_DROP else "")
        self._title.set_text(title)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


def write_gif(path: str | Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write ``frames`` as a looping GIF at ``fps`` frames per second (atomically). Pillow folds
    identical consecutive frames into one longer frame; the renderer's clock in the title keeps
    a flight's frames distinct."""
    from PIL import Image

    from quadrl.io import atomic_write_bytes

    if not frames:
        raise ValueError("no frames to write")
    images = [Image.fromarray(f) for f in frames]
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return atomic_write_bytes(path, buffer.getvalue())
