"""Motor allocation for a learned controller that commands the motors: each command re-scaled by
an estimate of its motor's efficiency, so that the motors give the thrusts the policy asks for.

Why. A weak motor (SPEC 10's ``motor_fault``: thrust and yaw reaction scaled by ``f``) is the one
effect the adaptive controller flies worse than the paper's fully learned policy, and measured with
the simulator's truth the cause is the allocation, not the flying: given each motor's true
efficiency and re-scaled as below (``benchmarks/weak_motor_oracle.py``), the shipped adaptive
network flies 91% of the feasible tests with one motor at 0.3 instead of 5% (the fully learned
policy 79%; docs/adaptive.md, round 19). This layer estimates the efficiencies in flight from the
policy's own commands:

    m_i <- m_i + min(1, dt / T) ((1 + a_i)^2 - m_i)   the squared speed motor i is asked for, averaged
    h_i = m_i + eps
    e_i <- e_i max(1 - K dt (h_i / mean_j h_j - 1), 0)   at steps where p^2 + q^2 + r^2 <= G^2 only
    e <- max(e / max_j e_j, F)                       the strongest motor taken as healthy, F the floor
    a'_i = clip((1 + a_i) / sqrt(e_i) - 1, -1, 1)    what the motors are sent

(``a`` the network's action, rpm = 5323 (1 + a), thrust with rpm^2.)

Why this estimate. A hover holds every torque at zero, which on the plus frame asks all four
motors for the same thrust (:func:`quadrl.sim.vehicle.hover_motors`), and between manoeuvres a
flight is a hover on average (no drag here: a steady speed needs no tilt). So where the policy
keeps asking one motor for more than the others, that motor gives less than the allocation
assumes: its estimate falls until the policy's commands, re-scaled, are even again. Only the
ratios matter (the policy sets the collective), hence the normalization by the strongest motor.
The averages are of the squared speeds, which the thrusts and torques are linear in (the logs of
instantaneous commands are biased where motors oscillate unequally); K is slow beside the
attitude loop and the estimate rests while the vehicle turns faster than G, so that the
oscillations of a late or slow vehicle, which change sign, do not move it (K, T, G and F measured,
round 19). Every step is an add, multiply, divide, square root or comparison, in a fixed order,
which IEEE 754 rounds alike in numpy, C and onnxruntime, so the exports match it to the last bit
(tests/test_export_allocation.py); round 19 measured the same rule in logarithms first, and round
20 this form: within a test or two of it at every cell (docs/adaptive.md). The policy's history
window holds its own action ``a``, not ``a'``: it learned its commands on healthy motors and flies
as if they were.

A policy file asks for it with ``motor_allocation`` in its metadata (:class:`AllocationSettings`);
without it the controller flies as before. The ONNX and C exports carry it as state, ``(e, m)``
per vehicle in :meth:`MotorAllocation.state`'s layout, stepped with the same operations in the same
order (:mod:`quadrl.deploy.onnx_export`, :mod:`quadrl.deploy.c_export`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from quadrl.envs.observation import BODY_RATES
from quadrl.policy.flight_settings import settings_from_metadata

ALLOCATION_GAIN = 0.25
"""K (1/s) [chosen: round 19, with the shipped adaptive network, the gate and the average off (T =
the control period, G = 100 rad/s): one
motor at 0.4 / 0.3 / 0.2 flies 90 / 77 / 48% of the feasible tests at 0.25 (stress seed 0),
81 / 63 / 35% at 0.1 and 88 / 77% (0.4, 0.3) at 0.5, and the healthy course 100% (99.5% at 1,
94.5% at 4)]."""
ALLOCATION_AVERAGE_S = 0.1
"""T (s) [chosen: round 19, with K = 0.25 and G = 1 rad/s: at latency 4 steps 105 of 200 tests
(stress seed 1; the network alone 122), with one motor at 0.3 56 of the 75 feasible ones (seed 0;
alone 4); instantaneous commands 97 and 58, T = 0.25 s 114 and 52]."""
ALLOCATION_RATE_GATE = 1.0
"""G (rad/s) [chosen: round 19, with K = 0.25 and T = 0.1 s: at latency 4 105 of 200 tests against
110 at 0.7 and 76 without a gate (and without the average), with one motor at 0.3 56 of 75 against
54 and 59]."""
COMMAND_EPS = 1e-3
"""eps added to each averaged squared command before the ratios: four motors held at zero speed
leave a defined ratio [chosen: a thousandth of the hover command's square, 1]."""
ALLOCATION_FLOOR = 0.2
"""F: no estimate below this efficiency [chosen: the stress ladder's weakest motor; below it the
command a weak motor needs is past any cap the suite flies]."""

STATE_SIZE = 8
"""Doubles of allocation state per vehicle: ``e`` (4), then ``m`` (4) (:meth:`MotorAllocation.state`)
[derived: two per motor]."""

SETTING_RANGES = {"gain_per_s": (0.0, 10.0), "average_s": (0.0, 10.0), "rate_gate": (0.0, 100.0), "floor": (0.0, 1.0)}
"""Allowed values of :class:`AllocationSettings`: each > lo and <= hi, the floor < 1 [chosen: a
gain of 10 1/s is faster than the attitude loop it trims; an average over 10 s is longer than a
leg; 100 rad/s is faster than any vehicle here turns]."""


BAND_RANGE = (0.0, 0.5)
"""Allowed dead bands: ``0 <= band < 0.5`` [chosen: a band of half the range would leave a motor at
half its thrust uncorrected]."""
YAW_PATTERN = np.array([1.0, -1.0, 1.0, -1.0])
"""The motors' yaw reactions on the plus frame [derived: SPEC 1's yaw torque ``b (T1 - T2 + T3 - T4)``]."""


@dataclass(frozen=True)
class AllocationSettings:
    """The allocation's gain K (1/s), averaging time T (s), rate gate G (rad/s) and floor F; and two
    options, off by default (round 20's rule; the shipped adaptive file flies both since round 21,
    with K 0.5), that ``benchmarks/allocation_costs.py`` measures: ``yaw_free`` takes the yaw
    pattern ``(+, -, +, -)`` out of each step's excess (a yaw manoeuvre asks one pair of motors for
    more than the other for seconds, which says nothing of a motor's efficiency), and ``band``
    re-scales the commands by the estimate's deficit less the band, ``1 - max(0, (1 - e) - band) /
    (1 - band)`` (a healthy vehicle's small, spurious deficits leave its commands as they are)."""

    gain_per_s: float = ALLOCATION_GAIN
    average_s: float = ALLOCATION_AVERAGE_S
    rate_gate: float = ALLOCATION_RATE_GATE
    floor: float = ALLOCATION_FLOOR
    band: float = 0.0
    yaw_free: bool = False

    def __post_init__(self):
        if not isinstance(self.yaw_free, (bool, np.bool_)):
            raise ValueError(f"motor_allocation.yaw_free = {self.yaw_free!r} must be true or false")
        object.__setattr__(self, "yaw_free", bool(self.yaw_free))
        lo, hi = BAND_RANGE
        band = self.band
        if (isinstance(band, (bool, np.bool_)) or not isinstance(band, (int, float, np.integer, np.floating))
                or not math.isfinite(band) or not lo <= band < hi):
            raise ValueError(f"motor_allocation.band = {band!r} must be a number in [{lo:g}, {hi:g})")
        object.__setattr__(self, "band", float(band))
        for name, (lo, hi) in SETTING_RANGES.items():
            value = getattr(self, name)
            top_open = name == "floor"
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating))
                    or not math.isfinite(value) or not lo < value or (value >= hi if top_open else value > hi)):
                bounds = f"({lo:g}, {hi:g})" if top_open else f"({lo:g}, {hi:g}]"
                raise ValueError(f"motor_allocation.{name} = {value!r} must be a number in {bounds}")
            object.__setattr__(self, name, float(value))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_metadata(cls, metadata: dict, where: str = "policy metadata") -> "AllocationSettings | None":
        """The settings a policy file's metadata records (``motor_allocation``; a field it leaves
        out takes the module's), else None (no allocation); one line naming the file and the field
        for anything else."""
        return settings_from_metadata(cls, metadata, "motor_allocation", [*SETTING_RANGES, "band", "yaw_free"], where)


