"""Would knowing the weak motor fly it? A controller flown on the stress suite's weak-motor tests as
it is, and with an *oracle allocation*: the commands it gives are re-scaled so that every motor
produces the thrust the controller asked of it (``rpm' = rpm / sqrt(f)``, ``f`` the motor's true
efficiency, within the cap), so it flies a healthy vehicle until the weak motor saturates
(docs/adaptive.md, round 19). The oracle reads the simulator's truth, so it is a bound on what an
estimate of the efficiencies could buy, not a controller.

Flies ``quadrl stress``'s motor-fault tests (the payload course with the paper's noise and motor
delay, one motor drawn per test, 200 tests at ``--seed``) and prints, per efficiency, the success
over the feasible tests (a hover with four motors at the weak one's thrust, as the suite counts).

    .venv/bin/python benchmarks/weak_motor_oracle.py [--controllers adaptive fully-learned]
        [--policy FILE] [--efficiencies 0.6 0.5 0.4 0.3] [--seed 0] [--tests 200] [--losses | --trace TEST]

Three rows per controller: its network's commands as they are, re-scaled by the truth (the
oracle), and as its policy file flies (with the file's ``motor_allocation``, where it has one:
the same as the first row otherwise).

``--losses`` prints instead, for one controller whose file flies an allocation and each efficiency,
the feasible tests the oracle flies and the file loses: how the flight ended, when, and the
weak motor's estimate at 0.5, 1, 2 and 4 s (the last it flew with, where the flight ended before; round 21: most are lost in the first 2.5 s with the
estimate still at 0.5-0.7); ``--trace TEST`` one such test's first 2.5 s, flown by the file
and by the oracle, every 0.1 s: the commands sent, the weak motor's estimate, the distance to the target.
"""

from __future__ import annotations

import argparse

import numpy as np

from quadrl import controllers
from quadrl.envs.effects import PAPER_DISTURBANCES
from quadrl.eval.protocol import EvaluationConfig, fly_batch


class Wrapped:
    """A controller flown through another's ``act``: everything else is the inner one's."""

    def __init__(self, controller):
        self.inner = controller

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, n: int, dt: float) -> None:
        self.inner.reset(n, dt)


class OracleAllocation(Wrapped):
    """``controller`` with its commands re-scaled by the true motor efficiencies of ``core``'s vehicles."""

    def __init__(self, controller):
        super().__init__(controller)
        self.core = None
        """The core being flown (set by the flight's first ``on_step``, before the first action)."""

    def act(self, obs, targets):
        action = np.asarray(self.inner.act(obs, targets), dtype=np.float64)
        fault = self.core.effects["motor_fault"]  # from the start: its motor and efficiency are the episode's
        efficiency = np.ones_like(action)
        efficiency[np.arange(len(action)), fault.motor] = fault.values["efficiency"]
        # the normalized command maps to 5323 (1 + a) RPM and thrust goes with RPM^2
        return np.clip((1.0 + action) / np.sqrt(efficiency) - 1.0, -1.0, 1.0)


def flight(name: str, policy: str | None, efficiency: float, seed: int, mode: str):
    """``(controller, flown, config)`` for the motor-fault tests at ``efficiency``: the controller
    loaded (with its file's allocation in ``mode`` "file" only), what flies (the oracle wraps it in
    "oracle") and the payload course with the paper's disturbances and the weak motor."""
    controller = controllers.load(name, **({} if policy is None else {"policy": policy}),
                                  **({} if mode == "file" else {"allocation": False}))
    flown = OracleAllocation(controller) if mode == "oracle" else controller
    config = EvaluationConfig(task="payload", disturbances={**PAPER_DISTURBANCES, "motor_fault": efficiency}, seed=seed)
    return controller, flown, config


