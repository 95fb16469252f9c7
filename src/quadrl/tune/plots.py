"""The fitness curve of a tuning run, from its log."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from quadrl.io import atomic_write_bytes  # noqa: E402


def read_log(path: str | Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {key: [float(r[key]) for r in rows] for key in rows[0]} if rows else {}


def plot_fitness(logs: dict[str, str | Path], out: str | Path, *, title: str = "CMA-ES tuning") -> Path:
    """One panel per log: best-so-far and per-iteration median fitness against iterations (log y)."""
    fig, axes = plt.subplots(1, len(logs), figsize=(5.5 * len(logs), 3.8), squeeze=False)
    for ax, (label, path) in zip(axes[0], logs.items()):
        log = read_log(path)
        ax.semilogy(log["iteration"], log["median"], color="0.6", lw=0.8, label="population median")
        ax.semilogy(log["iteration"], log["best_so_far"], color="C0", lw=1.8, label="best so far")
        ax.set_xlabel("iteration")
        ax.set_ylabel("fitness (lower is better)")
        ax.set_title(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())
