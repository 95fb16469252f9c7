"""Disturbance effects of SPEC 10: each a small object with one job, applied by the core at a
fixed point of the step.

An effect declares its *stage*, where it acts:

- ``vehicle``: a vehicle parameter, set at each reset (``inertia_scale``; ``payload``, which sets
  the task's pick-up mass factor);
- ``command``: the rotor-speed commands, in this order: ``latency``, then ``motor_delay``;
- ``physics``: an input of the integrator beside the commands (``rpm_max`` -> motor cap,
  ``motor_fault`` -> motor efficiency, ``wind`` -> external force);
- ``observation``: what the controller sees (``noise``).

Every severity is per vehicle (an ``(N,)`` array, or ``(N, 3)`` for a vector), so one vector
environment can fly a whole ladder of severities at once; ``reset(options={"disturbances":
{...}})`` changes them for the vehicles being reset, and they hold until changed. Each effect that
draws random numbers has its own generator per vehicle, seeded from the vehicle's seed and the
effect's stream number, so an effect's draws never shift another's, the noise stream is the
paper's own, and the same seed gives the same flight at any batch size.

Adding an effect: one class here, one line in :data:`EFFECTS`, one test; the stress axes
(:mod:`quadrl.eval.stress`) name it if it should have a ladder.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from quadrl.envs.observation import OBS_SIZE
from quadrl.sim.motors import MOTOR_DELAY_BLEND, MotorDelay, motor_delay_memory
from quadrl.sim.sensors import SENSOR_NOISE_STD
from quadrl.sim.vehicle import GRAVITY, MAX_RPM

NOISE_BLOCK_STEPS = 64
"""Each vehicle's sensor noise is drawn 64 steps at a time from its own generator [chosen: one
generator call per vehicle per 64 steps instead of every step; the stream is the same for the
single and the vector environment, so their equality holds with disturbances on]."""

NOISE_STREAM = 0x6E6F697365
"""Second entry of the seed sequence of each vehicle's sensor-noise generator [chosen]: noise
draws never shift the episode generator, so a flight's vehicle and start do not depend on
whether disturbances are on."""

EFFECT_STREAM = 0x656666656374
"""Second entry of the seed sequences of the other effects' generators; the third is the
effect's place in :data:`EFFECTS` [chosen]."""

PAPER_DISTURBANCES = {"noise": SENSOR_NOISE_STD, "motor_delay": 1.0 - MOTOR_DELAY_BLEND}
"""``disturbances=True``: the paper's pair, sensor noise 0.05 and motor delay 0.5 [paper 4.2]."""

MAX_LATENCY_STEPS = 100
"""Longest latency accepted (control steps) [chosen: 1 s at 100 Hz; far past any ladder]."""


# ------------------------------------------------------------------------------------- parsing
def _number(where: str, value: Any) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{where} = {value!r} must be a number")
    return float(value)


def per_vehicle(where: str, value: Any, n: int, *, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False, hi_open: bool = False, integer: bool = False, allowed: str = "") -> np.ndarray:
    """A severity as an ``(n,)`` float array: one number for all vehicles or one per vehicle,
    checked against ``[lo, hi]`` (open ends where asked); the error names ``where``, the value
    and the allowed range."""
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where} = {value!r} must be a number or {n} numbers, one per vehicle") from None
        if arr.shape not in ((), (n,)):
            raise ValueError(f"{where} must be a number or have shape ({n},) (one per vehicle), got shape {arr.shape}")
        if arr.dtype == bool:
            raise ValueError(f"{where} = {value!r} must be numbers")
    else:
        arr = np.asarray(_number(where, value))
    arr = np.broadcast_to(arr, (n,)).astype(np.float64)
    rng_text = allowed or _range_text(lo, hi, lo_open, hi_open)
    for x in arr:
        ok = math.isfinite(x)
        if ok and lo is not None:
            ok = x > lo if lo_open else x >= lo
        if ok and hi is not None:
            ok = x < hi if hi_open else x <= hi
        if ok and integer:
            ok = float(x).is_integer()
        if not ok:
            what = "a whole number in " if integer else ""
            raise ValueError(f"{where} = {_show(x)} is outside the allowed range: it must be {what}{rng_text}")
    return arr


