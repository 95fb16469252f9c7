"""What the motor allocation costs healthy flights, and candidate estimates against it: the
shipped adaptive network flown on the payload course (seed 0, the paper's disturbances plus one
SPEC 10 effect, the same tests for every variant), per condition the successes and the median over
the tests of the lowest efficiency estimate a flight reached (1 where every motor stayed healthy).

Variants (``--variants``):

- ``off``: the network's commands as they are (``allocation=False``);
- ``shipped``: :class:`quadrl.policy.allocation.MotorAllocation` as the policy file asks (since
  round 21 ``no-yaw-band``'s rule);
- ``round-20``: the module's rule, shipped in round 20 (K 0.25 1/s, no band, the yaw pattern in);
  every variant below is this rule with one change;
- ``no-yaw``: the same with the yaw pattern ``(+, -, +, -)`` taken out of each step's excess
  ``h / mean(h) - 1`` before it moves the estimates (a yaw manoeuvre asks one pair of motors for
  more than the other for seconds, which says nothing of a motor's efficiency);
- ``no-yaw-leak``: ``no-yaw`` with the estimates drawn back to 1 at ``LEAK_PER_S`` (a spurious
  estimate fades; a weak motor's is held down by its commands);
- ``no-yaw-band``: ``no-yaw`` with twice the gain (``BAND_GAIN_PER_S``) and the commands re-scaled
  by the estimate's deficit less ``BAND``, stretched back to full at the floor of zero, ``1 - max(0,
  (1 - e) - BAND) / (1 - BAND)`` (a healthy vehicle's small, spurious deficits leave its commands
  as they are; the estimator integrates on until the commands are even, so a weak motor's estimate
  goes the band further down, which the doubled gain makes up for);
- ``mean-then-square``: the round-20 rule on the square of the averaged command ``(1 + a)`` rather
  than the average of its square (no bias from a command's variance, which noise raises);
- ``fast-gain``, ``wide-gate``, ``boosted``: the shipped rule estimating faster (round 21): at
  ``FAST_GAIN_PER_S``; with the rate gate at ``WIDE_GATE`` (the estimate also moves while the
  vehicle turns); with each step's excess ``x`` boosted to ``x (1 + |x| / BOOST_EXCESS)`` (a large
  deficit moves fast, a small spurious one as before);
- ``sent-balance``: the efficiencies read from the commands *sent*, not the network's: a hover's
  torque balance holds ``f_i s_i^2`` even (``s = 1 + a'``), so ``1 / s_i^2`` averaged over
  ``SENT_AVERAGE_S`` (the yaw pattern out), normalized to the strongest, is each efficiency whoever
  does the compensating; the estimates relax toward it at ``SENT_GAIN_PER_S`` at steady steps,
  with the shipped band and floor (round 21);
- ``estimate-only``: the round-20 estimates, the commands sent as they are (what the estimate
  alone does to a flight: nothing, if the controller is right).

``yaw_free`` and ``band`` are options of :class:`~quadrl.policy.allocation.AllocationSettings`
(off by default, on in the shipped file since round 21); the leak and the other two live in this script.

    .venv/bin/python benchmarks/allocation_costs.py [--variants off shipped no-yaw ...] [--tests 200] [--seed 0]

Prints one line per variant and condition, then ``healthy_lowest_estimate_shipped: X`` (the
median lowest estimate on the course with the paper's disturbances alone; -1 where ``shipped`` was
not flown).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from quadrl.controllers.learned import LearnedController
from quadrl.envs.effects import PAPER_DISTURBANCES
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.policy.allocation import COMMAND_EPS, AllocationSettings, MotorAllocation

CONDITIONS = (("paper", None), ("latency", 4), ("noise", 0.3), ("rpm_max", 6000.0), ("payload", 3.0),
              ("motor_fault", 0.5), ("motor_fault", 0.3))
"""The course's conditions [chosen: the levels where round 20's stress suite showed the
allocation's costs (latency, noise, the rpm cap, a heavy payload) and its gains (a weak motor)]."""
LEAK_PER_S = 0.05
"""``no-yaw-leak``'s pull of every estimate back to 1 (1/s) [chosen: a fifth of the gain K]."""
BAND = 0.05
"""``no-yaw-band``'s dead band on the deficit [chosen: of 0.05, 0.1 and 0.2 (at twice the gain
0.05 and 0.1) the one that kept most of the weak motor at 0.3]."""
BAND_GAIN_PER_S = 0.5
"""``no-yaw-band``'s gain K (1/s) [chosen: twice the module's, so that the estimate travels the band
as fast; round 19 measured 0.5 alone as good as 0.25 on the weak motor]."""


