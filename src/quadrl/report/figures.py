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
            for sign in (-1.0, 1.0):  # the symlog's linear band: linear inside, logarithmic outside
                ax.axhline(sign * LINEAR_WITHIN, color="tab:red", lw=0.7, ls="--",
                           label=f"linear band ±{LINEAR_WITHIN:g} {unit.strip('()')}" if sign > 0 else None)
            ax.grid(True, alpha=0.3)
            if r == 0:
                ax.set_title(labels[k])
        row[0].set_ylabel(f"{LABELS[name]}\n({len(flights)} flights) {unit}")
    axes[0][0].legend(loc="upper right", fontsize=7)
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


TRAINING_METRICS = (("train_return", "training return (last 20 episodes)", "return (sum of rewards)"),
                    ("test_return", "test return", "return (sum of rewards)"),
                    ("test_error", "test final position error", "position error (m)"))


def warmup_episode(runs: list[list[dict]]) -> float | None:
    """The last test point (episode) before the first gradient step, over the runs (median):
    until then the actions are uniformly random warm-up steps and nothing is learned."""
    ends = []
    for run in runs:
        before = [float(row["episode"]) for row in run if float(row.get("gradient_steps") or 0) == 0]
        if before:
            ends.append(before[-1])
    return float(np.median(ends)) if ends else None


def _median_band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median, minimum and maximum over the runs (rows) of each test point, NaN ignored: a test
    point with no survivor (before the first, or in a bad stretch) has no final error."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(values, axis=0), np.nanmin(values, axis=0), np.nanmax(values, axis=0)


def training_curves(curves: dict[str, list[list[dict]]]) -> Figure:
    """Median and min-max band over the runs of each learned controller, per metric, against
    the episode count, with the end of the random warm-up marked. ``curves``: controller ->
    runs -> metrics rows (``metrics.csv``)."""
    fig = Figure(figsize=(12, 3.4), layout="constrained")
    axes = fig.subplots(1, len(TRAINING_METRICS), squeeze=False)[0]
    colours = {"fully-learned": "tab:blue", "cascade": "tab:orange", "fixed": "tab:green"}
    for name, runs in curves.items():
        runs = [r for r in runs if r]
        if not runs:
            continue
        length = min(len(r) for r in runs)  # runs of one preset share their test points
        episodes = np.array([float(r["episode"]) for r in runs[0][:length]])
        warmup = warmup_episode(runs)
        for ax, (key, label, ylabel) in zip(axes, TRAINING_METRICS):
            median, lo, hi = _median_band(np.array([[float(row[key]) for row in run[:length]] for run in runs]))
            colour = colours.get(name, None)
            ax.plot(episodes, median, color=colour, label=f"{LABELS[name]} ({len(runs)} run{'s' * (len(runs) > 1)})")
            ax.fill_between(episodes, lo, hi, color=colour, alpha=0.2, lw=0)
            if warmup is not None:
                ax.axvline(warmup, color=colour, lw=0.8, ls=":")
            ax.set(xlabel="episode", ylabel=ylabel, title=label)
            ax.grid(True, alpha=0.3)
    axes[2].set_yscale("log")
    axes[0].plot([], [], color="0.3", lw=0.8, ls=":", label="last test point of the random warm-up")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=4, fontsize=8)
    fig.suptitle("Training curves: median over the runs, band from the minimum to the maximum")
    return fig


ADAPTIVE_TRAINING_METRICS = (("test_success", "test success", "share of the test flights"),
                             ("test_discounted_return", "test discounted return", "discounted return (per 50 ms)"),
                             ("test_error", "test final position error", "position error (m)"))
"""The adaptive training's test points (``metrics.csv``), each for the paper's vehicles and,
with the ``agile_`` prefix, the agile ones."""


def adaptive_training_curves(runs: list[list[dict]]) -> Figure:
    """The adaptive controller's test points against the transitions collected (its budget is
    in transitions, its episodes are the three-leg training course's): the paper's test vehicles
    and the agile ones apart, median and min-max band over the runs."""
    fig = Figure(figsize=(12, 3.4), layout="constrained")
    axes = fig.subplots(1, len(ADAPTIVE_TRAINING_METRICS), squeeze=False)[0]
    runs = [r for r in runs if r]
    length = min((len(r) for r in runs), default=0)
    steps = np.array([float(row["env_steps"]) for row in runs[0][:length]]) / 1e6 if runs else np.zeros(0)
    for prefix, family, colour in (("", "paper's vehicles, 40 Hz", "tab:purple"), ("agile_", "agile vehicles, 100 Hz", "tab:red")):
        for ax, (key, label, ylabel) in zip(axes, ADAPTIVE_TRAINING_METRICS):
            values = np.array([[float(row.get(prefix + key) or "nan") for row in run[:length]] for run in runs]).reshape(-1, length)
            median, lo, hi = _median_band(values)
            ax.plot(steps, median, color=colour, label=f"{family} ({len(runs)} run{'s' * (len(runs) > 1)})")
            if len(runs) > 1:
                ax.fill_between(steps, lo, hi, color=colour, alpha=0.2, lw=0)
            ax.set(xlabel="transitions collected (millions)", ylabel=ylabel, title=label)
            ax.grid(True, alpha=0.3)
    axes[2].set_yscale("log")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle("Adaptive controller: test points of its training, on its training course")
    return fig