def _show(x: float):
    return int(x) if math.isfinite(x) and float(x).is_integer() else x


def _range_text(lo, hi, lo_open, hi_open) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}{right}"


def _fields(key: str, value: Any, allowed: tuple[str, ...], scalar_field: str) -> dict[str, Any]:
    """An effect's settings as a dict: a bare number is its ``scalar_field``."""
    if isinstance(value, dict):
        unknown = set(value) - set(allowed)
        if unknown:
            raise ValueError(f"disturbances[{key!r}] has unknown field(s) {sorted(unknown)}; allowed: {', '.join(allowed)}")
        return dict(value)
    return {scalar_field: value}


# ------------------------------------------------------------------------------------- effects
class Effect:
    """Base of the effects: per-vehicle settings ``self.values`` (name -> array), a neutral value
    for vehicles that do not have the effect, and hooks the core calls. Subclasses set ``key``,
    ``stage``, ``unit``, ``neutral`` and ``parse``, and override the hooks of their stage."""

    key: ClassVar[str]
    stage: ClassVar[str]
    unit: ClassVar[str]
    summary: ClassVar[str]
    neutral: ClassVar[Any]
    """The setting that leaves the model as the paper has it (for vehicles without the effect)."""
    settings_doc: ClassVar[str] = ""
    """How to write it in ``disturbances=``, where it takes more than one number."""
    paper_value: ClassVar[Any] = None
    """The paper's own setting where it has one outside ``disturbances=True``."""

    def __init__(self, core, settings: dict[str, np.ndarray]):
        self.n = core.n
        self.values = {k: np.array(v, dtype=np.float64) for k, v in settings.items()}
        self.rngs: list[np.random.Generator | None] = [None] * core.n

    @classmethod
    def parse(cls, value: Any, n: int) -> dict[str, np.ndarray]:
        raise NotImplementedError

    @classmethod
    def neutral_settings(cls, n: int) -> dict[str, np.ndarray]:
        return cls.parse(cls.neutral, n)

    def set(self, index: np.ndarray, settings: dict[str, np.ndarray]) -> None:
        for k, v in settings.items():
            self.values[k][index] = v

    def severity(self) -> np.ndarray:
        """``(N,)`` the effect's main number per vehicle (for logs and the stress suite)."""
        return self.values[next(iter(self.values))]

    def on_seed(self, i: int, seed: int, stream: int) -> None:
        self.rngs[i] = np.random.default_rng([int(seed), EFFECT_STREAM, stream])

    def on_reset(self, core, index: np.ndarray) -> None:
        """A new episode for the vehicles at ``index`` (after their vehicle is set)."""

    def command(self, core, rpm: np.ndarray) -> np.ndarray:
        return rpm

    def physics(self, core) -> None:
        """Set the simulator's per-vehicle inputs before a step."""

    def after_step(self, core) -> None:
        """Advance the effect's own state by one control step."""

    def observe(self, core, obs: np.ndarray) -> np.ndarray:
        return obs


class SensorNoiseEffect(Effect):
    """``noise`` sigma: Gaussian noise of standard deviation sigma on every observation component,
    every step (paper: 0.05), from each vehicle's own noise generator, 64 steps at a time."""

    key, stage, unit, neutral = "noise", "observation", "std of every observation component (m, rad, m/s, rad/s)", 0.0
    summary = "Gaussian noise on every observation component, every step"

    @classmethod
    def parse(cls, value, n):
        return {"sigma": per_vehicle("disturbances['noise']", value, n, lo=0.0)}

    def __init__(self, core, settings):
        super().__init__(core, settings)
        self._noise = np.zeros((core.n, NOISE_BLOCK_STEPS, OBS_SIZE))
        self._used = np.full(core.n, NOISE_BLOCK_STEPS)

    def on_seed(self, i, seed, stream):
        # The paper's stream, unchanged since before the effects existed (results stay bit-identical).
        self.rngs[i] = np.random.default_rng([int(seed), NOISE_STREAM])
        self._used[i] = NOISE_BLOCK_STEPS  # the next observation draws a fresh block

    def set(self, index, settings):
        super().set(index, settings)
        self._used[index] = NOISE_BLOCK_STEPS  # the rest of a block drawn at the old sigma is not used

    def observe(self, core, obs):
        sigma = self.values["sigma"]
        for i in np.flatnonzero(self._used >= NOISE_BLOCK_STEPS):
            if self.rngs[i] is None:
                core.seed(int(i), None)
            self._noise[i] = self.rngs[i].normal(0.0, sigma[i], (NOISE_BLOCK_STEPS, OBS_SIZE))
            self._used[i] = 0
        obs += self._noise[np.arange(self.n), self._used]
        self._used += 1
        return obs


