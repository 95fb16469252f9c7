"""Success-rate maps over propeller diameter and mass [paper 5, SPEC 8].

On a 100 x 100 grid over the vehicle set's (d, m) box, each cell's value is the fraction of
successful tests inside a moving window of 1 in x 0.417 kg centred on it; cells outside the
set's bounds (m depends on d) or with no test under their window are blank (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadrl.sim.vehicle import ParameterDistribution

GRID = 100  # [paper 5] cells per axis
WINDOW_D_IN = 1.0  # [paper 5] window width in propeller diameter
WINDOW_M_KG = 0.417  # [paper 5] window height in mass


@dataclass(frozen=True)
class SuccessMap:
    d: np.ndarray  # (GRID,) cell centres (in)
    m: np.ndarray  # (GRID,) cell centres (kg)
    rate: np.ndarray  # (GRID over m, GRID over d) success fraction, NaN where blank
    count: np.ndarray  # tests under each cell's window


def success_map(d, m, success, distribution: ParameterDistribution, *, grid: int = GRID,
                window: tuple[float, float] = (WINDOW_D_IN, WINDOW_M_KG)) -> SuccessMap:
    """The map of the tests at ``(d, m)`` with outcomes ``success`` over ``distribution``'s box."""
    d = np.asarray(d, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    success = np.asarray(success, dtype=bool)
    if not (d.shape == m.shape == success.shape and d.ndim == 1):
        raise ValueError(f"d, m and success must be 1-D arrays of one length, got {d.shape}, {m.shape}, {success.shape}")
    d_lo, d_hi = distribution.d_range
    m_lo = float(min(distribution.m.low(d_lo), distribution.m.low(d_hi)))
    m_hi = float(max(distribution.m.high(d_lo), distribution.m.high(d_hi)))
    d_axis = np.linspace(d_lo, d_hi, grid)
    m_axis = np.linspace(m_lo, m_hi, grid)
    # Which tests lie under each cell's window: (grid_d, tests) and (grid_m, tests) masks.
    in_d = np.abs(d_axis[:, None] - d[None, :]) <= window[0] / 2
    in_m = np.abs(m_axis[:, None] - m[None, :]) <= window[1] / 2
    count = in_m.astype(np.int64) @ in_d.T.astype(np.int64)  # (grid_m, grid_d)
    hits = (in_m & success[None, :]).astype(np.int64) @ in_d.T.astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, hits / np.maximum(count, 1), np.nan)
    dd, mm = np.meshgrid(d_axis, m_axis)
    rate[~distribution.contains(dd, mm)] = np.nan
    return SuccessMap(d_axis, m_axis, rate, count)
