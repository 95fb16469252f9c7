"""How fast a controller flies to its target on the waypoint task, from a ``trajectories.npz`` of
``quadrl evaluate --task waypoint --trajectories`` (docs/adaptive.md, round 18).

For every flight, successful or not: the distance at the start, the peak speed, the time to first
come within 0.15 m of the target (the payload course's reach radius) and the largest tilt
``sqrt(roll^2 + pitch^2)`` in the first second; printed as medians over the flights. The waypoint
task starts 1 m or less from the target, where the observed error is not clipped, so these say how
hard a controller chooses to fly, apart from the payload course's 1 m clip.

    .venv/bin/python benchmarks/approach_speed.py TRAJECTORIES.npz [TRAJECTORIES.npz ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from quadrl.envs.tasks import PayloadCourseTask
from quadrl.eval.trajectories import read_trajectories

TILT_WINDOW_S = 1.0
"""The first second of a flight, where the approach's tilt is largest [chosen]."""


def approach(flight: dict) -> dict:
    """One flight's start distance, peak speed, time to within 0.15 m (NaN if never) and peak tilt."""
    dt = float(flight["dt"])
    distance = np.linalg.norm(flight["error"], axis=1)
    speed = np.linalg.norm(np.diff(flight["position"], axis=0), axis=1) / dt
    inside = np.flatnonzero(distance <= PayloadCourseTask.REACH_RADIUS_M)
    euler = flight["euler"][: max(1, int(round(TILT_WINDOW_S / dt)))].astype(np.float64)
    return {"start_m": float(distance[0]), "peak_speed_m_s": float(speed.max()) if speed.size else 0.0,
            "within_s": float(inside[0] * dt) if inside.size else float("nan"),
            "peak_tilt_rad": float(np.hypot(euler[:, 0], euler[:, 1]).max())}


def summary(path: str) -> dict:
    """The medians of :func:`approach` over the file's flights (the time over those that arrive)."""
    rows = [approach(f) for f in read_trajectories(path)]
    if not rows:
        raise ValueError(f"{path} holds no flight")
    out = {"flights": len(rows), "arrived": int(sum(np.isfinite(r["within_s"]) for r in rows))}
    for field in ("start_m", "peak_speed_m_s", "within_s", "peak_tilt_rad"):
        values = np.array([r[field] for r in rows])
        out[field] = float(np.nanmedian(values)) if np.isfinite(values).any() else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trajectories", nargs="+", help="trajectories.npz of `quadrl evaluate --task waypoint --trajectories`")
    args = parser.parse_args(argv)
    for path in args.trajectories:
        r = summary(path)
        print(f"{path}: {r['flights']} flights, start {r['start_m']:.2f} m, peak speed {r['peak_speed_m_s']:.2f} m/s, "
              f"within 0.15 m at {r['within_s']:.2f} s ({r['arrived']} arrived), peak tilt in the first "
              f"{TILT_WINDOW_S:g} s {r['peak_tilt_rad']:.3f} rad (medians)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
