"""Tests for vispos.studies.campaign.levels: the two-level consistency statistics on synthetic records whose
errors are drawn from a known two-level model (K installations x M poses x N trials): the right model passes
every level, a model that gets one level wrong fails that level and not the other."""

import numpy as np
import pytest

from uncertainty.consistency import cluster_band, deviation_nees, mean_interval, mean_nees_band
from vispos.studies.campaign.levels import groups, level_summary, variance_factors
from vispos.studies.campaign.record import from_json as typed

pytestmark = pytest.mark.slow

K, M, N = 10, 20, 30


def _records(rng, frame_scale=1.0, sys_scale=1.0, shared=False):
    """Errors = systematic (per installation and pose; with ``shared``, one per installation for all its
    poses) + per frame; reported covariances scaled by ``frame_scale`` / ``sys_scale``."""
    Cf = np.diag([1e-6, 2e-6, 1e-5])
    Cs = np.diag([4e-6, 1e-6, 3e-5])
    recs = []
    for k in range(K):
        common = rng.multivariate_normal(np.zeros(3), Cs)
        for p in range(M):
            bias = common if shared else rng.multivariate_normal(np.zeros(3), Cs)
            for t in range(N):
                e = bias + rng.multivariate_normal(np.zeros(3), Cf)
                rf, rs = (Cf * frame_scale).tolist(), (Cs * sys_scale).tolist()
                recs.append(
                    {
                        "installation": k,
                        "pose": p,
                        "trial": t,
                        "aid": "a",
                        "detected": True,
                        "error": e.tolist(),
                        "cov": (Cf * frame_scale + Cs * sys_scale).tolist(),
                        "cov_frame": rf,
                        "cov_sys": rs,
                        "pred_frame": rf,
                        "pred_sys": rs,
                        "pred_cov": (Cf * 100).tolist(),
                        "flags": {"wrong_id": False, "heading_flip": False},
                    }
                )
    return recs


def test_the_right_model_passes_every_level():
    s = level_summary(typed(_records(np.random.default_rng(0))))
    assert s["frame"]["consistent_fraction"] >= 0.9 and s["frame"]["met"]
    lo, hi = s["frame"]["pooled_band"]
    assert lo < s["frame"]["pooled_mean_nees"] < hi
    assert s["systematic"]["met"] and s["total"]["met"]
    assert s["total"]["inside95_met"]
    assert len(s["groups"]) == K * M and s["fixes"] == K * M * N


def test_an_optimistic_frame_model_fails_the_frame_level_only():
    s = level_summary(typed(_records(np.random.default_rng(1), frame_scale=0.5)))
    assert s["frame"]["consistent_fraction"] < 0.3 and not s["frame"]["met"]
    assert s["systematic"]["met"]


def test_a_missing_systematic_part_fails_the_systematic_and_total_levels():
    s = level_summary(typed(_records(np.random.default_rng(2), sys_scale=0.05)))
    assert s["frame"]["met"]
    assert s["systematic"]["verdict"] == "optimistic" and s["total"]["verdict"] == "optimistic"
    assert not s["total"]["inside95_met"]


def test_shared_errors_widen_the_clustered_band():
    """Poses of one installation sharing one error are not independent: the clustered band is wider than the
    chi-square band of independent items, and the verdict uses it."""
    s = level_summary(typed(_records(np.random.default_rng(3), shared=True)))
    lo, hi = s["systematic"]["band"]
    clo, chi = s["systematic"]["band_clustered"]
    assert chi - clo > 2 * (hi - lo)
    # the single fixes of one installation fall inside or outside their ellipses together: the fraction's
    # clustered interval is wider than Clopper-Pearson's over K M fixes taken as independent, and it decides
    t = s["total"]
    (lo, hi), (clo, chi) = t["inside95_interval"], t["inside95_interval_clustered"]
    assert clo <= lo and chi >= hi and chi - clo > 1.5 * (hi - lo)
    assert t["inside95_met"] == (clo <= 0.95 <= chi)


def test_one_installation_far_outside_its_model_makes_the_mean_inconclusive():
    """An installation whose systematic error is 100x its covariance (a calibration that failed silently) widens
    the clustered band down to zero: its mean can be neither consistent nor optimistic."""
    recs = _records(np.random.default_rng(4))
    for r in recs:
        if r["installation"] == 3:
            r["error"] = (100.0 * np.asarray(r["error"])).tolist()
    s = level_summary(typed(recs))
    for level in ("systematic", "total"):
        assert s[level]["band_clustered"][0] == 0.0  # the t interval reaches below 0; a mean NEES does not
        assert s[level]["verdict"] == "inconclusive" and not s[level]["met"]
    lo, hi = s["total"]["inside95_interval_clustered"]
    assert 0.0 <= lo <= hi <= 1.0  # a fraction's interval stays in [0, 1]


def test_variance_factors_of_a_conservative_model():
    f = variance_factors(typed(_records(np.random.default_rng(4))), "pred_cov")
    lo, hi = f["frame"]["interval"]
    assert lo < 0.01 < hi  # pred_cov = 100 x the frame covariance


def test_outliers_are_counted_apart():
    recs = _records(np.random.default_rng(5))
    recs[0]["flags"]["heading_flip"] = True
    recs[1]["error"] = [1.0, 1.0, 1.0]
    recs[2]["detected"] = False
    s = level_summary(typed(recs))
    assert s["outliers"]["heading_flip"] == 1 and s["outliers"]["far"] >= 1
    assert s["detected"] == s["fixes"] - 1
    assert groups(typed(recs))[(0, 0)][:3] == [0, 1, 2]


def test_deviation_nees_and_cluster_band():
    rng = np.random.default_rng(6)
    C = np.diag([1.0, 2.0, 3.0])
    vals = [
        deviation_nees(rng.multivariate_normal([5.0, -1.0, 2.0], C, 40), np.broadcast_to(C, (40, 3, 3)))
        for _ in range(400)
    ]
    lo, hi = mean_nees_band(3, 400 * 39)
    assert lo < float(np.mean(vals)) < hi  # a shared bias does not count
    assert cluster_band([1.0, 2.0], [0, 0], 3.0) is None
    band = cluster_band(rng.normal(3.0, 1.0, 100), np.repeat(np.arange(10), 10), 3.0)
    assert band[0] < 3.0 < band[1]
    with pytest.raises(ValueError):
        deviation_nees(np.zeros((1, 3)), np.eye(3)[None])


def test_mean_interval_covers_the_mean_at_its_level():
    """The bootstrap 95 % interval of the mean of 20 normal values covers the true mean in about 95 % of 400
    draws (the percentile bootstrap runs a little short at 20 values; binomial sd 1.1 %); a far value widens it
    on its side only; it is reproducible."""
    rng = np.random.default_rng(8)
    hits = sum(
        lo <= 4.0 <= hi for _, lo, hi in (mean_interval(rng.normal(4.0, 3.0, 20), resamples=999) for _ in range(400))
    )
    assert 0.90 < hits / 400 < 0.98
    m, lo, hi = mean_interval([0.0] * 19 + [47.0])
    assert m == 2.35 and lo == 0.0 and 4.0 < hi < 10.0
    assert mean_interval([1.0, 2.0, 5.0]) == mean_interval([1.0, 2.0, 5.0])
    assert np.isnan(mean_interval([2.0])[1])
    with pytest.raises(ValueError):
        mean_interval([])
