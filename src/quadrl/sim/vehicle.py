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


def inertia_diagonal(mass_kg: np.ndarray, hub_radius_m: np.ndarray, arm_m: np.ndarray) -> np.ndarray:
    """Diagonal inertia ``(Ixx, Iyy, Izz)`` (kg m^2), shape ``(N, 3)``.

    [chosen, SPEC 1] Beard's sphere plus four point masses with the total mass in each term:
    ``Ixx = Iyy = 2 m r^2 / 5 + 2 m L^2``, ``Izz = 2 m r^2 / 5 + 4 m L^2``.
    """
    sphere = 0.4 * mass_kg * hub_radius_m**2
    arms = mass_kg * arm_m**2
    return np.stack([sphere + 2.0 * arms, sphere + 2.0 * arms, sphere + 4.0 * arms], axis=-1)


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


def validate_parameters(d: np.ndarray, r: np.ndarray, L: np.ndarray, m: np.ndarray, numbers=None) -> None:
    """Raise ``ValueError`` naming the field, the value and the allowed range for a vehicle the
    model cannot fly: a non-finite or non-positive parameter, or one too heavy to hover at
    :data:`MAX_RPM` (all four rotors together must lift more than ``m g``). ``numbers`` are the
    vehicles' indices in their batch, for the message (default ``0 .. N-1``)."""
    label = (lambda i: i) if numbers is None else (lambda i: int(np.atleast_1d(numbers)[i]))
    for name, arr in (("d", d), ("r", r), ("L", L), ("m", m)):
        bad = ~np.isfinite(arr) | (arr <= 0.0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"vehicle {label(i)}: {_FIELD_DOC[name]} = {float(arr[i])!r} is outside the allowed range: "
                f"it must be finite and > 0"
            )
    max_mass = 4.0 * thrust_coefficient(d) * MAX_RPM**2 / GRAVITY
    bad = m >= max_mass
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"vehicle {label(i)}: mass m = {float(m[i])!r} kg is outside the allowed range: with d = {float(d[i]):.4g} in "
            f"the four rotors lift at most {max_mass[i]:.4g} kg at the {MAX_RPM:.0f} RPM motor limit, "
            f"so m must be in (0, {max_mass[i]:.4g}) kg"
        )


