"""How far the sampling-phase error of a whole edge that keeps one sub-pixel phase can exceed the calibration's,
for a camera whose imaging chain is not the renderer's.

The edge detector locates an edge by the centroid of grey-level differences sampled between pixel centres, so
where an edge falls between pixels moves it by a periodic function of that sub-pixel phase. An edge that keeps
one phase along its length (an upright edge seen without roll; every edge of a sheet seen near its normal, the
edge phases' mean ``z`` of ``exp(2 pi i phi)`` with modulus near 1, :func:`vision.landmark.detect.edge_phases`)
carries that error whole: an offset constant along the edge, systematic at a pose (the sheet estimator's
``C_sys`` of the edge offsets, :mod:`uncertainty.sheet_errors`; ``docs/error-model.md``, "The sampling phase of
a camera unlike the calibration's"). An edge that crosses the pixel grid averages it out (``|z|`` near 0).

``vispos calibrate onboard`` measures the phase error on the renderer's frames (:class:`uncertainty.
sheet_errors.EdgeResponse`), whose optical blur is applied to the image after its pixels are integrated
(``sim.sensor``, step 4). A camera whose lens blurs the scene before its pixels integrate it -- every lens --
samples another edge profile, and the same detector's phase error is larger there. Measured on frames made that
way by OpenCV alone (the maker of ``tests/test_landmark_outside.py``: the lab camera's intrinsics, blur sigma 0.5
px, 8 x 8 supersampled; 471 frames of landmarks 3 and 17 at 1-5 m, up to 60 deg off the normal, a wall at 0.855
of the paper's white, draw seed 1001): per side and class of band width, the whole-edge offsets (about the true
edge) of the edges that keep their phase (``|z| > 0.8``) regressed on the first two harmonics of their phase;
the harmonics' standard deviation was 0.054 / 0.039 / 0.020 / 0.016 / 0.019 px (inner edges) and 0.036 / 0.032 /
0.026 / 0.024 / 0.024 px (outer edges) at bands 2, 2.5, 3, 3.6 and 4.4 px wide, against the calibration's phase
terms 0.037 / 0.017 / 0.009 / 0.006 / 0.006 and 0.020 / 0.014 / 0.010 / 0.008 / 0.007. On 150 views of that maker
near the normal (2-4 m, up to 8 deg off it) the first harmonic explained 58-80 % of the edges' offsets' variance
(amplitudes 0.029-0.036 px); 80 of the same views with the blur applied after the pixels (the renderer's order)
gave 0.004-0.009 px. The excess in quadrature is tabulated here (:data:`KNOTS_PX`, :data:`INNER_PX`,
:data:`OUTER_PX`); the detector cannot tell which chain made a frame, so it adds it to every edge's systematic
offset, scaled by the edge's ``|z|`` (the share of a phase error that survives the average along the edge).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

KNOTS_PX = (2.0, 2.5, 3.0, 3.6, 4.4, 5.8, 8.3)
"""Band widths in the image (pixels, :func:`vision.landmark.detect.band_widths_px`): the medians of the
measurement's classes (module docstring); linear in between, constant beyond the ends."""

INNER_PX = (0.040, 0.035, 0.018, 0.015, 0.018, 0.0, 0.004)
"""Standard deviation (pixels) of an inner edge's whole offset beyond the calibration's, for ``|z|`` = 1."""

OUTER_PX = (0.030, 0.029, 0.024, 0.023, 0.023, 0.015, 0.015)
"""Standard deviation (pixels) of an outer edge's whole offset beyond the calibration's, for ``|z|`` = 1."""


def coherent_phase_excess(band_px: ArrayLike, outer: ArrayLike, coherence: ArrayLike) -> NDArray[np.float64]:
    """Standard deviation (pixels) of each edge's sampling-phase offset beyond the calibration's (module
    docstring), for edges across a band ``band_px`` wide, outer edges where ``outer``, each keeping its phase
    to ``coherence`` (``|z|``, 0-1; NaN: an edge not found, 0)."""
    w = np.asarray(band_px, dtype=float)
    o = np.broadcast_to(np.asarray(outer, dtype=bool), w.shape)
    size = np.where(o, np.interp(w, KNOTS_PX, OUTER_PX), np.interp(w, KNOTS_PX, INNER_PX))
    return size * np.clip(np.nan_to_num(np.asarray(coherence, dtype=float)), 0.0, 1.0)
