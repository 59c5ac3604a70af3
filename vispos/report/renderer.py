"""The figure of the renderer study (``vispos study renderer``, :mod:`vispos.studies.renderer_study`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vispos.studies.renderer_study import LANDMARK_SETTINGS, REFERENCE

__all__ = ["figure"]


def figure(result: dict[str, Any], path: Path) -> None:
    """Three panels: the landmark renderer bias through the pipeline and with the exact estimator per distance
    band and setting (inner corners), and the LED renderer error per off-axis band; dashed: a third of the
    per-frame noise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    bands = [b for b in result["landmarks"]["bands"] if b != "all"]
    x = np.arange(len(bands))
    data = result["landmarks"]["bands"]
    shown = [s for s in LANDMARK_SETTINGS if s is not REFERENCE]
    for ax, key, title in (
        (axes[0], "renderer_bias", "landmark inner corners: renderer bias via the pipeline"),
        (axes[1], "ideal_corner", "landmark inner corners: renderer error, exact estimator"),
    ):
        for s in shown:
            ax.plot(x, [data[b]["inner"]["settings"][s.name][key]["rms_px"] for b in bands], "o-", label=s.name)
        ax.plot(x, [data[b]["inner"]["noise_std"]["rms_px"] / 3 for b in bands], "k--", lw=2, label="noise / 3")
        ax.set_xticks(x, [f"{b} m" for b in bands])
        ax.set_yscale("log")
        ax.set_ylabel("RMS per coordinate (px)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].legend(fontsize=7, ncol=2)
    ax = axes[2]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for style, (camera, bands_c) in zip(("o-", "s:"), result["leds"]["bands"].items(), strict=False):
        labels = [b for b in bands_c if b != "all"]
        xs = [float(b.split("-")[0]) + 5 for b in labels]
        for colour, k in zip(colours, result["leds"]["factors"], strict=False):
            ax.plot(
                xs,
                [bands_c[b]["renderer_sampling"][str(k)]["rms_px"] for b in labels],
                style,
                color=colour,
                label=f"{camera} ss{k}",
            )
        ax.plot(
            xs,
            [bands_c[b]["noise_std"]["rms_px"] / 3 for b in labels],
            style[1:],
            color="k",
            lw=2,
            label=f"{camera} noise / 3",
        )
    ax.set_yscale("log")
    ax.set_xlabel("angle off the optical axis (deg)")
    ax.set_ylabel("RMS per coordinate (px)")
    ax.set_title(f"LED centroids: rendered - rendered at {result['leds']['reference']}x", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