def success_over_feasible(name: str, policy: str | None, efficiency: float, seed: int, tests: int, mode: str) -> tuple[int, int]:
    """Successes and feasible tests of ``quadrl stress``'s motor-fault tests at ``efficiency``,
    flown by the network's commands as they are (``mode`` "network"), re-scaled by the truth
    ("oracle") or as the policy file asks ("file": its ``motor_allocation``, where it has one)."""
    _, flown, config = flight(name, policy, efficiency, seed, mode)
    feasible: list[np.ndarray] = []

    def on_step(core, ended):
        if not feasible:
            feasible.append(core.feasible().copy())
            if mode == "oracle":
                flown.core = core

    rows, _ = fly_batch(flown, config, 0, tests, on_step)
    ok = feasible[0]
    success = np.array([bool(r["success"]) for r in rows])
    return int(success[ok].sum()), int(ok.sum())


ESTIMATE_TIMES_S = (0.5, 1.0, 2.0, 4.0)
"""When ``--losses`` reads the weak motor's estimate [chosen: the first seconds, where round 21 found the losses]."""


def losses(name: str, policy: str | None, efficiency: float, seed: int, tests: int) -> list[dict]:
    """The feasible tests the oracle flies and the policy file (with its allocation) loses: test
    number, failure, duration (s), and the weak motor's estimate at :data:`ESTIMATE_TIMES_S`."""
    flights = {}
    for mode in ("file", "oracle"):
        controller, flown, config = flight(name, policy, efficiency, seed, mode)
        if mode == "file" and getattr(controller, "allocation_settings", None) is None:
            raise ValueError(f"--losses: the {name!r} file flies no motor allocation, so it has no estimate to follow")
        seen = {"estimates": []}

        def on_step(core, ended, mode=mode, controller=controller, flown=flown, seen=seen):
            if "feasible" not in seen:
                seen["feasible"] = core.feasible().copy()
                seen["motor"] = np.asarray(core.effects["motor_fault"].motor).copy()
                seen["dt"] = core.dt
                if mode == "oracle":
                    flown.core = core
            elif mode == "file":
                e = controller.allocation.estimate
                seen["estimates"].append(e[np.arange(len(e)), seen["motor"]].copy())

        rows, _ = fly_batch(flown, config, 0, tests, on_step)
        flights[mode] = (rows, seen)
    (file_rows, seen), (oracle_rows, _) = flights["file"], flights["oracle"]
    estimates, dt = np.array(seen["estimates"]), seen["dt"]
    out = []
    for i in np.flatnonzero(seen["feasible"]):
        if oracle_rows[i]["success"] and not file_rows[i]["success"]:
            last = min(int(round(file_rows[i]["duration"] / dt)), len(estimates)) - 1  # past its end: the last value it flew with
            at = {t: float(estimates[max(min(int(round(t / dt)) - 1, last), 0), i]) for t in ESTIMATE_TIMES_S}
            out.append({"test": int(i), "failure": file_rows[i]["failure"], "duration_s": float(file_rows[i]["duration"]),
                        "estimate": at})
    return out


TRACE_EVERY_S = 0.1
"""How often ``--trace`` prints a flight's state [chosen: four steps at 40 Hz]."""


class Recorded(Wrapped):
    """``controller`` keeping what it sent at each step."""

    def __init__(self, controller):
        super().__init__(controller)
        self.sent = []

    def act(self, obs, targets):
        out = np.asarray(self.inner.act(obs, targets), dtype=np.float64)
        self.sent.append(out.copy())
        return out


