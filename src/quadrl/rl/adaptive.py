"""The adaptive controller's training distribution and environment (issue 13).

One learner collects from two vehicle families at once: the paper's ``training`` set at 40 Hz
and the ``agile`` set at 100 Hz (the rates their experiments fly at), half the vehicles each,
on the :class:`~quadrl.envs.training_course.TrainingCourseTask` (three legs, the mass changing in
flight). Each episode draws every disturbance effect of SPEC 10 anew (:class:`Ranges`); the
actor sees its :class:`~quadrl.policy.history.HistoryWindow` rows, the critics see those and
the privileged truth beside them (:func:`privileged_features`: the vehicle's parameters and the
effects' severities), which exists in training only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from quadrl.envs.core import CoreConfig, Failure
from quadrl.envs.gym_envs import QuadrotorVectorEnv
from quadrl.envs.tasks import near_target_rate_rms, steady_at_target
from quadrl.envs.training_course import TrainingCourseTask
from quadrl.policy.allocation import AllocationSettings, MotorAllocation
from quadrl.policy.history import check_history, input_width, period_entry
from quadrl.policy.symmetry import ACTION_SOURCE, mirror_table, symmetry_from_metadata
from quadrl.sim.vehicle import GRAVITY, MAX_RPM, hover_motors

PRIVILEGED_WIDTH = 18
"""Columns of :func:`privileged_features`."""
CRASH_CODES = (Failure.OUT_OF_BOUNDS, Failure.TILT, Failure.NON_FINITE)
DISCOUNT_PERIOD_S = 0.05
"""Reward and discount are set per 50 ms [chosen], as the paper's training has them at its 20 Hz:
SAC's 0.99 per 50 ms (0.995 per step at 40 Hz, 0.998 at 100 Hz) and the step penalty scaled by
``dt / 50 ms``, so every family pays the same per second and looks 5 s ahead. With 0.99 per step
at 100 Hz (a 1 s horizon), or per 25 ms, the trial runs learned to crash: -80 once beat flying on."""


def discounts(gamma: float, periods: np.ndarray) -> np.ndarray:
    """The per-transition discount of transitions of control periods ``periods`` (s)."""
    return (gamma ** (np.asarray(periods) / DISCOUNT_PERIOD_S)).astype(np.float32)


@dataclass(frozen=True)
class Range:
    """An effect's severity per episode: with probability ``p`` uniform in ``[lo, hi]`` (log-uniform
    with ``log``), else the effect's neutral value."""

    lo: float
    hi: float
    p: float = 1.0
    log: bool = False

    def draw(self, rng: np.random.Generator, n: int, neutral: float, difficulty: float = 1.0) -> np.ndarray:
        """``n`` severities; ``difficulty`` in [0, 1] scales the probability of the effect (the curriculum)."""
        u = rng.random((n, 2))
        if self.log:
            value = np.exp(math.log(self.lo) + u[:, 0] * (math.log(self.hi) - math.log(self.lo)))
        else:
            value = self.lo + u[:, 0] * (self.hi - self.lo)
        return np.where(u[:, 1] < self.p * difficulty, value, neutral)


RANGE_LIMITS = {
    # name: (smallest lo, largest hi, unit)
    "noise": (0.0, 0.5, "std of every observation component"),
    "motor_delay": (0.0, 0.99, "filter memory beta at 40 Hz"),
    "latency_s": (0.0, 0.25, "s"),
    "wind": (0.0, 0.5, "steady horizontal force, in weights"),
    "gust": (0.0, 0.5, "OU gust std, in weights"),
    "motor_fault": (0.05, 1.0, "efficiency of one motor"),
    "rpm_max": (0.3, 1.0, "motor cap as a share of 10646 RPM"),
    "inertia_scale_paper": (0.01, 10.0, "factor on the paper vehicles' inertia"),
    "inertia_scale_agile": (0.01, 10.0, "factor on the agile vehicles' inertia"),
}
"""The ranges :class:`AdaptiveConfig` accepts, and their units [chosen: past every stress ladder's
hardest level, short of values the model cannot fly at all]."""


def _default_ranges() -> dict[str, Range]:
    # [chosen] wide enough to hold the stress suite's middle levels (README's ladders), with each
    # effect off often enough that the paper's own conditions stay common.
    return {
        "noise": Range(0.0, 0.15),
        "motor_delay": Range(0.0, 0.85),
        "latency_s": Range(0.0, 0.075, p=0.5),
        "wind": Range(0.0, 0.2, p=0.5),
        "gust": Range(0.0, 0.15, p=0.5),
        "motor_fault": Range(0.4, 1.0, p=0.3),
        "rpm_max": Range(0.55, 1.0, p=0.3),
        "inertia_scale_paper": Range(0.05, 1.5, p=0.5, log=True),
        "inertia_scale_agile": Range(0.5, 2.0, p=0.5, log=True),
    }


FAMILY_VEHICLES = {"paper": "training", "agile": "agile"}
"""Each vehicle family's training set (SPEC 2's ``training``, SPEC 10's ``agile``)."""

TEACHER_CHANNELS = ("all", "weak")
"""The values of :attr:`AdaptiveConfig.teacher_channels`."""