class Vehicles:
    """A batch of ``N`` vehicles: parameters ``d, r, L, m`` (shape ``(N,)``) and derived
    ``thrust_coeff`` (N/RPM^2), ``inertia`` (``(N, 3)``, kg m^2) and ``hover_rpm``.

    The arrays are owned by this object and updated in place by :meth:`update`, so a simulator
    holding it sees mid-flight changes (payload pick-up) at the next step.
    """

    __slots__ = ("d", "r", "L", "m", "thrust_coeff", "inertia", "hover_rpm")

    def __init__(self, d, r, L, m):
        n = max(np.size(d), np.size(r), np.size(L), np.size(m))
        self.d = _as_param_array("d", d, n)
        self.r = _as_param_array("r", r, n)
        self.L = _as_param_array("L", L, n)
        self.m = _as_param_array("m", m, n)
        shapes = {k: getattr(self, k).shape[0] for k in ("d", "r", "L", "m")}
        if len(set(shapes.values())) != 1:
            raise ValueError(f"vehicle parameters must all have the same length, got {shapes}")
        validate_parameters(self.d, self.r, self.L, self.m)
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

    def _derive(self, index) -> None:
        self.thrust_coeff[index] = thrust_coefficient(self.d[index])
        self.inertia[index] = inertia_diagonal(self.m[index], self.r[index], self.L[index])
        self.hover_rpm[index] = np.sqrt(self.m[index] * GRAVITY / (4.0 * self.thrust_coeff[index]))

    def update(self, index, *, d=None, r=None, L=None, m=None) -> None:
        """Change some parameters of the vehicles at ``index`` (int, slice, mask or index array)
        in place and recompute their derived quantities. Validated like the constructor; on a bad
        value nothing changes."""
        new = {}
        for name, value in (("d", d), ("r", r), ("L", L), ("m", m)):
            current = getattr(self, name)[index]
            new[name] = np.broadcast_to(np.asarray(value, dtype=np.float64), np.shape(current)) if value is not None else current
        validate_parameters(*(np.atleast_1d(new[k]) for k in ("d", "r", "L", "m")), numbers=np.arange(len(self))[index])
        for name in ("d", "r", "L", "m"):
            getattr(self, name)[index] = new[name]
        self._derive(index)

    def take(self, index) -> "Vehicles":
        """A new, independent batch of the vehicles at ``index``."""
        idx = np.atleast_1d(np.arange(len(self))[index])
        return Vehicles(self.d[idx], self.r[idx], self.L[idx], self.m[idx])

    def copy(self) -> "Vehicles":
        return self.take(slice(None))

    def as_dict(self, i: int) -> dict[str, float]:
        """Parameters of vehicle ``i`` as plain floats (for logs and ``reset`` options)."""
        return {"d": float(self.d[i]), "r": float(self.r[i]), "L": float(self.L[i]), "m": float(self.m[i])}

    @staticmethod
    def concatenate(batches: list["Vehicles"]) -> "Vehicles":
        return Vehicles(*(np.concatenate([getattr(b, k) for b in batches]) for k in ("d", "r", "L", "m")))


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

    def sample(self, n: int, rng: np.random.Generator) -> Vehicles:
        """``n`` vehicles drawn from this set: d first, then r, L and m within their bounds at
        that d (one draw of four uniform fractions per vehicle)."""
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"number of vehicles n = {n!r} must be an integer >= 1")
        return self.from_fractions(rng.uniform(0.0, 1.0, (n, 4)))

    def from_fractions(self, fractions: np.ndarray, **overrides) -> Vehicles:
        """Vehicles at the given positions ``fractions`` ``(N, 4)`` in [0, 1] of the (d, r, L, m)
        ranges, d first. A parameter given in ``overrides`` (``d``, ``r``, ``L`` or ``m``) replaces
        the drawn one, and the bounds of the later parameters follow an overridden d."""
        return Vehicles(*self.parameters_from_fractions(fractions, **overrides))

    def parameters_from_fractions(self, fractions: np.ndarray, **overrides) -> tuple[np.ndarray, ...]:
        """As :meth:`from_fractions`, but the unvalidated ``(d, r, L, m)`` arrays (for
        :meth:`Vehicles.update`, which validates them)."""
        u = np.atleast_2d(fractions)
        unknown = set(overrides) - {"d", "r", "L", "m"}
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)}; allowed: d, r, L, m")

        def pick(name, lo, hi, column):
            value = overrides.get(name)
            if value is None:
                return lo + (hi - lo) * u[:, column]
            return np.broadcast_to(np.asarray(value, dtype=np.float64), (u.shape[0],))

        d = pick("d", self.d_range[0], self.d_range[1], 0)
        r = pick("r", self.r.low(d), self.r.high(d), 1)
        L = pick("L", self.L.low(d), self.L.high(d), 2)
        m = pick("m", self.m.low(d), self.m.high(d), 3)
        return d, r, L, m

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


def get_distribution(name: str) -> ParameterDistribution:
    try:
        return DISTRIBUTIONS[name]
    except KeyError:
        raise ValueError(f"vehicle set {name!r} is unknown; choose one of {sorted(DISTRIBUTIONS)}") from None


def sample_vehicles(name: str, n: int, rng: np.random.Generator) -> Vehicles:
    """``n`` vehicles from the named set of SPEC.md section 2 ("training", "fixed",
    "waypoint-experiment", "payload-experiment")."""
    return get_distribution(name).sample(n, rng)


def fixed_vehicle() -> Vehicles:
    """The paper's fixed vehicle: d = 10 in, r = 0.10 m, L = 0.30 m, m = 1.2 kg [paper Table 4]."""
    return Vehicles(10.0, 0.10, 0.30, 1.2)
