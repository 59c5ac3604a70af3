"""Zero-mean normal errors truncated at +-c standard deviations: how an installation's systematic errors are
drawn from a scenario's tolerances (``docs/tolerances.md``).

A tolerance ``sigma`` is the standard deviation of the normal the error is drawn from BEFORE truncation; the
draws themselves have the smaller variance ``sigma**2 * truncated_normal_variance(c)``
(:data:`TRUNCATED_NORMAL_VARIANCE` for the scenarios' c = 3), which a model of the systematic error should
use when it wants the exact spread of the installations it is tested on.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TRUNCATED_NORMAL_VARIANCE", "TRUNCATION_SIGMA", "truncated_normal", "truncated_normal_variance"]

TRUNCATION_SIGMA = 3.0
"""Where a scenario's tolerance draws are cut, in standard deviations."""


def truncated_normal_variance(c: float) -> float:
    """Variance of a unit normal truncated to [-c, c]: 1 - 2 c phi(c) / (2 Phi(c) - 1)."""
    if not c > 0.0:
        raise ValueError(f"truncation must be > 0 standard deviations, got {c!r}")
    phi = math.exp(-0.5 * c * c) / math.sqrt(2.0 * math.pi)
    return 1.0 - 2.0 * c * phi / math.erf(c / math.sqrt(2.0))  # 2 Phi(c) - 1 = erf(c / sqrt 2)


TRUNCATED_NORMAL_VARIANCE = truncated_normal_variance(TRUNCATION_SIGMA)
"""Variance of a unit normal truncated at +-3 sigma (0.97334), the variance factor of every tolerance draw."""


def truncated_normal(rng: np.random.Generator, size: int, c: float = TRUNCATION_SIGMA) -> np.ndarray:
    """``size`` unit-normal draws truncated to [-c, c], by the inverse CDF: exactly one uniform of ``rng``
    per draw, so the stream position after a draw does not depend on the values drawn."""
    if not c > 0.0:
        raise ValueError(f"truncation must be > 0 standard deviations, got {c!r}")
    from scipy.special import ndtri  # here, not at import: every vispos command loads this module (0.5 s)

    lo = 0.5 * math.erfc(c / math.sqrt(2.0))  # Phi(-c)
    return np.clip(ndtri(lo + rng.random(size) * (1.0 - 2.0 * lo)), -c, c)
