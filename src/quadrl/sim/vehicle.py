"""Vehicle parameters of the paper's plus-shaped quadrotor, their derived quantities and the
parameter distributions of SPEC.md section 2.

A batch of vehicles is a :class:`Vehicles` object: one float64 array per parameter, shape
``(N,)``. Derived quantities (thrust coefficient, inertia, hover speed) are recomputed whenever a
parameter changes, so a payload pick-up mid-flight is :meth:`Vehicles.update` on some indices,
without rebuilding the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81
"""Gravitational acceleration (m/s^2) [paper 2.3]."""

PROP_PITCH_IN = 3.126
"""Propeller pitch alpha (in) [derived: the only pitch for which the fixed vehicle, d=10 in and
m=1.2 kg, hovers at the paper's 5323 RPM]."""

YAW_DRAG_M = 0.0245
"""Yaw drag coefficient b (m): yaw torque = b * (T1 - T2 + T3 - T4) [chosen: the value of the
simulator the paper's model descends from]."""

HOVER_RPM_FIXED = 5323.0
"""Hover speed of the fixed vehicle (RPM) [paper 4.1]; the centre of the normalized action."""

MAX_RPM = 2.0 * HOVER_RPM_FIXED
"""Motor saturation (RPM) [paper 4; derived: 2 x 5323 = 10646]."""

_THRUST_A = 4.392e-8
_THRUST_B = 4.23e-4
# [paper Eq. thrust] T = A * Omega * d^3.5 / sqrt(alpha) * (B * Omega * alpha) = k_T * Omega^2.


def thrust_coefficient(diameter_in: np.ndarray | float) -> np.ndarray:
    """``k_T`` (N/RPM^2) of one rotor with a propeller of ``diameter_in`` inches [paper Eq. thrust]."""
    d = np.asarray(diameter_in, dtype=np.float64)
    return _THRUST_A * d**3.5 / np.sqrt(PROP_PITCH_IN) * (_THRUST_B * PROP_PITCH_IN)


def hover_motors(efficiency) -> np.ndarray:
    """Motors' worth of lift a vehicle can hover with when its weakest motor has ``efficiency``
    (each motor's thrust and yaw reaction scaled by its own; SPEC 10): ``4 f``.

    Why not ``3 + f``. A hover holds every torque at zero, and for the plus frame of SPEC 1
    (``tau = (L (T1 - T3), L (T2 - T4), b (T1 - T2 + T3 - T4))``) that means ``T1 = T3``, ``T2 = T4`` and
    ``T1 + T3 = T2 + T4``: all four thrusts equal, so none can exceed what the weakest gives at the
    cap. The same holds for a flight's average between two steady moments (the torques' averages
    are the change of angular momentum over the time, which is small), so a vehicle below this lift
    sinks on average wherever it yaws level (docs/adaptive.md, round 19)."""
    return 4.0 * np.minimum(np.asarray(efficiency, dtype=np.float64), 1.0)


def inertia_diagonal(mass_kg: np.ndarray, hub_radius_m: np.ndarray, arm_m: np.ndarray) -> np.ndarray:
    """Diagonal inertia ``(Ixx, Iyy, Izz)`` (kg m^2), shape ``(N, 3)``.

    [chosen, SPEC 1] Beard's sphere plus four point masses with the total mass in each term:
    ``Ixx = Iyy = 2 m r^2 / 5 + 2 m L^2``, ``Izz = 2 m r^2 / 5 + 4 m L^2``.
    """
    sphere = 0.4 * mass_kg * hub_radius_m**2
    arms = mass_kg * arm_m**2
    return np.stack([sphere + 2.0 * arms, sphere + 2.0 * arms, sphere + 4.0 * arms], axis=-1)


def agile_inertia_diagonal(mass_kg: np.ndarray, motor_mass_kg: np.ndarray, hub_radius_m: np.ndarray, arm_m: np.ndarray) -> np.ndarray:
    """Diagonal inertia of an agile vehicle (SPEC 10), shape ``(N, 3)``.

    [chosen, SPEC 10] Beard's formula with separate masses, as it is written: the hub (every mass
    but the motors', a payload included) a solid sphere of radius ``r``, four motors of
    ``motor_mass / 4`` each as point masses at ``L``:
    ``Ixx = Iyy = 2 (m - m_mot) r^2 / 5 + m_mot L^2 / 2``, ``Izz = 2 (m - m_mot) r^2 / 5 + m_mot L^2``.
    """
    sphere = 0.4 * (mass_kg - motor_mass_kg) * hub_radius_m**2
    arms = motor_mass_kg * arm_m**2
    return np.stack([sphere + 0.5 * arms, sphere + 0.5 * arms, sphere + arms], axis=-1)


ENVELOPE = {
    "d": (2.0, 30.0),
    "r": (0.01, 1.0),
    "L": (0.02, 3.0),
    "m": (0.01, 100.0),
}
"""Where the model's formulas are meant to hold [chosen]: propellers of 2-30 in, hubs of 1 cm to
1 m, arms of 2 cm to 3 m, 10 g to 100 kg. Every SPEC 2 and SPEC 10 set (with its payload) lies
well inside; a ``reset`` option outside it is refused unless explicitly allowed."""


def outside_envelope(d, r, L, m) -> str | None:
    """A message naming the first parameter outside :data:`ENVELOPE`, or None."""
    for name, arr in (("d", d), ("r", r), ("L", L), ("m", m)):
        lo, hi = ENVELOPE[name]
        arr = np.atleast_1d(arr)
        bad = (arr < lo) | (arr > hi)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            return (f"{_FIELD_DOC[name]} = {float(arr[i])!r} is outside the model's envelope [{lo:g}, {hi:g}]")
    return None


def _as_param_array(name: str, value, n: int | None) -> np.ndarray:
    # A copy: the batch owns its arrays and update() writes into them, never into the caller's.
    arr = np.array(value, dtype=np.float64, ndmin=1)
    if arr.ndim != 1:
        raise ValueError(f"vehicle parameter {name!r} must be a scalar or a 1-D array, got shape {arr.shape}")
    if n is not None and arr.shape[0] == 1 and n != 1:
        arr = np.full(n, arr[0])
    return arr


_FIELD_DOC = {
    "d": "propeller diameter d (in)",
    "r": "hub radius r (m)",
    "L": "arm length L (m)",
    "m": "mass m (kg)",
}


def validate_parameters(d: np.ndarray, r: np.ndarray, L: np.ndarray, m: np.ndarray, numbers=None, *,
                        check_hover: bool = True) -> None:
    """Raise ``ValueError`` naming the field, the value and the allowed range for a vehicle the
    model cannot fly: a non-finite or non-positive parameter, or (``check_hover``) one too heavy to
    hover at :data:`MAX_RPM` (all four rotors together must lift more than ``m g``). ``numbers``
    are the vehicles' indices in their batch, for the message (default ``0 .. N-1``)."""
    label = (lambda i: i) if numbers is None else (lambda i: int(np.atleast_1d(numbers)[i]))
    for name, arr in (("d", d), ("r", r), ("L", L), ("m", m)):
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(arr) | ~(arr > 0.0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"vehicle {label(i)}: {_FIELD_DOC[name]} = {float(arr[i])!r} is outside the allowed range: "
                f"it must be finite and > 0"
            )
    if not check_hover:
        return
    max_mass = 4.0 * thrust_coefficient(d) * MAX_RPM**2 / GRAVITY
    bad = m >= max_mass
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"vehicle {label(i)}: mass m = {float(m[i])!r} kg is outside the allowed range: with d = {float(d[i]):.4g} in "
            f"the four rotors lift at most {max_mass[i]:.4g} kg at the {MAX_RPM:.0f} RPM motor limit, "
            f"so m must be in (0, {max_mass[i]:.4g}) kg"
        )


