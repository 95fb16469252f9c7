"""The paper's figures (SPEC 8) from the experiments' results. Each function returns a
matplotlib ``Figure`` (Agg; no display needed) and draws only what the data holds."""

from __future__ import annotations

import math
import warnings

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from quadrl.envs.core import BOX_HALF_WIDTH_M
from quadrl.envs.tasks import TASKS, PayloadCourseTask
from quadrl.eval.maps import success_map
from quadrl.report.experiments import LABELS, Results
from quadrl.sim.vehicle import get_distribution

LINEAR_WITHIN = 0.05
"""Symlog plots are linear within +-0.05 (m or rad) [SPEC 8]."""


def _controllers(results: Results, experiment: str, source: dict | None = None) -> list[str]:
    source = results.experiments if source is None else source
    return [c for (c, name) in source if name == experiment]


def success_maps(results: Results, experiment: str) -> Figure:
    """Success rate over propeller diameter and mass, one panel per controller, from the map
    sweeps (blank outside the vehicle set or where no test falls under the window)."""
    names = _controllers(results, experiment, results.maps)
    task = results.maps[(names[0], experiment)].config.task
    distribution = get_distribution(TASKS[task].mode("experiment").vehicles)
    fig = Figure(figsize=(3.6 * len(names) + 0.8, 3.4), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    image = None
    for ax, name in zip(axes, names):
        rows = results.maps[(name, experiment)].rows
        smap = success_map([r["d"] for r in rows], [r["m"] for r in rows], [r["success"] for r in rows], distribution)
        image = ax.pcolormesh(smap.d, smap.m, np.ma.masked_invalid(smap.rate), vmin=0.0, vmax=1.0, cmap="viridis", shading="nearest")
        rate = np.mean([r["success"] for r in rows])
        ax.set(title=f"{LABELS[name]} ({rate:.0%} of {len(rows)})", xlabel="propeller diameter d (in)")
        ax.set_facecolor("white")
    axes[0].set_ylabel("mass m (kg)")
    fig.colorbar(image, ax=list(axes), label="success rate", shrink=0.9)
    fig.suptitle(f"Expected success rate, {experiment.replace('-', ' ')} (1 in x 0.417 kg window)")
    return fig


def _successful_trajectories(results: Results, controller: str, experiment: str) -> list[dict]:
    return [t for t in results.experiments[(controller, experiment)].trajectories if t["success"]]


def _time_series(results: Results, experiment: str, key: str, labels: tuple[str, str, str], unit: str, title: str) -> Figure:
    names = [c for c in _controllers(results, experiment) if results.experiments[(c, experiment)].trajectories]
    fig = Figure(figsize=(11, 2.3 * len(names) + 0.6), layout="constrained")
    axes = fig.subplots(len(names), 3, squeeze=False, sharex=True, sharey=True)
    for r, (row, name) in enumerate(zip(axes, names)):
        flights = _successful_trajectories(results, name, experiment)
        for k, ax in enumerate(row):
            for flight in flights:
                t = np.arange(len(flight[key])) * flight["dt"]
                ax.plot(t, flight[key][:, k], lw=0.6, alpha=0.35, color="tab:blue")
            ax.set_yscale("symlog", linthresh=LINEAR_WITHIN)
            ax.set_yticks([-1.0, -0.1, 0.0, 0.1, 1.0], ["-1", "-0.1", "0", "0.1", "1"])
            ax.axhline(0.0, color="0.3", lw=0.6)
            ax.grid(True, alpha=0.3)
            if r == 0:
                ax.set_title(labels[k])
        row[0].set_ylabel(f"{LABELS[name]}\n({len(flights)} flights) {unit}")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    return fig


def waypoint_position(results: Results, experiment: str = "waypoint") -> Figure:
    """Position (the target is the origin) over time of the successful waypoint flights."""
    return _time_series(results, experiment, "position", ("x", "y", "z"), "(m)",
                        "Position over time, successful waypoint flights (symlog, linear within 0.05 m)")


def waypoint_attitude(results: Results, experiment: str = "waypoint") -> Figure:
    """Roll, pitch and yaw (the target yaw is 0) over time of the successful waypoint flights."""
    return _time_series(results, experiment, "euler", ("roll", "pitch", "yaw"), "(rad)",
                        "Attitude over time, successful waypoint flights (symlog, linear within 0.05 rad)")


TRAINING_METRICS = (("train_return", "training return (last 20 episodes)"), ("test_return", "test return"),
                    ("test_error", "test final position error (m)"))


def training_curves(curves: dict[str, list[list[dict]]]) -> Figure:
    """Median and min-max band over the runs of each learned controller, per metric, against
    the episode count. ``curves``: controller -> runs -> metrics rows (``metrics.csv``)."""
    fig = Figure(figsize=(12, 3.4), layout="constrained")
    axes = fig.subplots(1, len(TRAINING_METRICS), squeeze=False)[0]
    colours = {"fully-learned": "tab:blue", "cascade": "tab:orange", "fixed": "tab:green"}
    for name, runs in curves.items():
        runs = [r for r in runs if r]
        if not runs:
            continue
        length = min(len(r) for r in runs)  # runs of one preset share their test points
        episodes = np.array([float(r["episode"]) for r in runs[0][:length]])
        for ax, (key, label) in zip(axes, TRAINING_METRICS):
            values = np.array([[float(row[key]) for row in run[:length]] for run in runs])
            with warnings.catch_warnings():  # test points before the first survivor have no error: NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                median = np.nanmedian(values, axis=0)
                lo, hi = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
            colour = colours.get(name, None)
            ax.plot(episodes, median, color=colour, label=f"{LABELS[name]} ({len(runs)} run{'s' * (len(runs) > 1)})")
            ax.fill_between(episodes, lo, hi, color=colour, alpha=0.2, lw=0)
            ax.set(xlabel="episode", title=label)
            ax.grid(True, alpha=0.3)
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle("Training curves: median over the runs, band from the minimum to the maximum")
    return fig


def payload_heatmaps(results: Results, plane: str, experiment: str = "payload") -> Figure:
    """Where the vehicles flew on the payload course: a 2-D histogram of every recorded position
    of every test, seen from above (``xy``) or from the side (``xz``)."""
    if plane not in ("xy", "xz"):
        raise ValueError(f"plane = {plane!r} must be 'xy' or 'xz'")
    axis = {"x": 0, "y": 1, "z": 2}
    a, b = axis[plane[0]], axis[plane[1]]
    names = [c for c in _controllers(results, experiment) if results.experiments[(c, experiment)].trajectories]
    fig = Figure(figsize=(3.4 * len(names) + 0.8, 3.5), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False, sharey=True)[0]
    edges = np.linspace(-BOX_HALF_WIDTH_M, BOX_HALF_WIDTH_M, 121)
    image = None
    for ax, name in zip(axes, names):
        flights = results.experiments[(name, experiment)].trajectories
        points = np.concatenate([f["position"] for f in flights])
        counts, _, _ = np.histogram2d(points[:, a], points[:, b], bins=(edges, edges))
        seconds = counts.T * flights[0]["dt"]  # time spent per cell, summed over the flights
        image = ax.pcolormesh(edges, edges, np.ma.masked_equal(seconds, 0.0), norm=LogNorm(vmin=1e-2, vmax=max(seconds.max(), 1.0)), cmap="magma")
        for point, label in ((PayloadCourseTask.PICKUP, "P"), (PayloadCourseTask.DROP, "D")):
            ax.plot(point[a], point[b], "o", mfc="none", mec="tab:cyan", ms=10, mew=1.5)
            ax.annotate(label, (point[a], point[b]), xytext=(6, 6), textcoords="offset points", color="tab:cyan")
        ok = sum(f["success"] for f in flights)
        ax.set(title=f"{LABELS[name]} ({ok} of {len(flights)} succeed)", xlabel=f"{plane[0]} (m)", aspect="equal")
        ax.set_facecolor("white")
    axes[0].set_ylabel(f"{plane[1]} (m)")
    fig.colorbar(image, ax=list(axes), label="time spent (s, all flights)", shrink=0.9)
    fig.suptitle(f"Payload course routes seen from {'above (XY)' if plane == 'xy' else 'the side (XZ)'}")
    return fig


def wilson_interval(successes: int, tests: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (sound at 0% and 100%, unlike the normal one)."""
    if tests == 0:
        return math.nan, math.nan
    p = successes / tests
    centre = (p + z * z / (2 * tests)) / (1 + z * z / tests)
    half = z * math.sqrt(p * (1 - p) / tests + z * z / (4 * tests * tests)) / (1 + z * z / tests)
    # The interval always holds p and lies in [0, 1]; clamp only what rounding moves.
    return max(min(centre - half, p), 0.0), min(max(centre + half, p), 1.0)


def fixed_vs_randomized(results: Results, experiments: tuple[str, ...]) -> Figure:
    """Success rate of the fixed-vehicle policy beside the domain-randomized one on each
    experiment, with 95% Wilson intervals."""
    names = [c for c in ("fully-learned", "fixed") if any((c, e) in results.experiments for e in experiments)]
    fig = Figure(figsize=(8, 3.6), layout="constrained")
    ax = fig.subplots()
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(experiments))
    for k, name in enumerate(names):
        rates, lower, upper = [], [], []
        for experiment in experiments:
            summary = results.summary(name, experiment)
            if summary is None:
                rates.append(np.nan), lower.append(0.0), upper.append(0.0)
                continue
            lo, hi = wilson_interval(summary["successes"], summary["tests"])
            rates.append(summary["success_rate"])
            lower.append(max(summary["success_rate"] - lo, 0.0))  # rounding can cross the rate at 0% and 100%
            upper.append(max(hi - summary["success_rate"], 0.0))
        ax.bar(x + (k - (len(names) - 1) / 2) * width, rates, width, yerr=[lower, upper], capsize=3, label=LABELS[name])
    ax.set_xticks(x, [e.replace("-", "\n") for e in experiments])
    ax.set(ylim=(0, 1.05), ylabel="success rate")
    ax.legend(loc="lower left")
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title("Trained on one fixed vehicle vs. with domain randomization (95% Wilson intervals)")
    return fig
