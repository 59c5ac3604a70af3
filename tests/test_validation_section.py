"""The report's validation rows: a campaign smaller than the goal's size states its levels without a verdict."""

from __future__ import annotations

from vispos.report.validation import GOAL_SIZE, _claims, _conclusion


def _summary(installations: int) -> dict:
    return {
        "installations": installations,
        "levels": {
            "frame": {"consistent_fraction": 0.875, "goal": 0.8, "met": True},
            "systematic": {"mean_nees": 3.17, "band_clustered": [-3.19, 9.19], "verdict": "inconclusive", "met": False},
            "total": {
                "mean_nees": 3.14,
                "band_clustered": [-2.5, 8.5],
                "verdict": "inconclusive",
                "met": False,
                "inside95": 0.9375,
                "inside95_interval_clustered": [0.14, 1.73],
                "inside95_met": True,
            },
        },
        "paper_model": {"total": {"factor": 0.04}},
    }


def test_report_sized_campaigns_are_not_judged() -> None:
    rows = _claims("overhead", _summary(2), {"installations": 2, "poses": 8, "trials": 10})
    assert [r.met for r in rows] == [None] * 4
    assert all("judged at 10 x 30 x 50; this run 2 x 8 x 10" in r.goal for r in rows)
    assert "inconclusive" in rows[1].measured and "[-3.19, 9.19]" in rows[1].measured
    text = _conclusion("overhead", _summary(2))
    assert "holds at every level it can judge" in text and "inconclusive: 2 installations" in text
    assert "misses" not in text


def test_full_size_campaigns_are_judged() -> None:
    rows = _claims("overhead", _summary(10), dict(GOAL_SIZE))
    assert [r.met for r in rows] == [True, False, False, True]
    assert "judged at" not in rows[0].goal