def _check_extras(motor_fraction: np.ndarray, inertia_scale: np.ndarray, numbers=None) -> None:
    label = (lambda i: i) if numbers is None else (lambda i: int(np.atleast_1d(numbers)[i]))
    with np.errstate(invalid="ignore"):
        bad = ~np.isnan(motor_fraction) & ~((motor_fraction > 0.0) & (motor_fraction < 1.0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"vehicle {label(i)}: motor mass fraction f = {float(motor_fraction[i])!r} is outside the allowed "
                         "range: it must be in (0, 1) (agile vehicles, SPEC 10), or NaN for the paper's inertia model")
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(inertia_scale) | ~(inertia_scale > 0.0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"vehicle {label(i)}: inertia_scale = {float(inertia_scale[i])!r} is outside the allowed range: "
                         "it must be finite and > 0 (1 = the model's inertia)")


class Vehicles:
    """A batch of ``N`` vehicles: parameters ``d, r, L, m`` (shape ``(N,)``) and derived
    ``thrust_coeff`` (N/RPM^2), ``inertia`` (``(N, 3)``, kg m^2) and ``hover_rpm``.

    Two optional per-vehicle settings beyond the paper (SPEC 10): ``motor_fraction`` ``f`` makes
    a vehicle *agile* (inertia from separate hub and motor masses, :func:`agile_inertia_diagonal`,
    the motors weighing ``f m`` of the mass at that moment, and keeping that weight when a payload
    later changes ``m``); NaN, the default, is the paper's inertia model. ``inertia_scale``
    multiplies every inertia term (default 1).

    The arrays are owned by this object and updated in place by :meth:`update`, so a simulator
    holding it sees mid-flight changes (payload pick-up) at the next step.
    """

    __slots__ = ("d", "r", "L", "m", "motor_mass", "inertia_scale", "thrust_coeff", "inertia", "hover_rpm")

    def __init__(self, d, r, L, m, *, motor_fraction=np.nan, inertia_scale=1.0):
        n = max(np.size(d), np.size(r), np.size(L), np.size(m))
        self.d = _as_param_array("d", d, n)
        self.r = _as_param_array("r", r, n)
        self.L = _as_param_array("L", L, n)
        self.m = _as_param_array("m", m, n)
        shapes = {k: getattr(self, k).shape[0] for k in ("d", "r", "L", "m")}
        if len(set(shapes.values())) != 1:
            raise ValueError(f"vehicle parameters must all have the same length, got {shapes}")
        validate_parameters(self.d, self.r, self.L, self.m)
        fraction = np.broadcast_to(np.asarray(motor_fraction, dtype=np.float64), (n,))
        scale = np.broadcast_to(np.asarray(inertia_scale, dtype=np.float64), (n,))
        _check_extras(fraction, scale)
        self.motor_mass = fraction * self.m  # NaN: the paper's model
        self.inertia_scale = scale.copy()
        self.thrust_coeff = np.empty(n)
        self.inertia = np.empty((n, 3))
        self.hover_rpm = np.empty(n)
        self._derive(slice(None))

    def __len__(self) -> int:
        return self.d.shape[0]

    def __repr__(self) -> str:
        if len(self) == 1:
            return f"Vehicles(d={self.d[0]:.4g}, r={self.r[0]:.4g}, L={self.L[0]:.4g}, m={self.m[0]:.4g})"
        return f"Vehicles(N={len(self)})"

    @property
    def agile(self) -> np.ndarray:
        """``(N,)`` bool: the vehicle uses the agile inertia model (SPEC 10)."""
        return ~np.isnan(self.motor_mass)

    @property
    def motor_fraction(self) -> np.ndarray:
        """``(N,)`` motors' share of the current mass (NaN for the paper's model)."""
        return self.motor_mass / self.m

    def _derive(self, index) -> None:
        self.thrust_coeff[index] = thrust_coefficient(self.d[index])
        m, r, L = self.m[index], self.r[index], self.L[index]
        paper = inertia_diagonal(m, r, L)
        motor_mass = np.atleast_1d(self.motor_mass[index])
        agile = ~np.isnan(motor_mass)
        if agile.any():
            paper = np.atleast_2d(paper)
            a = agile_inertia_diagonal(np.atleast_1d(m)[agile], motor_mass[agile], np.atleast_1d(r)[agile], np.atleast_1d(L)[agile])
            paper[agile] = a
            paper = paper.reshape(self.inertia[index].shape)
        self.inertia[index] = paper * np.asarray(self.inertia_scale[index])[..., None]
        self.hover_rpm[index] = np.sqrt(self.m[index] * GRAVITY / (4.0 * self.thrust_coeff[index]))

    def update(self, index, *, d=None, r=None, L=None, m=None, motor_fraction=None, inertia_scale=None,
               check_hover: bool = True) -> None:
        """Change some parameters of the vehicles at ``index`` (int, slice, mask or index array)
        in place and recompute their derived quantities. Validated like the constructor; on a bad
        value nothing changes. ``motor_fraction`` (NaN: the paper's model) is a share of the new
        mass; without it an agile vehicle's motors keep their weight (a payload joins the hub).
        ``check_hover=False`` allows a vehicle too heavy to hover (an overloaded payload
        pick-up, which the robustness suite counts as infeasible)."""
        new = {}
        for name, value in (("d", d), ("r", r), ("L", L), ("m", m)):
            current = getattr(self, name)[index]
            new[name] = np.broadcast_to(np.asarray(value, dtype=np.float64), np.shape(current)) if value is not None else current
        numbers = np.arange(len(self))[index]
        validate_parameters(*(np.atleast_1d(new[k]) for k in ("d", "r", "L", "m")), numbers=numbers, check_hover=check_hover)
        shape = np.shape(self.m[index])
        fraction = None if motor_fraction is None else np.broadcast_to(np.asarray(motor_fraction, dtype=np.float64), shape)
        scale = None if inertia_scale is None else np.broadcast_to(np.asarray(inertia_scale, dtype=np.float64), shape)
        if fraction is not None or scale is not None:
            _check_extras(np.atleast_1d(fraction if fraction is not None else np.full(shape, np.nan)),
                          np.atleast_1d(scale if scale is not None else np.ones(shape)), numbers=numbers)
        for name in ("d", "r", "L", "m"):
            getattr(self, name)[index] = new[name]
        if fraction is not None:
            self.motor_mass[index] = fraction * new["m"]
        if scale is not None:
            self.inertia_scale[index] = scale
        self._derive(index)

    def take(self, index) -> "Vehicles":
        """A new, independent batch of the vehicles at ``index``."""
        idx = np.atleast_1d(np.arange(len(self))[index])
        return Vehicles(self.d[idx], self.r[idx], self.L[idx], self.m[idx], motor_fraction=self.motor_fraction[idx],
                        inertia_scale=self.inertia_scale[idx])

    def copy(self) -> "Vehicles":
        return self.take(slice(None))

    def as_dict(self, i: int) -> dict[str, float]:
        """Parameters of vehicle ``i`` as plain floats (for logs and ``reset`` options); an agile
        vehicle adds its motor mass fraction ``f``."""
        out = {"d": float(self.d[i]), "r": float(self.r[i]), "L": float(self.L[i]), "m": float(self.m[i])}
        if self.motor_mass[i] == self.motor_mass[i]:  # not NaN: an agile vehicle
            out["f"] = float(self.motor_fraction[i])
        return out

    def torque_to_inertia(self) -> np.ndarray:
        """``L T_max / Ixx`` (rad/s^2) at the paper's motor limit: how agile each vehicle is (SPEC 10)."""
        return self.L * self.thrust_coeff * MAX_RPM**2 / self.inertia[:, 0]

    @staticmethod
    def concatenate(batches: list["Vehicles"]) -> "Vehicles":
        cat = {k: np.concatenate([getattr(b, k) for b in batches]) for k in ("d", "r", "L", "m", "motor_fraction", "inertia_scale")}
        return Vehicles(cat["d"], cat["r"], cat["L"], cat["m"], motor_fraction=cat["motor_fraction"], inertia_scale=cat["inertia_scale"])


@dataclass(frozen=True)
class LinearBounds:
    """Bounds of one parameter that may depend linearly on the propeller diameter d:
    ``[lo_slope * d + lo_offset, hi_slope * d + hi_offset]``."""

    lo_slope: float
    lo_offset: float
    hi_slope: float
    hi_offset: float

    @classmethod
    def constant(cls, lo: float, hi: float | None = None) -> "LinearBounds":
        return cls(0.0, lo, 0.0, lo if hi is None else hi)

    def low(self, d):
        return self.lo_slope * np.asarray(d) + self.lo_offset

    def high(self, d):
        return self.hi_slope * np.asarray(d) + self.hi_offset


@dataclass(frozen=True)
class ParameterDistribution:
    """A set of vehicles of SPEC.md section 2: d uniform in ``d_range``, then r, L and m uniform
    within bounds that may depend on d."""

    name: str
    d_range: tuple[float, float]
    r: LinearBounds
    L: LinearBounds
    m: LinearBounds
    source: str
    motor_fraction: tuple[float, float] | None = None
    """Agile sets (SPEC 10): the motors' share ``f`` of the mass, uniform in this range; None for
    the paper's inertia model."""
    control_hz: float | None = None
    """Control rate of experiments on this set (agile: 100 Hz [SPEC 10]); None: the task's own."""
    description: str = ""

    @property
    def draws(self) -> int:
        """Uniform fractions one vehicle takes: d, r, L, m, and f for an agile set."""
        return 4 if self.motor_fraction is None else 5

    @property
    def agile(self) -> bool:
        return self.motor_fraction is not None

    def sample(self, n: int, rng: np.random.Generator) -> Vehicles:
        """``n`` vehicles drawn from this set: d first, then r, L and m within their bounds at
        that d (one draw of four uniform fractions per vehicle, five for an agile set)."""
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"number of vehicles n = {n!r} must be an integer >= 1")
        return self.from_fractions(rng.uniform(0.0, 1.0, (n, self.draws)))

    def from_fractions(self, fractions: np.ndarray, **overrides) -> Vehicles:
        """Vehicles at the given positions ``fractions`` ``(N, draws)`` in [0, 1] of the (d, r,
        L, m[, f]) ranges, d first. A parameter given in ``overrides`` (``d``, ``r``, ``L``,
        ``m`` or ``f``) replaces the drawn one, and the bounds of the later parameters follow an
        overridden d."""
        p = self.parameters_from_fractions(fractions, **overrides)
        return Vehicles(p["d"], p["r"], p["L"], p["m"], motor_fraction=p["motor_fraction"])

    def parameters_from_fractions(self, fractions: np.ndarray, **overrides) -> dict[str, np.ndarray]:
        """As :meth:`from_fractions`, but the unvalidated ``d, r, L, m, motor_fraction`` arrays
        (for :meth:`Vehicles.update`, which validates them); ``motor_fraction`` is NaN outside the
        agile sets."""
        u = np.atleast_2d(fractions)
        allowed = ("d", "r", "L", "m", "f") if self.agile else ("d", "r", "L", "m")
        unknown = set(overrides) - set(allowed)
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)} for the {self.name!r} set; allowed: {', '.join(allowed)}")
        if u.ndim != 2 or u.shape[1] < self.draws:
            raise ValueError(f"fractions must have shape (N, {self.draws}) for the {self.name!r} set, got {u.shape}")

        def pick(name, lo, hi, column):
            value = overrides.get(name)
            if value is None:
                return lo + (hi - lo) * u[:, column]
            return np.broadcast_to(np.asarray(value, dtype=np.float64), (u.shape[0],))

        d = pick("d", self.d_range[0], self.d_range[1], 0)
        r = pick("r", self.r.low(d), self.r.high(d), 1)
        L = pick("L", self.L.low(d), self.L.high(d), 2)
        m = pick("m", self.m.low(d), self.m.high(d), 3)
        f = pick("f", *self.motor_fraction, 4) if self.agile else np.full(u.shape[0], np.nan)
        return {"d": d, "r": r, "L": L, "m": m, "motor_fraction": f}

    def contains(self, d, m) -> np.ndarray:
        """Whether (d, m) lies within this set's bounds (for success maps)."""
        d = np.asarray(d)
        m = np.asarray(m)
        inside_d = (d >= self.d_range[0]) & (d <= self.d_range[1])
        return inside_d & (m >= self.m.low(d)) & (m <= self.m.high(d))


