"""The sampling-phase bound of edges that keep one sub-pixel phase (vision.landmark.phase_bound)."""

from __future__ import annotations

import numpy as np

from vision.landmark.phase_bound import INNER_PX, KNOTS_PX, OUTER_PX, coherent_phase_excess


def test_an_edge_that_crosses_the_pixel_grid_gets_no_excess() -> None:
    assert np.all(coherent_phase_excess([2.0, 3.0, 8.0], [False, True, True], [0.0, 0.0, np.nan]) == 0.0)


def test_the_excess_scales_with_how_well_the_edge_keeps_its_phase() -> None:
    full = coherent_phase_excess(3.0, True, 1.0)
    assert np.isclose(coherent_phase_excess(3.0, True, 0.5), 0.5 * full)
    assert np.isclose(full, OUTER_PX[KNOTS_PX.index(3.0)])


def test_the_table_is_constant_beyond_its_ends_and_largest_at_the_narrowest_band() -> None:
    inner = coherent_phase_excess([1.0, KNOTS_PX[0], 20.0], False, 1.0)
    assert np.allclose(inner, [INNER_PX[0], INNER_PX[0], INNER_PX[-1]])
    assert INNER_PX[0] == max(INNER_PX) and OUTER_PX[0] == max(OUTER_PX)