class LatencyEffect(Effect):
    """``latency`` k (whole control steps): the command computed from the observation of step t
    acts from step t + k; during the first k steps of an episode the motors hold the vehicle's
    hover speed."""

    key, stage, unit, neutral = "latency", "command", "control steps", 0
    summary = "the action of step t acts from step t + k; hover speed before"

    @classmethod
    def parse(cls, value, n):
        return {"steps": per_vehicle("disturbances['latency']", value, n, lo=0, hi=MAX_LATENCY_STEPS, integer=True)}

    def __init__(self, core, settings):
        super().__init__(core, settings)
        self._queue = np.zeros((core.n, 1, 4))

    def _fit(self) -> None:
        need = int(self.values["steps"].max()) + 1
        if self._queue.shape[1] < need:
            extra = np.repeat(self._queue[:, -1:], need - self._queue.shape[1], axis=1)
            self._queue = np.concatenate([self._queue, extra], axis=1)

    def set(self, index, settings):
        super().set(index, settings)
        self._fit()

    def on_reset(self, core, index):
        self._fit()
        self._queue[index] = core.vehicles.hover_rpm[index, None, None]

    def command(self, core, rpm):
        self._queue[:, 1:] = self._queue[:, :-1]
        self._queue[:, 0] = rpm
        return self._queue[np.arange(self.n), self.values["steps"].astype(np.int64)]


class MotorDelayEffect(Effect):
    """``motor_delay`` beta: ``Omega_bar_t = (1 - beta) Omega_t + beta Omega_bar_(t-1)`` at 40 Hz
    (paper 0.5: a time constant of 36 ms); at another control rate ``beta ** (40 / hz)``, the same
    time constant. The filter starts at the vehicle's hover speed."""

    key, stage, unit, neutral = "motor_delay", "command", "filter memory beta at 40 Hz, in [0, 1)", 0.0
    summary = "exponential filter on the rotor-speed commands, time constant kept at any rate"

    @classmethod
    def parse(cls, value, n):
        return {"beta": per_vehicle("disturbances['motor_delay']", value, n, lo=0.0, hi=1.0, hi_open=True)}

    def __init__(self, core, settings):
        super().__init__(core, settings)
        self._filter = None
        self._rebuild(core)

    def _rebuild(self, core) -> None:
        beta = motor_delay_memory(self.values["beta"], core.config.control_hz)
        blend = 1.0 - beta
        # One shared number when every vehicle has the same (the paper's filter, bit for bit).
        uniform = np.all(blend == blend[0])
        memory = None if self._filter is None else self._filter.memory
        self._filter = MotorDelay(self.n, float(blend[0]) if uniform else blend)
        if memory is not None:
            self._filter.memory[:] = memory
        self._core = core

    def set(self, index, settings):
        super().set(index, settings)
        self._rebuild(self._core)

    def on_reset(self, core, index):
        self._filter.reset(index, core.vehicles.hover_rpm[index, None])

    def command(self, core, rpm):
        return self._filter(rpm)


class MotorCapEffect(Effect):
    """``rpm_max``: the motors' top speed (paper model 10646 RPM); actions still map as
    ``5323 (1 + a)``, so a cap below 10646 clips the top of the command range."""

    key, stage, unit, neutral = "rpm_max", "physics", "RPM", MAX_RPM
    summary = "motor speed cap; the action mapping is unchanged"

    @classmethod
    def parse(cls, value, n):
        return {"rpm": per_vehicle("disturbances['rpm_max']", value, n, lo=0.0, lo_open=True)}

    def physics(self, core):
        core.sim.motor_cap[:] = self.values["rpm"]
        core.sim.capped = True


