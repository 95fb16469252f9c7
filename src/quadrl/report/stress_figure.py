"""The robustness suite's figure: success rate against severity, one panel per axis, one line
per controller, the Wilson 95% intervals shaded."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

LABELS = {"fully-learned": "fully learned", "cascade": "cascade", "pose-pid": "pose PID", "fixed": "fixed-vehicle SAC",
          "raptor": "RAPTOR", "adaptive": "adaptive"}


def stress_figure(rows: list[dict], units: dict[str, str] | None = None) -> Figure:
    """Levels are placed in ladder order (each axis' first level, the paper's condition, on the
    left; severity grows to the right, whichever way the number runs)."""
    axes_names = list(dict.fromkeys(r["axis"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    cols = min(3, len(axes_names))
    nrows = math.ceil(len(axes_names) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.1 * nrows + 0.6), layout="constrained")
    panels = fig.subplots(nrows, cols, squeeze=False)
    for ax in panels.flat[len(axes_names):]:
        ax.set_visible(False)
    for ax, axis in zip(panels.flat, axes_names):
        for k, name in enumerate(controllers):
            sel = [r for r in rows if r["axis"] == axis and r["controller"] == name]
            x = np.arange(len(sel))
            rate = np.array([r["success_rate"] for r in sel], dtype=float) * 100
            lo = np.array([r["ci_low"] for r in sel], dtype=float) * 100
            hi = np.array([r["ci_high"] for r in sel], dtype=float) * 100
            line, = ax.plot(x, rate, marker="o", ms=3.5, lw=1.5, label=LABELS.get(name, name), color=f"C{k}")
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.18, lw=0)
        levels = [r["level"] for r in rows if r["axis"] == axis and r["controller"] == controllers[0]]
        ax.set_xticks(np.arange(len(levels)), [f"{v:g}" for v in levels])
        ax.set_ylim(-3, 103)
        ax.axhline(50, color="0.7", lw=0.8, ls=":")
        ax.axhline(90, color="0.7", lw=0.8, ls=":")
        unit = (units or {}).get(axis, "")
        ax.set_xlabel(f"{axis} ({unit})" if unit else axis)
        ax.set_ylabel("payload success (%)")
        ax.set_title(axis, fontsize=10)
        ax.grid(alpha=0.25)
    handles, labels = panels.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(controllers), frameon=False)
    fig.suptitle("Robustness suite: payload course with the paper's disturbances plus one effect "
                 "(first level = the paper's condition; shaded: Wilson 95% interval)", fontsize=10)
    return fig


def plot_stress(rows: list[dict], path: str | Path, units: dict[str, str] | None = None) -> Path:
    """Draw :func:`stress_figure` to a PNG written atomically."""
    import io

    from quadrl.io import atomic_write_bytes

    buf = io.BytesIO()
    stress_figure(rows, units).savefig(buf, format="png", dpi=110)
    return atomic_write_bytes(path, buf.getvalue())