DISTRIBUTIONS: dict[str, ParameterDistribution] = {
    dist.name: dist
    for dist in (
        ParameterDistribution(
            "training",
            (6.0, 12.0),
            r=LinearBounds.constant(0.05, 0.15),
            L=LinearBounds(0.0167, 0.05, 0.0334, 0.05),
            m=LinearBounds(0.1, -0.3, 0.265, -0.9),
            source="paper Table 4",
        ),
        ParameterDistribution(
            "fixed",
            (10.0, 10.0),
            r=LinearBounds.constant(0.10),
            L=LinearBounds.constant(0.30),
            m=LinearBounds.constant(1.2),
            source="paper Table 4",
        ),
        ParameterDistribution(
            "waypoint-experiment",
            (6.0, 12.0),
            r=LinearBounds.constant(0.10),  # [chosen] the paper does not vary the hub in experiments
            L=LinearBounds(0.025, 0.05, 0.025, 0.05),
            m=LinearBounds(0.1, -0.3, 0.265, -0.9),
            source="paper Table 6",
        ),
        ParameterDistribution(
            "payload-experiment",
            (6.0, 12.0),
            r=LinearBounds.constant(0.10),  # [chosen]
            L=LinearBounds(0.025, 0.05, 0.025, 0.05),
            m=LinearBounds(0.1, -0.3, 0.2, -0.66),
            source="paper Table 6",
        ),
    )
}