class MotorFaultEffect(Effect):
    """``motor_fault``: one motor's thrust and yaw torque scaled by ``efficiency`` in (0, 1] from
    ``onset`` seconds (default 0); ``motor`` 1-4, drawn per episode when not given."""

    key, stage, unit, neutral = "motor_fault", "physics", "efficiency of the faulty motor, in (0, 1]", 1.0
    summary = "one motor's thrust and yaw torque scaled by an efficiency from an onset time"
    settings_doc = "`0.7`, or `{efficiency, motor (1-4; default drawn per episode), onset (s, default 0)}`"
    FIELDS = ("efficiency", "motor", "onset")

    @classmethod
    def parse(cls, value, n):
        f = _fields("motor_fault", value, cls.FIELDS, "efficiency")
        if "efficiency" not in f:
            raise ValueError("disturbances['motor_fault'] needs an 'efficiency' in (0, 1]")
        return {
            "efficiency": per_vehicle("disturbances['motor_fault']['efficiency']", f["efficiency"], n, lo=0.0, lo_open=True, hi=1.0),
            # 0 = drawn per episode.
            "motor": per_vehicle("disturbances['motor_fault']['motor']", f["motor"], n, lo=1, hi=4, integer=True,
                                 allowed="a motor index in 1-4") if f.get("motor") is not None else np.zeros(n),
            "onset": per_vehicle("disturbances['motor_fault']['onset']", f.get("onset", 0.0), n, lo=0.0),
        }

    def __init__(self, core, settings):
        super().__init__(core, settings)
        self.motor = np.zeros(core.n, dtype=np.int64)
        """``(N,)`` 0-based index of each vehicle's faulty motor this episode."""

    def on_reset(self, core, index):
        for i in index:
            drawn = int(self.rngs[i].integers(0, 4)) if self.rngs[i] is not None else 0
            given = int(self.values["motor"][i])
            self.motor[i] = given - 1 if given else drawn

    def physics(self, core):
        eff = core.sim.efficiency
        eff[:] = 1.0
        on = core.steps * core.dt >= self.values["onset"] - 1e-12
        rows = np.flatnonzero(on)
        eff[rows, self.motor[rows]] = self.values["efficiency"][rows]