ROUND_20 = AllocationSettings()
"""The rule every variant but ``shipped`` changes one thing of: the module's (round 20's shipped rule)."""
FAST_GAIN_PER_S = 1.0
"""``fast-gain``'s K (1/s) [chosen: twice the shipped rule's]."""
WIDE_GATE = 4.0
"""``wide-gate``'s G (rad/s) [chosen: four times the shipped rule's; 2 flew alike]."""
BOOST_EXCESS = 0.25
"""``boosted``'s excess at which the step doubles [chosen: a motor at 0.3 starts at an excess near 1,
noise moves it by a few hundredths; 0.1 flew worse still]."""
SENT_GAIN_PER_S = 1.0
"""``sent-balance``'s relaxation rate (1/s) [chosen: of 1, 2 and 4 the one that kept the healthy
conditions (2: latency 4 69 of 200, noise 0.3 16)]."""
SENT_AVERAGE_S = 0.25
"""``sent-balance``'s average of the sent squared commands (s) [chosen: of 0.1, 0.25 and 0.5 at K 2, none better at 0.3]."""


class Round20Allocation(MotorAllocation):
    """``MotorAllocation`` with the module's settings, whatever the policy file asks."""

    def __init__(self, n: int, dt: float, settings=None):
        super().__init__(n, dt, ROUND_20)


class NoYawAllocation(MotorAllocation):
    """Round 20's rule with the yaw pattern taken out of the excess (``yaw_free``)."""

    def __init__(self, n: int, dt: float, settings=None):
        super().__init__(n, dt, replace(ROUND_20, yaw_free=True))


class LeakyNoYawAllocation(NoYawAllocation):
    """``NoYawAllocation`` with the estimates drawn back to 1 at ``LEAK_PER_S``."""

    def _normalize(self, e: np.ndarray) -> None:
        e += (LEAK_PER_S * self.dt) * (1.0 - e)
        super()._normalize(e)


class BandedNoYawAllocation(MotorAllocation):
    """``yaw_free`` at ``BAND_GAIN_PER_S``, the commands re-scaled by the deficit beyond ``BAND``."""

    def __init__(self, n: int, dt: float, settings=None):
        super().__init__(n, dt, replace(ROUND_20, gain_per_s=BAND_GAIN_PER_S, band=BAND, yaw_free=True))


class MeanThenSquareAllocation(Round20Allocation):
    """Round 20's rule with ``m`` the averaged command ``1 + a``, squared after the average."""

    def _excess(self, one_plus: np.ndarray) -> np.ndarray:
        m = self.mean_command
        m += min(1.0, self.dt / self.settings.average_s) * (one_plus - m)
        held = m * m + COMMAND_EPS
        return held / held.mean(axis=1, keepdims=True) - 1.0


class FastGainAllocation(MotorAllocation):
    """The shipped rule at ``FAST_GAIN_PER_S``."""

    def __init__(self, n: int, dt: float, settings):
        super().__init__(n, dt, replace(settings, gain_per_s=FAST_GAIN_PER_S))


class WideGateAllocation(MotorAllocation):
    """The shipped rule with the rate gate at ``WIDE_GATE``."""

    def __init__(self, n: int, dt: float, settings):
        super().__init__(n, dt, replace(settings, rate_gate=WIDE_GATE))


