"""Where the payload course's time goes, leg by leg, from a ``trajectories.npz`` of ``quadrl
evaluate --task payload --trajectories`` (docs/adaptive.md, round 8).

For each leg (spawn -> P, P -> D, D -> P), the mean over the successful flights of: the distance
at its start, the time to first come within 0.15 m of its target, the time to the leg's end (the
waypoint reached: within 0.15 m and steady), the peak speed, and which of the three conditions of
``quadrl.envs.tasks.steady_at_target`` was the last to hold (the last one still false in the step
before the leg ended); and the time to first hold the angles, the time spent near and level but
still turning (the rates alone keeping the waypoint), and the mean rates then. The trajectory
file keeps positions and Euler angles, not body rates: the rates here are the Euler angles'
rates, which equal the body rates near level flight (the steady set is within 0.26 rad of level),
so the "rates" figures are an approximation.

    .venv/bin/python benchmarks/course_legs.py TRAJECTORIES.npz [TRAJECTORIES.npz ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from quadrl.envs.tasks import PayloadCourseTask
from quadrl.eval.trajectories import read_trajectories

LEGS = ("to_pickup", "to_drop", "to_return")
CONDITIONS = ("distance", "angles", "rates")


def flight_legs(flight: dict) -> list[dict]:
    """The three legs of one successful course flight (a :func:`read_trajectories` entry)."""
    task = PayloadCourseTask
    dt = float(flight["dt"])
    distance = np.linalg.norm(flight["error"], axis=1)
    # A new target moves the error by about the 1.98 m between P and D: those steps start the legs.
    starts = np.flatnonzero(np.abs(np.diff(distance)) > 0.5) + 1
    if len(starts) < 2:
        raise ValueError("a successful course flight must show two target changes")
    bounds = [0, int(starts[0]), int(starts[1]), len(distance) - 1]
    euler = np.unwrap(flight["euler"].astype(np.float64), axis=0)
    rates = np.vstack([np.zeros(3), np.diff(euler, axis=0) / dt])
    legs = []
    for name, begin, end in zip(LEGS, bounds[:-1], bounds[1:]):
        d = distance[begin:end + 1]
        holds = {"distance": d <= task.REACH_RADIUS_M,
                 "angles": np.sqrt(np.mean(flight["euler"][begin:end + 1].astype(np.float64) ** 2, axis=1)) <= task.STEADY_ANGLE_RMS_RAD,
                 "rates": np.sqrt(np.mean(rates[begin:end + 1] ** 2, axis=1)) <= task.STEADY_RATE_RMS_RAD_S}
        last_false = {k: (np.flatnonzero(~v[:-1])[-1] if (~v[:-1]).any() else -1) for k, v in holds.items()}
        # The row of the step a waypoint is reached already shows the next target's error (the
        # next leg's first row): a vehicle first within 0.15 m at that very step is within at the reach.
        inside = np.flatnonzero(d[:-1] <= task.REACH_RADIUS_M)
        speed = np.linalg.norm(np.diff(flight["position"][begin:end + 1], axis=0), axis=1) / dt
        level = np.flatnonzero(holds["angles"][:-1])
        # Steps at which the vehicle is near and level but still turning: what the rates cost the leg.
        waiting = np.flatnonzero((holds["distance"] & holds["angles"] & ~holds["rates"])[:-1])
        legs.append({"leg": name, "start_m": float(d[0]), "within_s": float(inside[0] * dt) if inside.size else (end - begin) * dt,
                     "reached_s": (end - begin) * dt, "peak_speed_m_s": float(speed.max()) if speed.size else 0.0,
                     "last_condition": max(last_false, key=last_false.get),
                     "level_s": float(level[0] * dt) if level.size else (end - begin) * dt,
                     "waiting_on_rates_s": float(waiting.size * dt),
                     "rates_while_waiting": np.abs(rates[begin + waiting]).mean(axis=0) if waiting.size else None})
    return legs


def summary(path: str) -> list[dict]:
    """Per leg, the means over the successful flights and the count of each last condition."""
    flights = [flight_legs(f) for f in read_trajectories(path) if f["success"]]
    if not flights:
        raise ValueError(f"{path} holds no successful flight")
    out = []
    for k, name in enumerate(LEGS):
        legs = [f[k] for f in flights]
        row = {"leg": name, "flights": len(legs)}
        for field in ("start_m", "within_s", "reached_s", "peak_speed_m_s", "level_s", "waiting_on_rates_s"):
            row[field] = float(np.mean([leg[field] for leg in legs]))
        waited = [leg["rates_while_waiting"] for leg in legs if leg["rates_while_waiting"] is not None]
        row["rates_while_waiting"] = np.mean(waited, axis=0) if waited else None
        row["last_condition"] = {c: sum(leg["last_condition"] == c for leg in legs) for c in CONDITIONS}
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trajectories", nargs="+", help="trajectories.npz of `quadrl evaluate --task payload --trajectories`")
    args = parser.parse_args(argv)
    for path in args.trajectories:
        print(path)
        for r in summary(path):
            print(f"  {r['leg']:10s} start {r['start_m']:.2f} m, within 0.15 m at {r['within_s']:.2f} s, reached at "
                  f"{r['reached_s']:.2f} s, peak speed {r['peak_speed_m_s']:.2f} m/s; last to hold: "
                  + ", ".join(f"{c} {n}" for c, n in r["last_condition"].items()))
            waited = r["rates_while_waiting"]
            print(f"  {'':10s} level (angles held) at {r['level_s']:.2f} s; near and level but turning for {r['waiting_on_rates_s']:.2f} s"
                  + ("" if waited is None else ", |roll, pitch, yaw rate| then " + " / ".join(f"{x:.2f}" for x in waited) + " rad/s"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