class WindEffect(Effect):
    """``wind``: a force on the centre of mass, world frame, in units of the vehicle's current
    weight: ``F = m g (mean + strength * u + gust(t))`` with ``u`` a horizontal unit vector drawn
    per episode and ``gust`` an Ornstein-Uhlenbeck process per axis of stationary standard
    deviation ``gust`` and correlation time ``tau`` (default 1 s), drawn from its stationary law
    at reset and held over each control step. A bare number is ``strength`` (the stress axis)."""

    key, stage, unit, neutral = "wind", "physics", "fraction of the vehicle's weight", 0.0
    summary = "force on the centre of mass: mean + steady horizontal + Ornstein-Uhlenbeck gusts"
    settings_doc = ("`0.1` (steady, horizontal, direction drawn per episode), or `{mean: [x, y, z], strength, gust, "
                    "tau (s, default 1)}`")
    FIELDS = ("mean", "strength", "gust", "tau")
    DEFAULT_TAU_S = 1.0  # [SPEC 10]

    @classmethod
    def parse(cls, value, n):
        f = _fields("wind", value, cls.FIELDS, "strength")
        mean = f.get("mean", (0.0, 0.0, 0.0))
        try:
            mean_arr = np.asarray(mean, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"disturbances['wind']['mean'] = {mean!r} must be 3 numbers (x, y, z), in weights") from None
        if mean_arr.shape not in ((3,), (n, 3)) or mean_arr.dtype == bool:
            raise ValueError(f"disturbances['wind']['mean'] must have shape (3,) or ({n}, 3), got {mean!r}")
        if not np.all(np.isfinite(mean_arr)):
            raise ValueError(f"disturbances['wind']['mean'] = {mean!r} must be finite")
        return {
            "strength": per_vehicle("disturbances['wind']['strength']", f.get("strength", 0.0), n, lo=0.0),
            "gust": per_vehicle("disturbances['wind']['gust']", f.get("gust", 0.0), n, lo=0.0),
            "tau": per_vehicle("disturbances['wind']['tau']", f.get("tau", cls.DEFAULT_TAU_S), n, lo=0.0, lo_open=True),
            "mean": np.broadcast_to(mean_arr, (n, 3)).copy(),
        }

    def severity(self):
        return self.values["strength"] + self.values["gust"] + np.linalg.norm(self.values["mean"], axis=1)

    def __init__(self, core, settings):
        super().__init__(core, settings)
        self.direction = np.zeros((core.n, 3))
        self.gust_state = np.zeros((core.n, 3))
        """``(N, 3)`` the OU gust now (in weights, before scaling by ``gust``)."""
        self._draws = np.zeros((core.n, NOISE_BLOCK_STEPS, 3))
        self._used = np.full(core.n, NOISE_BLOCK_STEPS)

    def on_seed(self, i, seed, stream):
        super().on_seed(i, seed, stream)
        self._used[i] = NOISE_BLOCK_STEPS

    def _normals(self, core) -> np.ndarray:
        for i in np.flatnonzero(self._used >= NOISE_BLOCK_STEPS):
            if self.rngs[i] is None:
                core.seed(int(i), None)
            self._draws[i] = self.rngs[i].standard_normal((NOISE_BLOCK_STEPS, 3))
            self._used[i] = 0
        out = self._draws[np.arange(self.n), self._used]
        self._used += 1
        return out

    def on_reset(self, core, index):
        for i in index:
            if self.rngs[i] is None:
                core.seed(int(i), None)
            angle = self.rngs[i].uniform(0.0, 2.0 * np.pi)
            self.direction[i] = (np.cos(angle), np.sin(angle), 0.0)
            self.gust_state[i] = self.rngs[i].standard_normal(3)  # the stationary law, unit variance

    def physics(self, core):
        v = self.values
        weights = v["mean"] + v["strength"][:, None] * self.direction + v["gust"][:, None] * self.gust_state
        core.sim.force[:] = (core.vehicles.m * GRAVITY)[:, None] * weights

    def after_step(self, core):
        # Exact OU update over one control step, unit stationary variance (scaled in physics()).
        decay = np.exp(-core.dt / self.values["tau"])[:, None]
        self.gust_state = decay * self.gust_state + np.sqrt(1.0 - decay**2) * self._normals(core)


class InertiaScaleEffect(Effect):
    """``inertia_scale`` k: every inertia term multiplied by k (1 = the paper's model), a path from
    the paper's sluggish vehicles toward agile ones (k < 1)."""

    key, stage, unit, neutral = "inertia_scale", "vehicle", "factor on every inertia term", 1.0
    summary = "every inertia term multiplied by k"

    @classmethod
    def parse(cls, value, n):
        return {"k": per_vehicle("disturbances['inertia_scale']", value, n, lo=0.0, lo_open=True)}

    def vehicle_settings(self, index) -> dict[str, np.ndarray]:
        return {"inertia_scale": self.values["k"][index]}


class PayloadEffect(Effect):
    """``payload`` p (payload course only): the pick-up multiplies the mass by ``1 + p`` (paper
    0.3); the hub still grows by 0.1 m."""

    key, stage, unit, neutral = "payload", "vehicle", "fraction of the empty mass", 0.3
    summary = "payload mass picked up on the course, as a fraction of the empty mass (payload course only)"
    paper_value = 0.3  # the course's own pick-up [paper 4.2], on whether or not disturbances are

    @classmethod
    def parse(cls, value, n):
        return {"p": per_vehicle("disturbances['payload']", value, n, lo=0.0)}

    def on_reset(self, core, index):
        core.task.payload_factor[index] = 1.0 + self.values["p"][index]


