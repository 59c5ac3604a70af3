"""Actions that can fail: validated success by band, expected costs, and what they do to the action tables."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.actions import ActionTable, combined_table, with_success
from planning.reliability import SuccessRates, expected_costs, sequence_success
from planning.risk import FixMargins
from vispos.studies.campaign.accuracy import detection_by_band
from vispos.studies.campaign.record import from_json as typed

OVERHEAD = {
    "by": "off_axis_deg",
    "bands": [
        {"band": [0.0, 30.0], "trials": 98, "detected": 98},
        {"band": [30.0, 60.0], "trials": 98, "detected": 88},
    ],
}
LANDMARK = {"by": "distance_m", "bands": [{"band": [1.0, 3.0], "trials": 8, "detected": 2}]}


def table(kind, aid, detail, cost=2.0):
    n = len(detail)
    return ActionTable(
        kind,
        aid,
        np.ones(n, dtype=bool),
        np.broadcast_to(np.eye(3) * 1e-4, (n, 3, 3)).copy(),
        np.full(n, cost),
        None if kind == "overhead" else np.zeros(n),
        np.asarray(detail, dtype=float),
    )


def test_band_probabilities_are_laplace_posterior_means_and_the_service_answer_scales_overhead_only():
    rates = SuccessRates({"overhead": OVERHEAD, "landmark": LANDMARK}, answer=0.5)
    p = rates.probability("overhead", [5.0, 29.9, 30.0, 59.0, 80.0, -1.0])
    inner, outer = 99 / 100, 89 / 100
    np.testing.assert_allclose(p, 0.5 * np.array([inner, inner, outer, outer, outer, inner]))
    np.testing.assert_allclose(rates.probability("landmark", [0.5, 2.0, 9.0]), 3 / 10)
    assert rates.with_answer(1.0).probability("overhead", [10.0])[0] == pytest.approx(inner)
    assert SuccessRates().probability("landmark", [2.0])[0] == 1.0  # no table: never fails
    assert [b["p"] for b in rates.band_probabilities("overhead")] == pytest.approx([inner, outer])


@pytest.mark.parametrize(
    ("tables", "answer", "key"),
    [
        ({"overhead": {**OVERHEAD, "by": "distance_m"}}, 1.0, "success.overhead.by"),
        ({"overhead": {"by": "off_axis_deg", "bands": []}}, 1.0, "success.overhead.bands"),
        ({"landmark": {"by": "distance_m", "bands": [{"band": [1, 2], "trials": 3, "detected": 4}]}}, 1.0, "[0]"),
        (
            {"landmark": {"by": "distance_m", "bands": [LANDMARK["bands"][0], {**LANDMARK["bands"][0]}]}},
            1.0,
            "overlap",
        ),
        ({}, 0.0, "answer probability"),
        ({}, math.nan, "answer probability"),
    ],
)
def test_bad_success_tables_name_what_is_wrong(tables, answer, key):
    with pytest.raises(ValueError, match=key.replace("[", r"\[").replace("]", r"\]")):
        SuccessRates(tables, answer)
    with pytest.raises(ValueError, match="unknown sensor"):
        SuccessRates.from_dict({"lidar": OVERHEAD})


def test_expected_cost_of_retrying_until_success():
    np.testing.assert_allclose(expected_costs([2.0, 3.0], [0.5, 1.0]), [4.0, 3.0])
    with pytest.raises(ValueError):
        expected_costs([1.0], [0.0])
    assert sequence_success([0.5, 0.8]) == pytest.approx(0.4)
    # the geometric number of attempts: the mean of simulated retries is t / p
    rng = np.random.default_rng(5)
    attempts = rng.geometric(0.3, 200_000)
    assert 2.0 * attempts.mean() == pytest.approx(2.0 / 0.3, rel=0.01)


def test_tables_with_success_and_their_combinations():
    rates = SuccessRates({"overhead": OVERHEAD, "landmark": LANDMARK})
    oh = with_success(table("overhead", "cam", [10.0, 45.0]), rates)
    lm = with_success(table("landmark", 3, [2.0, 2.0], cost=1.0), rates)
    np.testing.assert_allclose(oh.success, [0.99, 0.89])
    np.testing.assert_allclose(oh.retry_s, 2.0 * (1 / oh.success - 1))
    both = combined_table(oh, lm)
    np.testing.assert_allclose(both.success, oh.success * 0.3)
    np.testing.assert_allclose(both.retry_s, oh.retry_s + lm.retry_s)  # each part retried on its own
    typ, aid, _, cost, _, p, retry = both.action(1)
    assert (typ, aid, cost) == ("overhead+landmark", ("cam", 3), 3.0)
    assert p == pytest.approx(0.89 * 0.3) and retry == pytest.approx(2.0 * (1 / 0.89 - 1) + 1.0 * (1 / 0.3 - 1))
    with pytest.raises(ValueError, match="single aid"):
        with_success(both, rates)


def test_campaign_detection_by_band_counts_every_trial_once():
    manifest = {"sensor": "landmark", "poses": [{"pose": 0, "distance_m": 1.5}, {"pose": 1, "distance_m": 3.5}]}
    records = [{"pose": 0, "detected": True}] * 3 + [{"pose": 0, "detected": False}] + [{"pose": 1, "detected": True}]
    out = detection_by_band(typed(records), manifest)
    assert out["by"] == "distance_m"
    bands = {tuple(b["band"]): (b["trials"], b["detected"]) for b in out["bands"]}
    assert bands == {(1.0, 2.0): (4, 3), (2.0, 3.0): (0, 0), (3.0, 4.0): (1, 1), (4.0, 5.0): (0, 0)}
    SuccessRates({"landmark": out})  # a valid success table (the goal band 1.2-3 m, overlapping, left out)


def test_fix_margins_files_carry_the_success_tables():
    base = {"format": "vispos-fix-margins", "version": 1, "tables": {"overhead": {"levels": [0.5], "quantiles": [1.0]}}}
    old = FixMargins.from_dict(base)
    assert old.success.tables == {} and "success" not in old.to_dict()
    new = FixMargins.from_dict({**base, "success": {"overhead": OVERHEAD}})
    assert FixMargins.from_dict(new.to_dict()).success.tables == {"overhead": OVERHEAD}
    with pytest.raises(ValueError, match=r"fix margins: success\.overhead\.by"):
        FixMargins.from_dict({**base, "success": {"overhead": {**OVERHEAD, "by": "x"}}})