HEATMAP_EDGES = np.linspace(-BOX_HALF_WIDTH_M, BOX_HALF_WIDTH_M, 121)


def route_seconds(flights: list[dict], plane: str) -> np.ndarray:
    """Time spent (s) in each cell of the plane (``xy``: seen from above, ``xz``: from the side),
    summed over ``flights``; ``(120, 120)``, rows along the plane's second axis."""
    axis = {"x": 0, "y": 1, "z": 2}
    a, b = axis[plane[0]], axis[plane[1]]
    if not flights:
        return np.zeros((len(HEATMAP_EDGES) - 1,) * 2)
    points = np.concatenate([f["position"] for f in flights])
    counts, _, _ = np.histogram2d(points[:, a], points[:, b], bins=(HEATMAP_EDGES, HEATMAP_EDGES))
    return counts.T * flights[0]["dt"]


def heatmap_data(results: Results, plane: str, experiment: str = "payload") -> dict[str, dict[str, np.ndarray]]:
    """Per controller, the time-per-cell maps of its successful flights (the paper's figure) and,
    apart, of its failed ones."""
    if plane not in ("xy", "xz"):
        raise ValueError(f"plane = {plane!r} must be 'xy' or 'xz'")
    out = {}
    for name in _controllers(results, experiment):
        flights = results.experiments[(name, experiment)].trajectories
        if flights:
            out[name] = {"succeeded": route_seconds([f for f in flights if f["success"]], plane),
                         "failed": route_seconds([f for f in flights if not f["success"]], plane),
                         "successes": sum(bool(f["success"]) for f in flights), "flights": len(flights)}
    return out