EFFECTS: dict[str, type[Effect]] = {
    cls.key: cls
    for cls in (
        # The core applies them in this order within each stage.
        InertiaScaleEffect,
        PayloadEffect,
        LatencyEffect,
        MotorDelayEffect,
        MotorCapEffect,
        MotorFaultEffect,
        WindEffect,
        SensorNoiseEffect,
    )
}
"""Every effect by its key; the order is the order of application."""


def parse_disturbances(value: Any, n: int) -> dict[str, dict[str, np.ndarray]]:
    """``disturbances=`` as per-vehicle settings by effect key: False/None none, True the paper's
    pair, or a mapping ``{key: severity or settings}`` (severities one number or one per vehicle)."""
    if value is None or value is False or (isinstance(value, np.bool_) and not value):
        return {}
    if value is True or (isinstance(value, np.bool_) and value):
        value = PAPER_DISTURBANCES
    if not isinstance(value, dict):
        raise ValueError(f"disturbances = {value!r} must be True, False or a mapping of effects "
                         f"({', '.join(EFFECTS)}) to severities")
    out = {}
    for key, setting in value.items():
        if key not in EFFECTS:
            raise ValueError(f"disturbances: unknown effect {key!r}; choose from {', '.join(EFFECTS)}")
        out[key] = EFFECTS[key].parse(setting, n)
    return {k: out[k] for k in EFFECTS if k in out}


def parse_assignments(items: list[str], base: dict | None = None) -> dict:
    """``KEY=VALUE`` strings (the CLI's ``--disturbance``) merged onto ``base``: ``noise=0.1``,
    ``latency=2``, ``wind.gust=0.05`` (one field of an effect), or a JSON value
    (``wind={"mean": [0.1, 0, 0], "gust": 0.05}``). Checked by :func:`parse_disturbances`."""
    import json

    out: dict = {k: (dict(v) if isinstance(v, dict) else v) for k, v in (base or {}).items()}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise ValueError(f"--disturbance {item!r} must look like KEY=VALUE, e.g. noise=0.1 or wind.gust=0.05 "
                             f"(effects: {', '.join(EFFECTS)})")
        try:
            value = json.loads(text)
        except ValueError:
            raise ValueError(f"--disturbance {item!r}: {text!r} is not a number or a JSON value") from None
        effect, dot, fieldname = key.partition(".")
        if effect not in EFFECTS:
            raise ValueError(f"--disturbance: unknown effect {effect!r}; choose from {', '.join(EFFECTS)}")
        if dot:
            current = out.get(effect)
            current = dict(current) if isinstance(current, dict) else ({} if current is None else {"__scalar__": current})
            scalar = current.pop("__scalar__", None)
            if scalar is not None:
                main = {"motor_fault": "efficiency", "wind": "strength"}.get(effect)
                if main is None:
                    raise ValueError(f"--disturbance {item!r}: the {effect} effect has no field {fieldname!r}")
                current[main] = scalar
            current[fieldname] = value
            out[effect] = current
        else:
            out[effect] = value
    parse_disturbances(out, 1)
    return out


def describe(spec: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """A JSON-friendly view of parsed disturbances (one value where all vehicles agree)."""
    view: dict[str, Any] = {}
    for key, settings in spec.items():
        fields = {}
        for name, arr in settings.items():
            arr = np.asarray(arr)
            same = bool(np.all(arr == arr[0]))
            fields[name] = (arr[0].tolist() if same else arr.tolist())
        view[key] = fields[next(iter(fields))] if len(fields) == 1 else fields
    return view


def effect_table() -> list[dict[str, str]]:
    """Every effect with its stage, unit, value when off, the paper's value (``disturbances=True``)
    and how to write it (the README's table is checked against this)."""
    rows = []
    for k, c in EFFECTS.items():
        paper = PAPER_DISTURBANCES.get(k, c.paper_value)
        rows.append({"effect": f"`{k}`", "acts on": c.stage, "unit": c.unit, "off": f"{c.neutral:g}",
                     "paper": "-" if paper is None else f"{paper:g}", "what": c.summary,
                     "settings": c.settings_doc or "one number"})
    return rows