@dataclass(frozen=True)
class AdaptiveConfig:
    """What the adaptive controller sees and what it trains on [chosen; recorded in its policy file]."""

    history: int = 8
    """Past steps in the actor's window (0: the ablation without a history)."""
    paper_hz: float = 40.0
    """Control rate of the paper's vehicles (the rate of their experiments)."""
    agile_hz: float = 100.0
    """Control rate of the agile vehicles (SPEC 10: agile experiments run at 100 Hz)."""
    agile_share: float = 0.5
    """Share of the parallel vehicles drawn from the ``agile`` set."""
    leg_s: float = 5.0
    """Length of each of the training course's three legs (s)."""
    jump_m: float = 1.0
    """Largest jump of the target at a new leg of the training course (m) [chosen: 1, as every run
    before round 8 was trained; the payload course's legs 2 and 3 are 1.98 m, which the policy met
    only as an error clipped to 1 m for the first metre]."""
    first_target_m: float = 0.0
    """Radius of the ball the training course's first target is drawn from (0: the origin) [chosen:
    0, as every run before round 8 was trained]; with it and ``jump_m`` 2 a leg can be as long as the
    payload course's."""
    start_m: float = 1.0
    """Radius of the ball around the first target the training course starts in (m) [chosen: 1, the
    waypoint task's start, as every run before round 9 was trained]. The payload course starts in
    the 0.5 m cube around its first waypoint (0.24 m away on average, 0.43 at most) with the paper's
    yaw error of up to 0.94 rad, so its first leg is a yaw to settle near the target (docs/adaptive.md,
    round 9); from 1 m the yaw has settled before the vehicle arrives. Fine-tuned with 0.5 at two
    training seeds it left the first leg as it was (round 9)."""
    max_load: float = 1.5
    """Largest mid-flight load, as a share of the empty mass (the stress ladder's 2.5 is beyond hover for most)."""
    min_thrust_to_weight: float = 1.3
    """A drawn motor cap is raised until the loaded vehicle has this thrust-to-weight ratio (a
    vehicle that cannot hover teaches nothing)."""
    curriculum: float = 0.5
    """Share of the training budget over which the effects come in [chosen]: each effect's
    probability grows linearly from 0 (the clean course, loads and target jumps only) to its
    ``p`` at this share of the budget, then stays. Without it the first policies met every effect at
    once and never learned to fly."""
    survival_bonus: float = 0.5
    """Reward per 50 ms of flight beside the paper's step penalty [chosen]: with the disturbances
    drawn here the first policies fly badly, and without a bonus crashing early (-80 once) was
    worth more to them than flying on (both trial runs without it collapsed to crashes)."""
    survival_bonus_final: float | None = 0.1
    """The survival bonus at the end of the budget, or None to keep ``survival_bonus`` throughout
    [chosen: 0.1, as the shipped policy was trained; None until round 4]. The bonus moves linearly
    from ``survival_bonus`` at the curriculum's end to this value at the budget's end: the bonus
    keeps the first policies flying, but 0.5 per 50 ms is 50 times the step penalty 1 cm from the
    target, so the critics' values are large beside the differences precision makes (measured,
    docs/adaptive.md, round 4: with the fade agile-payload went from 32-36% to 100%)."""
    arrival_bonus: float = 0.0
    """Reward per 50 ms while the vehicle is at its target as the payload course counts a waypoint
    reached (:func:`quadrl.envs.tasks.steady_at_target`: within 0.15 m, steady) [chosen: 0, as
    every run before round 8 was trained]. The paper's step penalty is linear in the error, so 0.1 m
    costs 0.1 per 50 ms whether the vehicle is settling onto the target or still yawing round; the
    course's clock stops only at the steady set, and this bonus pays for getting into it sooner
    (docs/adaptive.md, round 8)."""
    rate_penalty: float = 0.0
    """Weight of the body-rate RMS (rad/s) in the step penalty per 50 ms while the vehicle is within
    0.15 m of its target (the payload course's reach radius) [chosen: 0, as every run before round 9
    was trained]. The paper's penalty has no rate term, and the course's clock stops only once the
    rate RMS is <= 0.15 rad/s, the last of its three conditions to hold on the first leg in 89 of 100
    flights (docs/adaptive.md, round 8); outside the radius rates are what a fast leg needs, so they are free.
    Fine-tuned with 1 at two training seeds, the seeds moved the course opposite ways (round 9)."""
    agile_error_weight: float = 1.0
    """Weight of the position error in the agile family's step penalty, the paper's weight being 1
    (SPEC 3: ``|e_pos| + 0.1 |(phi, theta)| + 0.5 |e_psi|``) [chosen: 1, as every run before round
    18 was trained]. The agile vehicles fly the payload course's 2 m legs at half RAPTOR's peak
    speed (round 17); a heavier error term makes each second spent away from the target cost
    more on them alone, the paper's vehicles' reward unchanged (docs/adaptive.md, round 18)."""
    ranges: dict = field(default_factory=_default_ranges)
    """Per-episode severities by name (:data:`RANGE_LIMITS`)."""
    agile_ranges: dict = field(default_factory=dict)
    """The agile family's severities where they differ from :attr:`ranges` (any subset of its names
    but ``inertia_scale_paper``; :meth:`family_ranges`). Empty [chosen: as every run before round 17
    was trained]: both families draw from :attr:`ranges`. The stress suite flies the paper's
    vehicles at 40 Hz, where a latency of 5 steps is 125 ms; the same range at 100 Hz would be 12
    steps, past the agile family's 8-step window (80 ms). Round 17 measured it (docs/adaptive.md):
    the paper family trained up to the ladders' last latency, cap and inertia flew them no better,
    and the agile family calm alone flew agile-payload no faster."""
    integral: bool = False
    """Train with the position integral in the policy's loop (:mod:`quadrl.policy.integral`): the
    actor reads the error shifted by the integral, in training as in flight, so it can learn to
    fly with the integrator instead of meeting it only at test time. False [chosen: as the
    paper's policies, the integral is added in flight only; not yet measured with it on]."""
    balanced_lift: bool = False
    """Count the lift a vehicle with a weak motor has with its roll and pitch torques balanced
    (the weak motor's opposite matched to it: ``2 + 2 f`` motors of lift, ``f`` the weak one's
    efficiency) in the ``min_thrust_to_weight`` check, instead of every other motor at its cap
    (``3 + f``), which admits loads and caps that cannot be flown level (docs/adaptive.md, round 5). The yaw
    torque is left unbalanced. False [chosen: as round 4 was trained; measured on in round 6 at two
    training seeds, which disagree: docs/adaptive.md]."""
    hover_lift: bool = False
    """Count the lift a vehicle with a weak motor has in a hover, every torque balanced, in the
    ``min_thrust_to_weight`` check: the roll and pitch balance match the weak motor's opposite to it
    and the yaw balance the other pair to those two, ``4 f`` motors of lift. This is the lift the
    course asks for (a waypoint counts only with the yaw held, SPEC 5), so a fault episode
    :attr:`balanced_lift` admits can still be one the vehicle cannot hover in: with the shipped recipe 32%
    of them are (docs/adaptive.md, round 19). Where even the empty vehicle at the full cap falls
    short, the weak motor is strengthened to the weakest that hovers with the margin. False
    [chosen: as every run before round 19 was trained]; exclusive with ``balanced_lift``."""
    mirror: bool = False
    """Train on the half-turn mirror images as well (:mod:`quadrl.policy.symmetry`,
    :func:`mirror_half`): every minibatch has a random half of its transitions mirrored, the
    actor's rows, the actions and the critics' truth, so that the network learns the symmetry
    the shipped controller is averaged over. False [chosen: as round 4 was trained]."""
    symmetry: str | None = None
    """Train the controller that flies: the policy SAC collects with and optimizes is the network
    averaged over this symmetry's maps (``"half-turn"`` or ``"half-turn+diagonals"``,
    :class:`~quadrl.policy.actor.SymmetricActor`), and the finished policy file asks to be flown
    so. None [chosen: as every run before round 13 was trained]: the network alone, its average
    taken in flight only, where the network's images need not agree."""

    teacher: str | None = None
    """A teacher for the weak motor (round 14): a policy whose actor reads SPEC 3's 12-value
    observation, a policy file or a shipped controller's name (``"fully-learned"``). On the
    transitions :func:`taught_rows` picks (the paper's vehicles with a weak motor, no latency and
    the conditions the teacher flies in, where the fully learned policy flies what this controller
    does not: docs/adaptive.md, round 14) the actor's deterministic action is pulled toward the
    teacher's action on the observation now, with ``teacher_weight`` in place of the warm start's
    anchor on those rows (kickstarting, Schmitt et al. 2018; SAC's own loss stays). None [chosen:
    as every run before round 14 was trained; round 14's teacher bought the weak motor and cost
    the latency and slow-motor flights, so the shipped file was trained without one]."""
    teacher_weight: float = 1.0
    """The teacher's weight, scaled by the critics' magnitude as the anchor's (``SACConfig.prior_weight``)
    [chosen: 1, as the anchor's scale; round 14 measured 3, 10 and 30]."""
    teacher_channels: str = "all"
    """Which of a taught row's four motor commands the teacher pulls: ``"all"`` [chosen: as round 14
    was taught], or ``"weak"``: the weakened motors' only (efficiency below 1 in the critics'
    truth), the other three kept to the anchor, so that the teacher corrects the one command the
    adaptive controller holds too low (docs/adaptive.md, round 14's diagnostic) and leaves the
    style of the rest to the controller (round 15)."""
    teacher_filter: bool = False
    """Teach a row only where the critics value the teacher's action above the actor's own (the
    smaller of the two critics' values on each; a Q-filter, Nair et al. 2018). False [chosen: as
    round 14 was taught; round 15 measured it: at w = 100 one weak motor at the fully learned
    policy's level but at 0.3 (at training seed 1 but at 0.4 and 0.3), at a cost to latency]."""
    auxiliary_weight: float = 0.0
    """Weight of an auxiliary target for the actor (round 16): a linear head on the actor's last
    hidden layer predicts the critics' truth (:func:`privileged_features`, all 18 columns) from the
    actor's input, its squared error added to the actor's loss with this weight, scaled by the
    critics' magnitude as the anchor's, so that the hidden layer the actions are read from holds
    what the window reveals of the vehicle and its disturbances (motor efficiencies, latency, delay,
    the external force) and a teacher's rows can be told from the rest. The head is training's
    only; the policy file holds the actor alone. 0 [chosen: as every run before round 16 was
    trained]: no head. Round 16 measured 1, 3 and 10 with round 15's filtered teacher: at 1, paired with
    the teacher alone at three training seeds, it moved latency 4 by +10, +8.5 and -2 points and the
    criterion not at all (docs/adaptive.md)."""
    motor_allocation: dict | None = None
    """Train with the motor allocation in the policy's loop (:mod:`quadrl.policy.allocation`, the
    fields of its :class:`~quadrl.policy.allocation.AllocationSettings`; ``{}``: the module's):
    the commands the motors are sent are the actor's re-scaled by the allocation's estimates, in
    training as in flight, and the finished policy file asks to be flown with it. The actor's
    window and the replay buffer hold the actor's own actions, as the flying controller's window
    does, so the allocation is part of the vehicle the actor learns to fly. None [chosen: as every
    run before round 21 was trained; the allocation was added in flight only]."""
    allocation_input: bool = False
    """With :attr:`motor_allocation`: the actor also reads the allocation's estimated deficit of
    each motor (``1 - e``, :mod:`quadrl.policy.history`'s last four columns), so that it can tell
    what the allocation already corrects from what is left to it; the finished policy file asks to
    be flown so. A warm start from a file without these columns begins with zero weights on them
    (the same actions). False [chosen: as every run before round 22 was trained]."""
    allocation_dropout: float = 0.0
    """With :attr:`motor_allocation`: the share of training episodes in which the allocation sits
    out, drawn per episode: the motors get the actor's own commands and its estimates stay at
    healthy (the actor reads zero deficits where :attr:`allocation_input` is on), so that the actor
    still learns to fly a weak motor itself, as it must in a flight's first second, before the
    allocation's estimate has moved (round 22: trained with the allocation in every episode, a
    fresh run left the weak motor to it and tipped over). The test flights and the flying
    controller always fly with it. 0 [chosen: as every run before round 23 was trained]."""

    def __post_init__(self):
        check_history(self.history)
        for name, lo, hi in (("paper_hz", 1.0, 1000.0), ("agile_hz", 1.0, 1000.0), ("agile_share", 0.0, 1.0),
                             ("leg_s", 0.5, 120.0), ("jump_m", 0.1, 2.0), ("first_target_m", 0.0, 1.0), ("start_m", 0.05, 1.0),
                             ("max_load", 0.0, 3.0), ("min_thrust_to_weight", 1.0, 4.0), ("survival_bonus", 0.0, 10.0),
                             ("arrival_bonus", 0.0, 10.0), ("rate_penalty", 0.0, 10.0), ("curriculum", 0.0, 1.0),
                             ("agile_error_weight", 0.1, 10.0), ("allocation_dropout", 0.0, 1.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"adaptive config: {name} = {value!r} must be a number in [{lo:g}, {hi:g}]")
        final = self.survival_bonus_final
        if final is not None and (isinstance(final, bool) or not isinstance(final, (int, float)) or not (math.isfinite(final) and 0.0 <= final <= 10.0)):
            raise ValueError(f"adaptive config: survival_bonus_final = {final!r} must be null or a number in [0, 10]")
        symmetry_from_metadata({"symmetry": self.symmetry}, "adaptive", where="adaptive config")
        if self.teacher is not None and (not isinstance(self.teacher, str) or not self.teacher.strip()):
            raise ValueError(f"adaptive config: teacher = {self.teacher!r} must be a policy file or a shipped "
                             "controller's name (\"fully-learned\"), or null")
        for name in ("teacher_weight", "auxiliary_weight"):
            weight = getattr(self, name)
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not (math.isfinite(weight) and 0.0 <= weight <= 100.0):
                raise ValueError(f"adaptive config: {name} = {weight!r} must be a number in [0, 100]")
        if self.teacher_channels not in TEACHER_CHANNELS:
            raise ValueError(f"adaptive config: teacher_channels = {self.teacher_channels!r} must be one of "
                             f"{', '.join(map(repr, TEACHER_CHANNELS))}")
        for name in ("integral", "balanced_lift", "hover_lift", "mirror", "teacher_filter", "allocation_input"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"adaptive config: {name} = {getattr(self, name)!r} must be true or false")
        if self.motor_allocation is not None:
            self.allocation_settings()  # refuses a bad block in one line
        elif self.allocation_input:
            raise ValueError("adaptive config: allocation_input = true reads the motor allocation's estimates; "
                             "give motor_allocation ({} for the module's settings) or set allocation_input to false")
        elif self.allocation_dropout:
            raise ValueError(f"adaptive config: allocation_dropout = {self.allocation_dropout!r} is a share of episodes "
                             "without the motor allocation; give motor_allocation ({} for the module's settings) or set it to 0")
        if self.balanced_lift and self.hover_lift:
            raise ValueError("adaptive config: balanced_lift and hover_lift are two rules for the same lift check; set one")
        ranges = _checked_ranges("ranges", self.ranges)
        object.__setattr__(self, "ranges", {**_default_ranges(), **ranges} if set(ranges) != set(RANGE_LIMITS) else ranges)
        if isinstance(self.agile_ranges, dict) and "inertia_scale_paper" in self.agile_ranges:
            raise ValueError("adaptive config: agile_ranges['inertia_scale_paper'] is the paper family's; "
                             "the agile family's inertia is agile_ranges['inertia_scale_agile']")
        object.__setattr__(self, "agile_ranges", _checked_ranges("agile_ranges", self.agile_ranges))

    def allocation_settings(self) -> AllocationSettings | None:
        """The motor allocation trained with (:attr:`motor_allocation`), else None."""
        return AllocationSettings.from_metadata({"motor_allocation": self.motor_allocation}, where="adaptive config")

    def family_ranges(self, family: str) -> dict[str, Range]:
        """The ranges ``family`` (``"paper"`` or ``"agile"``) draws from: :attr:`ranges`, with
        :attr:`agile_ranges` over them for the agile family."""
        if family not in ("paper", "agile"):
            raise ValueError(f"family = {family!r} must be 'paper' or 'agile'")
        return {**self.ranges, **self.agile_ranges} if family == "agile" else dict(self.ranges)

    @property
    def input_width(self) -> int:
        return input_width(self.history, self.allocation_input)

    def to_dict(self) -> dict:
        d = asdict(self)
        for name in ("ranges", "agile_ranges"):
            d[name] = {k: asdict(v) for k, v in getattr(self, name).items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "AdaptiveConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"adaptive config: unknown field(s) {unknown}; allowed: {', '.join(sorted(known))}")
        return cls(**d)  # __post_init__ reads the ranges' dict forms


def _range_of(name: str, value, field_name: str = "ranges") -> "Range":
    """A :class:`Range` from its dict form (``lo`` and ``hi``, optional ``p`` and ``log``)."""
    if isinstance(value, Range) or not isinstance(value, dict):
        return value  # AdaptiveConfig names what is wrong with it
    known = {f.name for f in fields(Range)}
    if not {"lo", "hi"} <= set(value) <= known:
        raise ValueError(f"adaptive config: {field_name}[{name!r}] = {value!r} must give lo and hi, and may give p and log")
    return Range(**value)


def _checked_ranges(field_name: str, ranges: dict) -> dict[str, Range]:
    """``ranges`` (names to :class:`Range` or its dict form) checked against :data:`RANGE_LIMITS`,
    one line naming ``field_name``, the effect and the allowed range for the first bad one."""
    if not isinstance(ranges, dict):
        raise ValueError(f"adaptive config: {field_name} = {ranges!r} must map effect names to {{lo, hi, p, log}}")
    ranges = {k: _range_of(k, v, field_name) for k, v in ranges.items()}
    unknown = sorted(set(ranges) - set(RANGE_LIMITS))
    if unknown:
        raise ValueError(f"adaptive config: {field_name}: unknown range(s) {unknown}; allowed: {', '.join(RANGE_LIMITS)}")
    for name, r in ranges.items():
        lo_limit, hi_limit, unit = RANGE_LIMITS[name]
        where = f"adaptive config: {field_name}[{name!r}]"
        if not isinstance(r, Range):
            raise ValueError(f"{where} = {r!r} must be a Range(lo, hi, p, log)")
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (r.lo, r.hi, r.p)):
            raise ValueError(f"{where} = {r!r} must hold finite numbers")
        if not lo_limit <= r.lo <= r.hi <= hi_limit:
            raise ValueError(f"{where} = [{r.lo:g}, {r.hi:g}] must lie in [{lo_limit:g}, {hi_limit:g}] ({unit}) with lo <= hi")
        if not 0.0 <= r.p <= 1.0:
            raise ValueError(f"{where}.p = {r.p!r} must be a probability in [0, 1]")
        if r.log and r.lo <= 0.0:
            raise ValueError(f"{where} is log-uniform, so lo = {r.lo!r} must be > 0")
    return ranges


def usable_motors(efficiency: np.ndarray, balanced: bool, hover: bool = False) -> np.ndarray:
    """Motors' worth of lift at the cap with one motor at ``efficiency``: the other three at full
    (``3 + f``), with the weak motor's opposite matched for the roll and pitch balance (``2 + 2 f``;
    :attr:`AdaptiveConfig.balanced_lift`), or with every torque balanced as in a hover (``4 f``;
    :attr:`AdaptiveConfig.hover_lift`, :func:`quadrl.sim.vehicle.hover_motors`)."""
    f = np.minimum(efficiency, 1.0)
    if hover:
        return hover_motors(f)
    return 2.0 + 2.0 * f if balanced else 3.0 + f


DROPOUT_STREAM = 0x64726F70
"""The second seed word of each family's allocation-dropout draws ("drop"), so that they are a
stream of their own and a run without dropout draws its episodes as before [chosen]."""

NEUTRAL_EFFECTS = {"inertia_scale": 1.0, "latency": 0, "motor_delay": 0.0, "rpm_max": MAX_RPM, "motor_fault": 1.0,
                   "wind": {"strength": 0.0, "gust": 0.0}, "noise": 0.0}
"""Every effect the training course randomizes, at its neutral setting (the core's starting point)."""


def privileged_features(core) -> np.ndarray:
    """``(N, 18)`` the truth the critics see in training: log mass, log inertia (3), log
    thrust-to-weight at the motor cap, log torque-to-inertia, noise, motor delay, latency (s),
    the external force now (3, in weights), the four motor efficiencies, the hover speed's
    share of the cap, and the control period (in 25 ms)."""
    v = core.vehicles
    e = core.effects
    cap = e["rpm_max"].values["rpm"]
    weight = v.m * GRAVITY
    lift = (core.sim.efficiency.sum(axis=1)) * v.thrust_coeff * cap**2
    torque_to_inertia = v.L * v.thrust_coeff * cap**2 / v.inertia[:, 0]
    out = np.empty((core.n, PRIVILEGED_WIDTH), np.float32)
    out[:, 0] = np.log(v.m)
    out[:, 1:4] = np.log(v.inertia) / 5.0
    out[:, 4] = np.log(lift / weight)
    out[:, 5] = np.log(torque_to_inertia) / 5.0
    out[:, 6] = e["noise"].values["sigma"] * 10.0
    out[:, 7] = e["motor_delay"].values["beta"]
    out[:, 8] = e["latency"].values["steps"] * core.dt * 10.0
    out[:, 9:12] = core.sim.force / weight[:, None] * 10.0
    out[:, 12:16] = core.sim.efficiency
    out[:, 16] = v.hover_rpm / cap
    out[:, 17] = core.dt / 0.025
    return out


TEACHER_COMPETENCE = {"noise": 0.1, "motor_delay": 0.8, "external_force": 0.1}
"""The conditions a teacher's rows keep to besides a weak motor and no latency: sensor noise (std),
motor delay (beta at 40 Hz) and the external force now (in weights) at most these [chosen: where
the fully learned policy, the teacher, still flies >= 75% of the stress suite's tests at seed 1
(noise 0.1: 96%, motor delay 0.8: 87%, wind 0.1: 75%); taught in noisier, slower or windier flights as well,
the controller took the teacher's style there and lost the stress suite's latency, noise, delay and
wind ladders (docs/adaptive.md, round 14)]."""


def taught_rows(privileged, paper_hz: float):
    """``(B,)`` bool: the transitions :attr:`AdaptiveConfig.teacher` teaches, read from their
    privileged truth (:func:`privileged_features`, numpy or torch): the paper's vehicles (the
    period column at ``paper_hz``), a motor weaker than 1 now, no latency, and noise, motor delay
    and external force within :data:`TEACHER_COMPETENCE`."""
    period = privileged[:, 17]
    paper = abs(period - float(period_entry(1.0 / paper_hz))) < 1e-4
    weak = weak_motors(privileged).any(1)
    force = privileged[:, 9:12] / 10.0
    force = (force * force).sum(1) ** 0.5
    calm = ((privileged[:, 6] / 10.0 <= TEACHER_COMPETENCE["noise"]) & (privileged[:, 7] <= TEACHER_COMPETENCE["motor_delay"])
            & (force <= TEACHER_COMPETENCE["external_force"]))
    return paper & weak & (privileged[:, 8] == 0.0) & calm


def weak_motors(privileged):
    """``(B, 4)`` bool: the motors weaker than 1 now, read from the privileged truth
    (:func:`privileged_features`, numpy or torch): the commands ``teacher_channels="weak"`` teaches."""
    return privileged[:, 12:16] < 1.0


def privileged_mirror() -> tuple[np.ndarray, np.ndarray]:
    """``(source, sign)`` of :func:`privileged_features` under the half turn: the external force's
    x and y change sign, the motor efficiencies are relabelled as the motors are; masses, inertias
    (quadratic in the axes), ratios, severities and the period stay."""
    source = np.arange(PRIVILEGED_WIDTH, dtype=np.int64)
    sign = np.ones(PRIVILEGED_WIDTH, np.float32)
    sign[9:11] = -1.0
    source[12:16] = 12 + ACTION_SOURCE
    return source, sign


def mirror_half(batch: dict, history: int, rng: np.random.Generator, deficits: bool = False) -> dict:
    """A minibatch of :class:`~quadrl.rl.sac.ReplayBuffer` transitions (torch tensors) with a random
    half of its rows replaced by their mirror images (:data:`AdaptiveConfig.mirror`): the
    observation rows by :func:`~quadrl.policy.symmetry.mirror_table`, the actions' motors
    relabelled, the privileged truth by :func:`privileged_mirror`; rewards, terminations and
    discounts are the same (the mirrored flight is the same flight). The sampled tensors are
    fresh copies, so they are changed in place."""
    import torch

    # Half the rows [chosen: each transition and its image equally likely, as under a symmetric
    # distribution of flights].
    rows = torch.from_numpy(np.flatnonzero(rng.random(len(batch["reward"])) < 0.5))
    tables = {"obs": mirror_table(history, deficits=deficits), "next_obs": mirror_table(history, deficits=deficits),
              "action": (ACTION_SOURCE, np.ones(len(ACTION_SOURCE), np.float32))}
    if "privileged" in batch:
        tables["privileged"] = tables["next_privileged"] = privileged_mirror()
    for key, (source, sign) in tables.items():
        value = batch[key]
        value[rows] = value[rows][:, torch.from_numpy(source)] * torch.from_numpy(sign)
    return batch


class RandomizedVectorEnv(QuadrotorVectorEnv):
    """One vehicle family on the training course, every effect drawn per episode."""

    def __init__(self, num_envs: int, family: str, control_hz: float, config: AdaptiveConfig):
        steps_per_leg = max(1, int(round(config.leg_s * control_hz)))
        task = TrainingCourseTask(steps_per_leg, max_load=config.max_load, jump_radius=config.jump_m,
                                  first_target_radius=config.first_target_m, start_radius=config.start_m)
        ranges = config.family_ranges(family)  # refuses an unknown family before anything is built
        super().__init__(task, CoreConfig(control_hz, FAMILY_VEHICLES[family], dict(NEUTRAL_EFFECTS)), num_envs)
        self.adaptive = config
        self.ranges = ranges
        """The ranges this family (``"paper"`` or ``"agile"``) draws from (:meth:`AdaptiveConfig.family_ranges`)."""
        self.inertia_range = f"inertia_scale_{family}"
        self.randomizer = np.random.default_rng(0)
        self.difficulty = 1.0
        """The curriculum's place, in [0, 1]: how much of each effect's probability is drawn."""
        self.survival_bonus = config.survival_bonus
        """The survival bonus per 50 ms now (``AdaptiveConfig.survival_bonus_final`` fades it)."""
        self.arrival_bonus = config.arrival_bonus
        """The bonus per 50 ms at the target (``AdaptiveConfig.arrival_bonus``)."""
        self.rate_penalty = config.rate_penalty
        """The weight of the body-rate RMS near the target (``AdaptiveConfig.rate_penalty``)."""
        self.extra_error_weight = config.agile_error_weight - 1.0 if family == "agile" else 0.0
        """What this family's position-error weight adds to the paper's 1 (``AdaptiveConfig.agile_error_weight``)."""

    def seed_randomizer(self, seed: int) -> None:
        self.randomizer = np.random.default_rng([int(seed), 0x72616E64])

    def _reset_vehicles(self, index: np.ndarray) -> None:
        r, rng, n, hz, d = self.ranges, self.randomizer, len(index), self.core.config.control_hz, self.difficulty
        latency_steps = np.round(r["latency_s"].draw(rng, n, 0.0, d) * hz).astype(np.int64)
        fault = r["motor_fault"].draw(rng, n, 1.0, d)
        onset = rng.random(n) * self.task_duration_s
        options = {"disturbances": {
            "inertia_scale": r[self.inertia_range].draw(rng, n, 1.0, d),
            "latency": latency_steps.tolist(),
            "motor_delay": r["motor_delay"].draw(rng, n, 0.0, d),
            "motor_fault": {"efficiency": fault, "onset": np.where(rng.random(n) < 0.5, onset, 0.0)},
            "wind": {"strength": r["wind"].draw(rng, n, 0.0, d), "gust": r["gust"].draw(rng, n, 0.0, d)},
            "noise": r["noise"].draw(rng, n, 0.0, d),
        }}
        cap_share = r["rpm_max"].draw(rng, n, 1.0, d)
        self.core.reset(index, options)
        # The load and the motor cap last: the loaded vehicle, with its faulty motor, must still be
        # able to climb (thrust-to-weight >= min_thrust_to_weight); a load beyond that is lightened,
        # then a cap too low for it is raised.
        v, task, ratio = self.core.vehicles, self.core.task, self.adaptive.min_thrust_to_weight
        hover = self.adaptive.hover_lift
        lift_per_rpm2 = usable_motors(fault, self.adaptive.balanced_lift, hover) * v.thrust_coeff[index]
        empty_weight = task.empty_mass[index] * GRAVITY
        task.load_factor[index] = np.clip(lift_per_rpm2 * MAX_RPM**2 / (ratio * empty_weight), 1.0, task.load_factor[index])
        needed = np.sqrt(ratio * task.load_factor[index] * empty_weight / lift_per_rpm2)
        cap = np.clip(np.maximum(cap_share * MAX_RPM, needed), None, MAX_RPM)
        self.core.effects["rpm_max"].set(index, {"rpm": cap})
        if hover:  # still short, empty at the full cap: the weakest motor that hovers with the margin
            weakest = ratio * task.load_factor[index] * empty_weight / (hover_motors(1.0) * v.thrust_coeff[index] * cap**2)
            self.core.effects["motor_fault"].values["efficiency"][index] = np.minimum(np.maximum(fault, weakest), 1.0)

    def step(self, actions):
        targets_before = self.core.target_position.copy() if self.extra_error_weight else None
        obs, reward, terminated, truncated, info = super().step(actions)
        # The paper's step reward per 50 ms (DISCOUNT_PERIOD_S) plus the survival bonus and, at the
        # target, the arrival bonus less the rate penalty; less the agile family's extra error
        # weight; a crash stays -80. A vehicle reset at this step (reward 0) gets nothing. The
        # target is the one after the step: a leg's new target pays and charges nothing yet.
        flying = ~np.isin(self.core.failure, CRASH_CODES) & (self.core.steps > 0)
        scale = self.core.dt / DISCOUNT_PERIOD_S
        bonus = self.survival_bonus + (self.arrival_bonus * steady_at_target(self.core) if self.arrival_bonus else 0.0)
        if self.rate_penalty:
            bonus = bonus - self.rate_penalty * near_target_rate_rms(self.core)
        if self.extra_error_weight:
            same_leg = np.all(self.core.target_position == targets_before, axis=1)
            bonus = bonus - self.extra_error_weight * np.where(same_leg, self.core.measurement.error_norm, 0.0)
        reward = np.where(flying, (reward + bonus) * scale, reward)
        return obs, reward, terminated, truncated, info

    @property
    def task_duration_s(self) -> float:
        return self.core.task.max_steps * self.core.dt


class AdaptiveTrainingEnv:
    """The two families side by side as one batch: ``step(actions)`` for all ``N`` vehicles, the
    paper's first; returns the actors' input rows ``(N, W)``, rewards, terminations and
    truncations (NEXT_STEP autoreset, as :class:`QuadrotorVectorEnv`), and keeps the critics'
    :attr:`privileged` rows ``(N, 18)`` of the observations it returned."""

    def __init__(self, num_envs: int, config: AdaptiveConfig):
        from quadrl.policy.history import HistoryWindow
        from quadrl.policy.integral import PositionIntegral

        if num_envs < 2:
            raise ValueError(f"num_envs = {num_envs!r}: the adaptive controller trains on two vehicle families, so it needs >= 2")
        n_agile = int(round(num_envs * config.agile_share))
        n_agile = min(max(n_agile, 1 if config.agile_share > 0 else 0), num_envs - (1 if config.agile_share < 1 else 0))
        sizes = (num_envs - n_agile, n_agile)
        self.config = config
        self.num_envs = num_envs
        self.parts = []
        for (family, hz), size in zip((("paper", config.paper_hz), ("agile", config.agile_hz)), sizes):
            if size:
                env = RandomizedVectorEnv(size, family, hz, config)
                self.parts.append((env, HistoryWindow(size, config.history, env.core.dt)))
        self.privileged = np.zeros((num_envs, PRIVILEGED_WIDTH), np.float32)
        self.periods = np.concatenate([np.full(env.num_envs, env.core.dt) for env, _ in self.parts])
        """``(N,)`` each vehicle's control period (s)."""
        self._last_obs = [np.zeros((env.num_envs, 12), np.float32) for env, _ in self.parts]
        """What each family's actors read last (the observation, shifted by the integral where on)."""
        self.integrals = [PositionIntegral(env.num_envs, env.core.dt) if config.integral else None for env, _ in self.parts]
        """Each family's position integral (``config.integral``), else None."""
        settings = config.allocation_settings()
        self.allocations = [None if settings is None else MotorAllocation(env.num_envs, env.core.dt, settings)
                            for env, _ in self.parts]
        """Each family's motor allocation (``config.motor_allocation``), else None."""
        self.sitting_out = [np.zeros(env.num_envs, bool) for env, _ in self.parts]
        """Each family's vehicles whose allocation sits out this episode (``config.allocation_dropout``)."""
        self._dropout_draws = [np.random.default_rng([k, DROPOUT_STREAM]) for k in range(len(self.parts))]

    def _seen(self, k: int, obs: np.ndarray, restarted=None) -> np.ndarray:
        """What family ``k``'s actors read of ``obs``: the observation, or with the integral on, the
        error shifted by it (zeroed for the vehicles that ``restarted``; all when None), computed
        from float64 as the flying controller does."""
        integral = self.integrals[k]
        if integral is None:
            return obs
        integral.reset(restarted)
        return integral.shift(np.asarray(obs, dtype=np.float64))

    def _estimates(self, k: int) -> np.ndarray | None:
        """Family ``k``'s allocation estimates where the actor reads them (``config.allocation_input``),
        else None: as they stand after this step's re-scaling, what the next step's actor acts on."""
        return self.allocations[k].estimate if self.config.allocation_input else None

    def _draw_sitting_out(self, k: int, index=None) -> None:
        """Draw which of family ``k``'s vehicles (those at ``index``; all when None) fly their
        next episode without the allocation; draws nothing where ``allocation_dropout`` is 0, so
        that a run without it draws what it did before the option existed."""
        share = self.config.allocation_dropout
        if not share:  # (the config refuses a share without motor_allocation)
            return
        out = self.sitting_out[k]
        where = np.arange(len(out)) if index is None else np.asarray(index)
        out[where] = self._dropout_draws[k].random(len(where)) < share

    def set_progress(self, fraction: float) -> None:
        """Where training is (share of its budget): sets the curriculum of every family."""
        share, fraction = self.config.curriculum, float(min(1.0, max(0.0, fraction)))
        difficulty = 1.0 if share == 0 else float(min(1.0, fraction / share))
        bonus, final = self.config.survival_bonus, self.config.survival_bonus_final
        if final is not None and fraction > share:  # past the curriculum the bonus fades linearly to its final value
            bonus += (final - bonus) * (fraction - share) / (1.0 - share)
        for env, _ in self.parts:
            env.difficulty = difficulty
            env.survival_bonus = bonus

    def reset(self, seed: int | None = None):
        rows = []
        for k, (env, window) in enumerate(self.parts):
            part_seed = None if seed is None else (int(seed) + 100_003 * k)
            if part_seed is not None:
                env.seed_randomizer(part_seed)
            obs, _ = env.reset(seed=part_seed)
            seen = self._seen(k, obs)
            window.reset(np.arange(env.num_envs), seen)
            if self.allocations[k] is not None:
                self.allocations[k].reset()
            if part_seed is not None:
                self._dropout_draws[k] = np.random.default_rng([part_seed, DROPOUT_STREAM])
            self._draw_sitting_out(k)
            self._last_obs[k] = seen
            rows.append(window.inputs(seen, self._estimates(k)))
        self.privileged = np.concatenate([privileged_features(env.core) for env, _ in self.parts])
        return np.concatenate(rows), {}

    def step(self, actions):
        actions = np.asarray(actions)
        rows, rewards, terms, truncs = [], [], [], []
        start = 0
        for k, (env, window) in enumerate(self.parts):
            a = actions[start : start + env.num_envs]
            start += env.num_envs
            restarting = np.flatnonzero(env._needs_reset)
            allocation = self.allocations[k]
            # The allocation reads the observation the actor answered (its body rates), as in flight.
            sent = a if allocation is None else allocation.allocate(a, self._last_obs[k])
            out = np.flatnonzero(self.sitting_out[k]) if self.config.allocation_dropout else ()
            if len(out):  # the allocation sits out: their motors get the actor's commands, its estimates stay healthy
                sent[out] = np.clip(a[out], -1.0, 1.0)
                allocation.reset(out)
            obs, reward, term, trunc, _ = env.step(sent)
            if allocation is not None and restarting.size:
                allocation.reset(restarting)  # they were reset, not stepped: their next flight starts healthy
                self._draw_sitting_out(k, restarting)
            seen = self._seen(k, obs, restarting)
            window.push(self._last_obs[k], a)
            if restarting.size:
                window.reset(restarting, seen[restarting])
            self._last_obs[k] = seen
            rows.append(window.inputs(seen, self._estimates(k)))
            rewards.append(reward)
            terms.append(term)
            truncs.append(trunc)
        self.privileged = np.concatenate([privileged_features(env.core) for env, _ in self.parts])
        return np.concatenate(rows), np.concatenate(rewards), np.concatenate(terms), np.concatenate(truncs), {}