class BoostedAllocation(MotorAllocation):
    """The shipped rule with each step's excess ``x`` boosted to ``x (1 + |x| / BOOST_EXCESS)``."""

    def _excess(self, one_plus: np.ndarray) -> np.ndarray:
        excess = super()._excess(one_plus)
        return excess * (1.0 + np.abs(excess) / BOOST_EXCESS)


class SentBalanceAllocation(MotorAllocation):
    """Efficiencies relaxed toward the balance of the commands sent (``sent-balance``)."""

    def __init__(self, n: int, dt: float, settings):
        super().__init__(n, dt, replace(settings, gain_per_s=SENT_GAIN_PER_S, average_s=SENT_AVERAGE_S, yaw_free=True))

    def allocate(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        one_plus = 1.0 + np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        e = self.estimate
        sent = np.clip(one_plus / np.sqrt(self._applied(e)), 0.0, 2.0)
        balance = 1.0 / np.maximum(1.0 + self._excess(sent), 1e-6)  # the sent commands' excess, the yaw pattern out
        balance /= balance.max(axis=1, keepdims=True)
        step = np.where(self._steady(obs), min(1.0, self.settings.gain_per_s * self.dt), 0.0)
        e += step[:, None] * (balance - e)
        self._normalize(e)
        return (sent - 1.0).astype(np.float32)


class EstimateOnlyAllocation(Round20Allocation):
    """Round 20's estimates, moved as in flight, with the network's commands sent as they are."""

    def allocate(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        super().allocate(action, obs)
        return np.asarray(action, np.float32)


VARIANTS = {"off": None, "shipped": MotorAllocation, "round-20": Round20Allocation, "no-yaw": NoYawAllocation, "no-yaw-leak": LeakyNoYawAllocation,
            "no-yaw-band": BandedNoYawAllocation, "mean-then-square": MeanThenSquareAllocation,
            "fast-gain": FastGainAllocation, "wide-gate": WideGateAllocation, "boosted": BoostedAllocation,
            "sent-balance": SentBalanceAllocation,
            "estimate-only": EstimateOnlyAllocation}


class Watched:
    """The shipped adaptive controller with the variant's allocation, keeping each flight's lowest estimate."""

    def __init__(self, variant: str):
        self.inner = LearnedController("adaptive", allocation=variant != "off")
        self.name, self.allocation_class = "adaptive", VARIANTS[variant]

    def reset(self, n: int, dt: float) -> None:
        self.inner.reset(n, dt)
        if self.allocation_class is not None:
            self.inner.allocation = self.allocation_class(n, dt, self.inner.allocation_settings)
        self.lowest = np.ones(n)

    def act(self, obs, targets):
        out = self.inner.act(obs, targets)
        if self.inner.allocation is not None:
            self.lowest = np.minimum(self.lowest, self.inner.allocation.estimate.min(axis=1))
        return out


def fly(variant: str, axis: str, level, tests: int, seed: int) -> tuple[int, float]:
    """Successes of ``tests`` payload-course flights and the median lowest estimate."""
    disturbances = dict(PAPER_DISTURBANCES) if level is None else {**PAPER_DISTURBANCES, axis: level}
    controller = Watched(variant)
    config = EvaluationConfig(task="payload", disturbances=disturbances, successes=tests, max_tests=tests, seed=seed)
    rows, _ = fly_batch(controller, config, 0, tests)
    return sum(bool(r["success"]) for r in rows), float(np.median(controller.lowest))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--tests", type=int, default=200, help="flights per condition (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the test vehicles (default 0)")
    args = parser.parse_args()
    healthy = -1.0
    for variant in args.variants:
        for axis, level in CONDITIONS:
            successes, lowest = fly(variant, axis, level, args.tests, args.seed)
            where = "paper's pair" if level is None else f"{axis} {level:g}"
            print(f"{variant:12s} {where:18s} {successes:4d} of {args.tests}  lowest estimate {lowest:.3f}", flush=True)
            if variant == "shipped" and level is None:
                healthy = lowest
    print(f"healthy_lowest_estimate_shipped: {healthy:.3f}")


if __name__ == "__main__":
    main()
