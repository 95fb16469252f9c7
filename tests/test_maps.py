"""Success maps on hand-made tests: the window, the grid and the blank cells."""

import numpy as np
import pytest

from quadrl.eval.maps import GRID, success_map
from quadrl.sim.vehicle import get_distribution

WAYPOINT = get_distribution("waypoint-experiment")


def test_grid_spans_the_set_and_blanks_outside_its_bounds():
    smap = success_map([9.0], [1.0], [True], WAYPOINT)
    assert smap.rate.shape == (GRID, GRID)
    assert smap.d[0] == 6.0 and smap.d[-1] == 12.0
    assert smap.m[0] == pytest.approx(0.1 * 6 - 0.3) and smap.m[-1] == pytest.approx(0.265 * 12 - 0.9)
    # At d = 6 the set allows m in [0.3, 0.69]: the cell (d = 6, m = 2.28) is blank even with tests.
    assert np.isnan(smap.rate[-1, 0])


def test_window_counts_and_rates():
    # Three tests around (9 in, 1.0 kg): two successes, one failure; one far test at (11.5, 2.0).
    d = [9.0, 9.3, 8.8, 11.5]
    m = [1.0, 1.1, 0.95, 2.0]
    ok = [True, True, False, False]
    smap = success_map(d, m, ok, WAYPOINT)
    i_m = np.argmin(np.abs(smap.m - 1.0))
    i_d = np.argmin(np.abs(smap.d - 9.0))
    assert smap.count[i_m, i_d] == 3
    assert smap.rate[i_m, i_d] == pytest.approx(2 / 3)
    # A cell whose window holds only the far failure.
    j_m = np.argmin(np.abs(smap.m - 2.0))
    j_d = np.argmin(np.abs(smap.d - 11.5))
    assert smap.count[j_m, j_d] == 1 and smap.rate[j_m, j_d] == 0.0
    # 1 in x 0.417 kg window: a cell 0.6 in away in d sees none of the three near tests.
    k_d = np.argmin(np.abs(smap.d - 9.9))
    assert smap.count[i_m, k_d] == 0 and np.isnan(smap.rate[i_m, k_d])


def test_bad_shapes():
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        success_map([9.0, 10.0], [1.0], [True], WAYPOINT)
