"""Motor allocation for a learned controller that commands the motors: each command re-scaled by
an estimate of its motor's efficiency, so that the motors give the thrusts the policy asks for.

Why. A weak motor (SPEC 10's ``motor_fault``: thrust and yaw reaction scaled by ``f``) is the one
effect the adaptive controller flies worse than the paper's fully learned policy, and measured with
the simulator's truth the cause is the allocation, not the flying: given each motor's true
efficiency and re-scaled as below (``benchmarks/weak_motor_oracle.py``), the shipped adaptive
network flies 91% of the feasible tests with one motor at 0.3 instead of 5% (the fully learned
policy 79%; docs/adaptive.md, round 19). This layer estimates the efficiencies in flight from the
policy's own commands:

    m_i <- m_i + (dt / T) ((1 + a_i)^2 - m_i)        the squared speed motor i is asked for, averaged
    g_i <- g_i - K dt (u_i - mean_j u_j)              u = log(m + eps), at steps where |(p, q, r)| <= G only
    g <- max(g - max_j g_j, log F)                   the strongest motor taken as healthy, F the floor
    a'_i = clip((1 + a_i) / sqrt(exp(g_i)) - 1, -1, 1)   what the motors are sent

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
round 19). The policy's history window holds its own action ``a``, not ``a'``: it learned its
commands on healthy motors and flies as if they were.

A policy file asks for it with ``motor_allocation`` in its metadata (:class:`AllocationSettings`);
without it the controller flies as before. The ONNX and C exports refuse a file that asks for it
(:func:`quadrl.deploy.policy.read_policy`) until they carry it.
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
"""eps in ``log(m + eps)``: a motor held at zero speed stays finite [chosen: a thousandth of the
hover command's square, 1]."""
ALLOCATION_FLOOR = 0.2
"""F: no estimate below this efficiency [chosen: the stress ladder's weakest motor; below it the
command a weak motor needs is past any cap the suite flies]."""

SETTING_RANGES = {"gain_per_s": (0.0, 10.0), "average_s": (0.0, 10.0), "rate_gate": (0.0, 100.0), "floor": (0.0, 1.0)}
"""Allowed values of :class:`AllocationSettings`: each > lo and <= hi, the floor < 1 [chosen: a
gain of 10 1/s is faster than the attitude loop it trims; an average over 10 s is longer than a
leg; 100 rad/s is faster than any vehicle here turns]."""


@dataclass(frozen=True)
class AllocationSettings:
    """The allocation's gain K (1/s), averaging time T (s), rate gate G (rad/s) and floor F."""

    gain_per_s: float = ALLOCATION_GAIN
    average_s: float = ALLOCATION_AVERAGE_S
    rate_gate: float = ALLOCATION_RATE_GATE
    floor: float = ALLOCATION_FLOOR

    def __post_init__(self):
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
        return settings_from_metadata(cls, metadata, "motor_allocation", SETTING_RANGES, where)


class MotorAllocation:
    """The efficiency estimates of ``N`` vehicles' motors and the re-scaled commands."""

    __slots__ = ("log_efficiency", "mean_command", "dt", "settings")

    def __init__(self, n: int, dt: float, settings: AllocationSettings):
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"control period dt = {dt!r} must be a positive number of seconds")
        self.log_efficiency = np.zeros((n, 4))
        """``(N, 4)``: g, the log of each motor's estimated efficiency (0: healthy)."""
        self.mean_command = np.ones((n, 4))
        """``(N, 4)``: m, each motor's squared command ``(1 + a)^2`` averaged over T (1: hover)."""
        self.dt = float(dt)
        self.settings = settings

    def reset(self, index=None) -> None:
        """Every vehicle's motors taken as healthy again, or those at ``index``."""
        where = slice(None) if index is None else index
        self.log_efficiency[where] = 0.0
        self.mean_command[where] = 1.0

    @property
    def efficiency(self) -> np.ndarray:
        """``(N, 4)`` the estimated efficiencies."""
        return np.exp(self.log_efficiency)

    def allocate(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Update the estimates with the policy's actions ``(N, 4)`` (in [-1, 1]) and the
        observations ``(N, 12)`` they answer, and return the re-scaled commands (float32)."""
        k = self.settings
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.mean_command += min(1.0, self.dt / k.average_s) * ((1.0 + a) * (1.0 + a) - self.mean_command)
        u = np.log(self.mean_command + COMMAND_EPS)
        rates = np.asarray(obs, dtype=np.float64)[:, BODY_RATES]
        steady = np.sqrt((rates * rates).sum(axis=1)) <= k.rate_gate
        g = self.log_efficiency
        g -= ((k.gain_per_s * self.dt) * steady)[:, None] * (u - u.mean(axis=1, keepdims=True))
        g -= g.max(axis=1, keepdims=True)
        np.maximum(g, math.log(k.floor), out=g)
        return np.clip((1.0 + a) * np.exp(-0.5 * g) - 1.0, -1.0, 1.0).astype(np.float32)
