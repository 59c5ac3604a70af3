"""The edge offsets a sheet fit's residuals show beyond the model's, and the modes such offsets can swap
(:mod:`vision.landmark.offsets_seen`), on residuals drawn from their own model."""

from __future__ import annotations

import numpy as np
import pytest

from vision.landmark.offsets_seen import FIT_PARAMETERS, confused_modes, seen_edge_offset

N_PER_EDGE = np.array([14, 18, 14, 18, 12, 16, 12, 16])
NOISE = np.array([0.03, 0.03, 0.03, 0.03, 0.02, 0.02, 0.02, 0.02])
LABELS = np.repeat(np.arange(8), N_PER_EDGE)


def _residuals(rng: np.random.Generator, tau: float) -> np.ndarray:
    """Point residuals with the points' noise and one offset of standard deviation ``tau`` per edge, less the part
    a four-parameter fit absorbs (projected out: the residuals of a linear least-squares fit)."""
    r = rng.standard_normal(LABELS.size) * NOISE[LABELS] + (rng.standard_normal(8) * tau)[LABELS]
    design = np.stack([np.ones(LABELS.size), LABELS % 4 == 0, LABELS % 4 == 1, LABELS >= 4], axis=1).astype(float)
    beta = np.linalg.lstsq(design / NOISE[LABELS, None], r / NOISE[LABELS], rcond=None)[0]
    return r - design @ beta


def test_residuals_the_model_explains_show_no_offset_at_the_evidence_level() -> None:
    rng = np.random.default_rng(3)
    seen = [seen_edge_offset(_residuals(rng, 0.0), LABELS, NOISE, np.zeros(8)) for _ in range(1000)]
    assert np.mean(np.asarray(seen) > 0) < 0.025  # 1 % expected at OFFSET_EVIDENCE 0.99


def test_declared_offsets_of_the_residuals_size_show_none() -> None:
    rng = np.random.default_rng(4)
    seen = [seen_edge_offset(_residuals(rng, 0.05), LABELS, NOISE, np.full(8, 0.05)) for _ in range(500)]
    assert np.mean(np.asarray(seen) > 0) < 0.03


@pytest.mark.parametrize("tau", [0.05, 0.1])
def test_offsets_beyond_the_model_are_seen_at_their_size(tau: float) -> None:
    rng = np.random.default_rng(5)
    seen = np.array([seen_edge_offset(_residuals(rng, tau), LABELS, NOISE, np.zeros(8)) for _ in range(500)])
    assert np.mean(seen > 0) > 0.7
    assert 0.6 * tau < np.median(seen[seen > 0]) < 1.6 * tau


def test_too_few_edges_show_nothing() -> None:
    used = LABELS < FIT_PARAMETERS
    r = np.where(used, 1.0, 0.0)[used]
    assert seen_edge_offset(r, LABELS[used], NOISE, np.zeros(8)) == 0.0


def test_modes_within_what_the_offsets_can_move_their_cost_difference_are_confused() -> None:
    """Two modes whose point residuals differ by ``dr`` on edge 0 only: an offset of sd ``s`` on that edge moves their
    cost difference by 2 s g with ``g = n dr / sigma^2``; within two of its standard deviations, the order is open."""
    dr, s = 0.01, 0.02
    diff = np.where(LABELS == 0, dr, 0.0)
    modes = {0: np.zeros(3), 1: np.ones(3)}

    def resid(pose: np.ndarray) -> np.ndarray:
        return diff * pose[0]

    bound = 4.0 * s * N_PER_EDGE[0] * dr / NOISE[0] ** 2
    offsets = np.full(8, s)
    assert confused_modes([(modes[0], 10.0), (modes[1], 10.0 + 0.9 * bound)], offsets, LABELS, NOISE, resid) == [0, 1]
    assert confused_modes([(modes[0], 10.0), (modes[1], 10.0 + 1.1 * bound)], offsets, LABELS, NOISE, resid) == [0]
    assert confused_modes([(modes[1], 10.0 + 1.1 * bound), (modes[0], 10.0)], offsets, LABELS, NOISE, resid) == [1]
    reach = float(np.sum(N_PER_EDGE * s * s / NOISE**2))  # each cost's own increase: 84 against the bound's 12
    beyond = [(modes[0], 10.0), (modes[1], 10.0 + bound + 0.9 * reach)]
    assert confused_modes(beyond, offsets, LABELS, NOISE, resid, whole_cost=True) == [0, 1]
    assert confused_modes(beyond, offsets, LABELS, NOISE, resid) == [0]