def trace(name: str, policy: str | None, efficiency: float, seed: int, test: int, seconds: float = 2.5) -> list[dict]:
    """One weak-motor test flown by the file and by the oracle, every :data:`TRACE_EVERY_S` of its
    first ``seconds``: the four motor commands sent, the weak motor, its estimate (the file's) and
    the distance to the target (m)."""
    out = []
    for mode in ("file", "oracle"):
        controller, inner, config = flight(name, policy, efficiency, seed, mode)
        flown = Recorded(inner)
        steps = []

        def on_step(core, ended, mode=mode, controller=controller, inner=inner, steps=steps):
            if not steps and mode == "oracle":
                inner.core = core
            weak = int(np.asarray(core.effects["motor_fault"].motor)[0])
            estimate = float(controller.allocation.estimate[0, weak]) if getattr(controller, "allocation", None) is not None else 1.0
            steps.append({"t": core.steps[0] * core.dt, "weak": weak, "estimate": estimate,
                          "error_m": float(core.measurement.error_norm[0]), "running": not bool(ended[0])})

        rows, _ = fly_batch(flown, config, 0, 1, on_step, tests=[test])
        every = max(1, int(round(TRACE_EVERY_S / (steps[1]["t"] - steps[0]["t"])))) if len(steps) > 1 else 1
        for k in range(1, len(steps), every):  # step k follows the k-th command
            if steps[k]["t"] > seconds + 1e-9 or k > len(flown.sent):
                break
            out.append({"mode": mode, **steps[k], "sent": flown.sent[k - 1][0].tolist(), "success": bool(rows[0]["success"]),
                        "failure": rows[0]["failure"]})
            if not steps[k]["running"]:
                break
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--controllers", nargs="+", default=["adaptive", "fully-learned"])
    parser.add_argument("--policy", default=None, help="a policy file for the (one) controller (default: the shipped one)")
    parser.add_argument("--efficiencies", nargs="+", type=float, default=[0.6, 0.5, 0.4, 0.3])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tests", type=int, default=200)
    parser.add_argument("--trace", type=int, default=None, metavar="TEST",
                        help="one test's first 2.5 s, flown by the file and the oracle: commands sent, estimate, error")
    parser.add_argument("--losses", action="store_true",
                        help="the tests the oracle flies and the file loses, when, and the weak motor's estimate then")
    args = parser.parse_args()
    for f in args.efficiencies:
        if not 0.0 < f <= 1.0:
            parser.error(f"--efficiencies: {f!r} must be in (0, 1]")
    if args.tests < 1:
        parser.error(f"--tests {args.tests!r} must be at least 1")
    if args.policy is not None and len(args.controllers) != 1:
        parser.error("--policy is for one controller: name it alone with --controllers")
    if args.trace is not None:
        if len(args.controllers) != 1 or len(args.efficiencies) != 1:
            parser.error("--trace follows one test: name one controller and one efficiency")
        for row in trace(args.controllers[0], args.policy, args.efficiencies[0], args.seed, args.trace):
            sent = " ".join(f"{v:+.2f}" for v in row["sent"])
            print(f"{row['mode']:6s} t {row['t']:4.2f} s  sent {sent}  weak motor {row['weak'] + 1} estimate {row['estimate']:.2f}"
                  f"  error {row['error_m']:.2f} m" + ("" if row["running"] else f"  ended: {row['failure'] or 'success'}"))
        return
    if args.losses:
        if len(args.controllers) != 1:
            parser.error("--losses follows one controller's estimate: name it alone with --controllers")
        for f in args.efficiencies:
            lost = losses(args.controllers[0], args.policy, f, args.seed, args.tests)
            print(f"efficiency {f:g}: {len(lost)} feasible tests the oracle flies and the file loses")
            for row in lost:
                shown = "  ".join(f"{t:g} s: {e:.2f}" for t, e in row["estimate"].items())
                print(f"  test {row['test']:4d}  {row['failure'] or 'lost':14s} at {row['duration_s']:5.2f} s   estimate {shown}")
        return
    print("controller      flown     " + "  ".join(f"{f:>14g}" for f in args.efficiencies))
    for name in args.controllers:
        for mode in ("network", "oracle", "file"):
            cells = []
            for f in args.efficiencies:
                s, n = success_over_feasible(name, args.policy, f, args.seed, args.tests, mode)
                cells.append(f"{s / n:6.1%} of {n:3d}" if n else "     -")
            print(f"{name:15s} {mode:8s}  " + "  ".join(f"{c:>14s}" for c in cells))


if __name__ == "__main__":
    main()
