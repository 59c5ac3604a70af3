"""vispos.report.over_seeds: two strategies compared over the same seeds."""

import math

import numpy as np
import pytest

from vispos.report.over_seeds import SeedComparison, interval_text


def _runs(rng, n, shift):
    base = rng.normal(10.0, 2.0, n)  # what a seed does to both strategies alike
    return {
        "a": [{"cost": b, "other": rng.normal()} for b in base],
        "b": [{"cost": b + shift + rng.normal(0.0, 0.1), "other": rng.normal()} for b in base],
    }


def test_the_paired_difference_sees_what_the_spread_over_seeds_hides():
    """A shift of 0.5 between strategies under a seed-to-seed spread of 2: the strategies' own intervals
    overlap, the paired difference's interval excludes 0 and says which is lower."""
    cmp = SeedComparison(_runs(np.random.default_rng(3), 20, 0.5), {"cost": "cost", "other": "other"}, ("a", "b"))
    st = cmp.stats["cost"]
    assert st["a"]["hi"] > st["b"]["lo"]  # overlapping
    assert 0.0 < st["difference"]["lo"] < 0.5 < st["difference"]["hi"]
    assert cmp.favours("cost", "a") is True and cmp.favours("cost", "b") is False
    assert cmp.favours("other", "a") is None  # independent noise: no difference shown
    table = cmp.table("t", {"cost": 2})
    assert table.columns == ["measure", "a", "b", "b - a (paired)"] and len(table.rows) == 2
    assert table.rows[0][3] == interval_text(st["difference"], 2)
    assert cmp.to_dict()["seeds"] == 20


def test_one_seed_has_no_interval_and_mismatched_runs_are_refused():
    cmp = SeedComparison({"a": [{"x": 1.0}], "b": [{"x": 3.0}]}, {"x": "x"}, ("a", "b"))
    assert cmp.stats["x"]["difference"]["mean"] == 2.0 and math.isnan(cmp.stats["x"]["difference"]["lo"])
    assert cmp.favours("x", "a") is None
    assert interval_text(cmp.stats["x"]["a"]) == "1.0"
    with pytest.raises(ValueError):
        SeedComparison({"a": [{"x": 1.0}], "b": []}, {"x": "x"}, ("a", "b"))