AGILE_MOTOR_FRACTION = (0.1, 0.3)
"""Motors' share of an agile vehicle's mass, ``f ~ U[0.1, 0.3]`` [chosen, SPEC 10]."""

AGILE_CONTROL_HZ = 100.0
"""Control rate of experiments on the agile sets [SPEC 10]."""

for _base, _agile in (("training", "agile"), ("waypoint-experiment", "agile-waypoint"), ("payload-experiment", "agile-payload")):
    _b = DISTRIBUTIONS[_base]
    DISTRIBUTIONS[_agile] = ParameterDistribution(
        _agile, _b.d_range, _b.r, _b.L, _b.m, source=f"SPEC 10 (d, r, L, m as {_base})",
        motor_fraction=AGILE_MOTOR_FRACTION, control_hz=AGILE_CONTROL_HZ,
        description=f"the {_base} set with separate hub and motor masses (agile inertia)",
    )
del _base, _agile, _b


def get_distribution(name: str) -> ParameterDistribution:
    try:
        return DISTRIBUTIONS[name]
    except KeyError:
        raise ValueError(f"vehicle set {name!r} is unknown; choose one of {sorted(DISTRIBUTIONS)}") from None


def sample_vehicles(name: str, n: int, rng: np.random.Generator) -> Vehicles:
    """``n`` vehicles from the named set of SPEC.md section 2 ("training", "fixed",
    "waypoint-experiment", "payload-experiment") or 10 ("agile", "agile-waypoint", "agile-payload")."""
    return get_distribution(name).sample(n, rng)


def fixed_vehicle() -> Vehicles:
    """The paper's fixed vehicle: d = 10 in, r = 0.10 m, L = 0.30 m, m = 1.2 kg [paper Table 4]."""
    return Vehicles(10.0, 0.10, 0.30, 1.2)