class MotorAllocation:
    """The efficiency estimates of ``N`` vehicles' motors and the re-scaled commands."""

    __slots__ = ("estimate", "mean_command", "dt", "settings")

    def __init__(self, n: int, dt: float, settings: AllocationSettings):
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"control period dt = {dt!r} must be a positive number of seconds")
        self.estimate = np.ones((n, 4))
        """``(N, 4)``: e, each motor's estimated efficiency (1: healthy)."""
        self.mean_command = np.ones((n, 4))
        """``(N, 4)``: m, each motor's squared command ``(1 + a)^2`` averaged over T (1: hover)."""
        self.dt = float(dt)
        self.settings = settings

    def reset(self, index=None) -> None:
        """Every vehicle's motors taken as healthy again, or those at ``index``."""
        where = slice(None) if index is None else index
        self.estimate[where] = 1.0
        self.mean_command[where] = 1.0

    def state(self) -> np.ndarray:
        """``(N, 8)`` float64: the estimates ``e`` then the averaged commands ``m``, the layout of
        the exports' allocation state (ones at the start of a flight)."""
        return np.concatenate([self.estimate, self.mean_command], axis=1)

    def adopt(self, state: np.ndarray) -> None:
        """Take ``state`` ``(N, 8)`` (:meth:`state`'s layout) as the estimates and averages."""
        state = np.asarray(state, np.float64)
        self.estimate[:] = state[:, :4]
        self.mean_command[:] = state[:, 4:]

    @property
    def efficiency(self) -> np.ndarray:
        """``(N, 4)`` the estimated efficiencies (a copy)."""
        return self.estimate.copy()

    def allocate(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Update the estimates with the policy's actions ``(N, 4)`` (in [-1, 1]) and the
        observations ``(N, 12)`` they answer, and return the re-scaled commands (float32)."""
        one_plus = 1.0 + np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        excess = self._excess(one_plus)
        step = np.where(self._steady(obs), self.settings.gain_per_s * self.dt, 0.0)
        e = self.estimate
        e *= np.maximum(1.0 - step[:, None] * excess, 0.0)  # at least one factor is >= 1
        self._normalize(e)
        return np.clip(one_plus / np.sqrt(self._applied(e)) - 1.0, -1.0, 1.0).astype(np.float32)

    # The steps of :meth:`allocate`, each in the exports' order of operations (a candidate rule,
    # benchmarks/allocation_costs.py, changes one of them).
    def _excess(self, one_plus: np.ndarray) -> np.ndarray:
        """Average the squared commands ``(1 + a)^2`` over T and return each motor's excess over
        the four's mean, ``h / mean(h) - 1`` with ``h = m + eps``."""
        m = self.mean_command
        m += min(1.0, self.dt / self.settings.average_s) * (one_plus * one_plus - m)
        held = m + COMMAND_EPS
        mean = ((held[:, 0] + held[:, 1]) + (held[:, 2] + held[:, 3])) * 0.25
        excess = held / mean[:, None] - 1.0
        if self.settings.yaw_free:
            yaw = ((excess[:, 0] - excess[:, 1]) + (excess[:, 2] - excess[:, 3])) * 0.25
            excess -= yaw[:, None] * YAW_PATTERN
        return excess

    def _steady(self, obs: np.ndarray) -> np.ndarray:
        """``(N,)``: the vehicles whose body rates are within G, ``(p^2 + q^2) + r^2 <= G^2``."""
        rates = np.asarray(obs, dtype=np.float64)[:, BODY_RATES]
        p, q, r = rates[:, 0], rates[:, 1], rates[:, 2]
        return ((p * p + q * q) + r * r) <= self.settings.rate_gate * self.settings.rate_gate

    def _applied(self, e: np.ndarray) -> np.ndarray:
        """The efficiencies the commands are re-scaled by: the estimates, or with a band their
        deficit less the band, stretched back to full at zero."""
        band = self.settings.band
        if not band:
            return e
        return 1.0 - np.maximum(0.0, (1.0 - e) - band) / (1.0 - band)

    def _normalize(self, e: np.ndarray) -> None:
        """In place: the strongest motor taken as healthy, no estimate below the floor F."""
        e /= np.maximum(np.maximum(e[:, 0], e[:, 1]), np.maximum(e[:, 2], e[:, 3]))[:, None]
        np.maximum(e, self.settings.floor, out=e)
