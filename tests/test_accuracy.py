"""vispos.studies.campaign.accuracy: RMS, bias and spread by band, against the per-frame bound and the bound that
counts the installation's unknowns."""

from __future__ import annotations

import numpy as np

from vispos.studies.campaign.accuracy import accuracy
from vispos.studies.campaign.record import from_json as typed


def _campaign(
    rng: np.random.Generator, frame_sd: float, sys_sd: float, installations: int = 200, poses: int = 4, trials: int = 20
) -> tuple[list[dict], dict]:
    records, entries = [], []
    for p in range(poses):
        entries.append({"pose": p, "distance_m": 1.5 + p})  # one pose per band 1-2 ... 4-5 m
    for k in range(installations):
        for p in range(poses):
            bias = rng.normal(0.0, sys_sd, 3)
            for t in range(trials):
                records.append(
                    {
                        "sensor": "landmark",
                        "installation": k,
                        "pose": p,
                        "trial": t,
                        "detected": True,
                        "error": (bias + rng.normal(0.0, frame_sd, 3)).tolist(),
                        "flags": {},
                        "pred_frame": (frame_sd**2 * np.eye(3)).tolist(),
                        "pred_sys": (sys_sd**2 * np.eye(3)).tolist(),
                    }
                )
    return records, {"sensor": "landmark", "poses": entries}


def test_bias_spread_and_the_two_bounds():
    """Errors = a bias drawn per (installation, pose) + per-frame noise, each as predicted: the RMS is at the
    bound with the installation's unknowns (ratio ~1) and sqrt(1 + sys/frame) times the per-frame bound; the
    bias and spread RMS recover the two parts."""
    records, manifest = _campaign(np.random.default_rng(1), frame_sd=0.002, sys_sd=0.006)
    acc = accuracy(typed(records), manifest)
    assert acc["by"] == "distance_m"
    band = acc["bands"][0]
    assert band["fixes"] == 200 * 20 and band["groups"] == 200
    assert abs(band["rms_over_bound_position"] - 1.0) < 0.1 and abs(band["rms_over_bound_heading"] - 1.0) < 0.15
    expected = np.sqrt(1.0 + (0.006 / 0.002) ** 2)
    assert abs(band["rms_over_crb_position"] / expected - 1.0) < 0.1
    assert abs(band["bias_position_rms_cm"] / (100 * 0.006 * np.sqrt(2)) - 1.0) < 0.15
    assert abs(band["spread_position_rms_cm"] / (100 * 0.002 * np.sqrt(2 * 19 / 20)) - 1.0) < 0.05
    assert band["crb_position_cm"] < band["bound_position_cm"]
