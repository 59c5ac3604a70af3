"""How a campaign's installations drew their build errors, against the tolerances they were drawn from.

A campaign's systematic and total levels test the predicted ``C_sys`` on K drawn installations: one draw of each
build error per installation, so with K = 10 the test also depends on how typical the draw was. For each
tolerance (``[tolerances]`` key, e.g. ``cameras.tilt_deg``) the installations' errors over their tolerances are
pooled: their RMS (the truncated normals' own is sqrt(0.973) = 0.987) and a two-sided chi-square probability
of their sum of squares (divided by the truncation's variance factor; n degrees of freedom, the normal
approximation of the truncated draws). A small probability says the campaign drew that error larger (or smaller)
than its tolerance makes typical, and its systematic level is judged on an unusual sample.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy import stats

from sim.scenario.installation import draw_installation, standardised_draws
from sim.scenario.model import Scenario

__all__ = ["installation_draws"]


def installation_draws(
    scenario: Scenario, seed: int, indices: Iterable[int | None], tables: Sequence[str]
) -> dict[str, Any]:
    """Per tolerance of the ``[tolerances]`` ``tables`` that act on the campaign's sensor (e.g. ``cameras``,
    ``lens``, ``leds`` for the overhead cameras), the pooled draws of installations ``indices`` of ``seed``
    (module docstring): ``{name: {"n", "rms_over_tolerance", "expected_rms", "p_two_sided"}}``; empty for the
    nominal world (None)."""
    vf = scenario.tolerances.variance_factor
    pooled: dict[str, list[float]] = {}
    for k in indices:
        if k is None:
            continue
        for name, z in standardised_draws(draw_installation(scenario, seed, int(k))).items():
            if name.split(".")[0] in tables:
                pooled.setdefault(name, []).extend(z.tolist())
    out: dict[str, Any] = {}
    for name, values in sorted(pooled.items()):
        z = np.asarray(values)
        cdf = float(stats.chi2.cdf(float(np.sum(z * z)) / vf, z.size))
        out[name] = {
            "n": int(z.size),
            "rms_over_tolerance": float(np.sqrt(np.mean(z * z))),
            "expected_rms": math.sqrt(vf),
            "p_two_sided": 2.0 * min(cdf, 1.0 - cdf),
        }
    return out
