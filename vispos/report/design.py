"""The figures of a design run (``vispos design``): the coverage maps of the scenario's own layout and the designed
one, and the curve of cameras -> coverage."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import Scenario
from vispos.report.layout import draw_layout
from vispos.studies.design.coverage import LayoutFixes

__all__ = ["CURVE_FILE", "MAPS_FILE", "coverage_maps", "curve_figure", "design_figures"]

MAPS_FILE = "coverage_maps.png"
CURVE_FILE = "cameras_coverage.png"


def design_figures(
    panels: Sequence[tuple[str, Scenario, LayoutFixes]],
    poses: np.ndarray,
    area_cm2: float,
    curve: Sequence[dict[str, Any]],
    out: Path,
) -> list[str]:
    """Draw the maps (:func:`coverage_maps`) and, with more than one camera count, the curve (:func:`curve_figure`)
    into the folder ``out``; returns the files' names."""
    coverage_maps(panels, poses, area_cm2, out / MAPS_FILE)
    if not curve:
        return [MAPS_FILE]
    curve_figure(curve, out / CURVE_FILE)
    return [MAPS_FILE, CURVE_FILE]


def coverage_maps(
    panels: Sequence[tuple[str, Scenario, LayoutFixes]], poses: np.ndarray, area_cm2: float, path: Path
) -> None:
    """One panel per (title, scenario, fixes): the room (:func:`vispos.report.layout.draw_layout`) with every
    pose coloured by its best 95 % area (log scale; grey crosses: no fix; a black ring: above ``area_cm2``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    sx, sy = panels[0][1].room.size
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 0.4 + 9.0 * len(panels) * sy / sx), squeeze=False)
    norm = LogNorm(vmin=0.1, vmax=max(10 * area_cm2, 1.0))
    for ax, (title, scenario, fixes) in zip(axes[:, 0], panels, strict=True):
        draw_layout(ax, scenario, show_robots=False)
        a = fixes.area95_cm2
        fin = np.isfinite(a)
        sc = ax.scatter(poses[fin, 0], poses[fin, 1], c=a[fin], norm=norm, cmap="viridis", s=9, zorder=1)
        over = fin & (a > area_cm2)
        ax.scatter(poses[over, 0], poses[over, 1], facecolors="none", edgecolors="k", s=16, lw=0.6, zorder=1)
        ax.scatter(poses[~fin, 0], poses[~fin, 1], marker="x", color="0.5", s=10, zorder=1)
        covered = float(np.mean(a <= area_cm2))
        ax.set_title(f"{title}: {100 * covered:.1f} % of {len(a)} poses with a fix <= {area_cm2:g} cm²")
        ax.set_aspect("equal")
        ax.set_xlim(-0.3, sx + 0.3)
        ax.set_ylim(-0.3, sy + 0.3)
        fig.colorbar(sc, ax=ax, label="best 95 % area (cm²)", fraction=0.025, pad=0.02)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curve_figure(curve: Sequence[dict[str, Any]], path: Path) -> None:
    """Coverage (%) against the number of cameras."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot([c["cameras"] for c in curve], [100 * c["coverage"] for c in curve], "o-")
    ax.set_xlabel("overhead cameras")
    ax.set_ylabel("coverage (%)")
    ax.set_xticks([c["cameras"] for c in curve])
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