def payload_heatmaps(results: Results, plane: str, experiment: str = "payload") -> Figure:
    """Where the vehicles flew on the payload course, seen from above (``xy``) or from the side
    (``xz``): a 2-D histogram of the recorded positions of the successful flights (top row, as
    the paper), and of the failed ones apart (bottom row)."""
    data = heatmap_data(results, plane, experiment)
    axis = {"x": 0, "y": 1, "z": 2}
    a, b = axis[plane[0]], axis[plane[1]]
    names = list(data)
    fig = Figure(figsize=(3.2 * len(names) + 1.0, 6.6), layout="constrained")
    axes = fig.subplots(2, len(names), squeeze=False, sharex=True, sharey=True)
    peak = max([1.0] + [d[k].max() for d in data.values() for k in ("succeeded", "failed")])
    norm = LogNorm(vmin=1e-2, vmax=peak)
    image = None
    for col, name in enumerate(names):
        entry = data[name]
        for row, key, what in ((0, "succeeded", f"{entry['successes']} successful"),
                               (1, "failed", f"{entry['flights'] - entry['successes']} failed")):
            ax = axes[row][col]
            seconds = entry[key]
            image = ax.pcolormesh(HEATMAP_EDGES, HEATMAP_EDGES, np.ma.masked_equal(seconds, 0.0), norm=norm, cmap="magma")
            for point, label in ((PayloadCourseTask.PICKUP, "P"), (PayloadCourseTask.DROP, "D")):
                ax.plot(point[a], point[b], "o", mfc="none", mec="tab:cyan", ms=10, mew=1.5)
                ax.annotate(label, (point[a], point[b]), xytext=(6, 6), textcoords="offset points", color="tab:cyan")
            ax.set(title=f"{LABELS[name]}: {what}", aspect="equal")
            ax.set_facecolor("white")
            if not seconds.any():
                ax.text(0.5, 0.5, "no flights", transform=ax.transAxes, ha="center", va="center", color="0.5")
            if row == 1:
                ax.set_xlabel(f"{plane[0]} (m)")
    for row in axes:
        row[0].set_ylabel(f"{plane[1]} (m)")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="time spent per cell (s, summed over the flights)", shrink=0.8)
    fig.suptitle(f"Payload course routes seen from {'above (XY)' if plane == 'xy' else 'the side (XZ)'}: "
                 "successful flights (top), failed flights apart (bottom)")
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
    """Left: success rate of the fixed-vehicle policy beside the domain-randomized one on each
    experiment, with 95% Wilson intervals, the axis zoomed to the data. Right: the payload
    course with and without disturbances, the paper's fixed-vehicle result (runs of 10 that
    complete it) beside ours (tests that succeed)."""
    from quadrl.report import paper

    names = [c for c in ("fully-learned", "fixed") if any((c, e) in results.experiments for e in experiments)]
    fig = Figure(figsize=(12, 4.2), layout="constrained")
    ax, right = fig.subplots(1, 2, width_ratios=(2.2, 1))
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(experiments))
    lowest = 1.0
    for k, name in enumerate(names):
        rates, lower, upper = [], [], []
        for experiment in experiments:
            summary = results.summary(name, experiment)
            if summary is None:
                rates.append(np.nan), lower.append(0.0), upper.append(0.0)
                continue
            lo, hi = wilson_interval(summary["successes"], summary["tests"])
            lowest = min(lowest, lo)
            rates.append(summary["success_rate"])
            lower.append(max(summary["success_rate"] - lo, 0.0))  # rounding can cross the rate at 0% and 100%
            upper.append(max(hi - summary["success_rate"], 0.0))
        at = x + (k - (len(names) - 1) / 2) * width
        bars = ax.bar(at, rates, width, yerr=[lower, upper], capsize=3, label=LABELS[name])
        ax.bar_label(bars, labels=["" if not np.isfinite(r) else f"{r:.0%}" for r in rates], padding=2, fontsize=7,
                     label_type="center", color="white")
    ax.set_xticks(x, [e.replace("-", "\n") for e in experiments])
    bottom = max(0.0, math.floor((lowest - 0.05) * 10) / 10)  # zoomed to the lowest interval, in steps of 10%
    ax.set(ylim=(bottom, 1.0), ylabel="success rate (fraction of tests)", xlabel="experiment")
    ax.yaxis.set_major_formatter(lambda v, _: f"{round(v * 100, 1):g}%")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, title="ours")
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title(f"Ours, every experiment (95% Wilson intervals; axis from {bottom:.0%})", fontsize=10)

    published = paper.FIXED_VEHICLE_RUNS
    groups = ("payload", "payload-undisturbed")
    theirs = [published["complete_disturbed"] / published["runs"], published["complete_undisturbed"] / published["runs"]]
    ours = [results.summary("fixed", e)["success_rate"] if results.summary("fixed", e) else np.nan for e in groups]
    gx = np.arange(len(groups))
    for offset, values, label, colour, texts in (
            (-0.2, theirs, f"paper: fixed-vehicle runs completing the course (of {published['runs']})", "0.55",
             [f"{published['complete_disturbed']}/{published['runs']}", f"{published['complete_undisturbed']}/{published['runs']}"]),
            (0.2, ours, "ours: fixed-vehicle SAC, tests succeeding", "tab:orange",
             ["-" if not np.isfinite(v) else f"{v:.0%}" for v in ours])):
        bars = right.bar(gx + offset, values, 0.4, color=colour, label=label)
        right.bar_label(bars, labels=texts, padding=2, fontsize=8)
    right.set_xticks(gx, ["with\ndisturbances", "without\ndisturbances"])
    right.set(ylim=(0, 1.18), ylabel="fraction", xlabel="payload course")
    right.yaxis.set_major_formatter(lambda v, _: f"{v:.0%}")
    right.legend(loc="upper center", bbox_to_anchor=(0.5, -0.28), fontsize=7)
    right.grid(True, axis="y", alpha=0.3)
    right.set_title("Fixed vehicle: the paper's result beside ours", fontsize=10)
    fig.suptitle("Trained on one fixed vehicle vs. with domain randomization")
    return fig


def tuning_curves(logs: dict[str, str]) -> Figure:
    """CMA-ES fitness against iterations for each tuning log (``*.log.csv``): the population
    median and the best so far (log y)."""
    from quadrl.tune.plots import read_log

    fig = Figure(figsize=(5.2 * len(logs), 3.6), layout="constrained")
    axes = fig.subplots(1, len(logs), squeeze=False)[0]
    for ax, (label, path) in zip(axes, logs.items()):
        log = read_log(path)
        ax.semilogy(log["iteration"], log["median"], color="0.6", lw=0.8, label="population median")
        ax.semilogy(log["iteration"], log["best_so_far"], color="C0", lw=1.8, label="best so far")
        ax.set(xlabel="CMA-ES iteration", ylabel="fitness (cost, lower is better)", title=label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Tuning curves of the shipped PID gains")
    return fig
