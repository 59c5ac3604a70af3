"""Geometry of the A4 coded landmark (paper section 2.2).

The paper's landmark is an A4 sheet "with black orthogonal frame and bright green filling" and a
"chessboard-like pattern placed inside" whose fields are black or green by the landmark's code. The
pipeline finds the green by colour segmentation, fits lines to the gradient maxima along the INNER edges
of the black frame, intersects them into four sub-pixel corners, and reads the cells through the
homography of those four corners. The layout is designed for that::

    +---------------------------- sheet (210 x 297 mm) ----------------------------+
    |  white quiet zone (margin, 10 mm)                                             |
    |   +================ black frame band (18 mm) ==========================+     |
    |   ||  green field = inner frame (154 x 241 mm): the measured rectangle  ||     |
    |   ||      green gap >= 1 cell                                          ||     |
    |   ||         [c][c][c]   code grid, 3 cols x 6 rows of 30 mm cells     ||     |
    |   ||         [c][c][c]   (black or green), centred in the green field  ||     |
    |   ||            ...                                                    ||     |
    |   +=====================================================================+     |
    |  id label (small, grey) in the quiet zone                                    |
    +-------------------------------------------------------------------------------+

Coordinates: all lengths in metres. The *inner-frame* system, used for everything the pipeline measures,
has its origin at the inner frame's top-left corner, x right, y down (the sheet seen from the front,
upright). The *sheet* system has its origin at the sheet's top-left corner, same axes.

Why these numbers (defaults):

- Cell size 30 mm: the on-board camera (640x480, f = 533 px) sees a 30 mm cell at 5 m as
  533 * 0.030 / 5 = 3.2 px, the smallest that can be sampled at its centre through the homography with
  a pixel to spare on each side of the sampling point; at 2 m it is 8 px.
- 3 x 6 = 18 cells: with 30 mm cells and a green gap of at least one cell on every side, the inner
  frame must be >= 5 cells = 150 mm wide and >= 8 cells = 240 mm high. A4 leaves 210 - 2 * (10 + 18) =
  154 mm by 297 - 56 = 241 mm: exactly room for 3 columns and 6 rows (4 columns would need 180 mm). 18
  cells carry 256 ids with minimum Hamming distance 5 against misreads in both orientations (see
  ``codec``); 3 x 5 = 15 cells could reach only 4 (A(15, 5) = 256 < the 512 words needed).
- Frame band 18 mm: 1.9 px at 5 m, so the black/green step of the inner edge and the black/white step
  of the outer edge stay separate; the inner edge is a clean black/green step along its whole length
  because the gap keeps every cell >= 30 mm away from it.
- Quiet zone 10 mm of white paper: separates the frame from the wall, stays clear of printer margins
  (~4 mm), and holds the small id label.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

RGB8 = tuple[int, int, int]


@dataclass(frozen=True)
class LandmarkLayout:
    """Geometry (metres) and colours (sRGB, 0..255) of a coded landmark sheet (paper section 2.2).

    Attributes:
        sheet_width, sheet_height: paper size; A4 portrait by default (0.210 x 0.297).
        margin: white quiet zone between the sheet edge and the outer edge of the black frame.
        frame_band: width of the black frame band (outer edge to inner edge).
        cols, rows: code grid size in cells (x, y); cell (row r, col c) has bit index r * cols + c.
        cell_size: side of a square code cell.
        min_gap_cells: the green gap between the code grid and the inner frame edge must be at least this
            many cells on every side (checked on construction).
        black_srgb, green_srgb, white_srgb: appearance of the printed sheet as seen by a camera
            (sRGB 0..255): black print (~0.05), bright green, white paper. The PDF prints pure black ink.
    """

    sheet_width: float = 0.210
    sheet_height: float = 0.297
    margin: float = 0.010
    frame_band: float = 0.018
    cols: int = 3
    rows: int = 6
    cell_size: float = 0.030
    min_gap_cells: float = 1.0
    black_srgb: RGB8 = (13, 13, 13)
    green_srgb: RGB8 = (40, 200, 60)
    white_srgb: RGB8 = (242, 242, 242)

    def __post_init__(self) -> None:
        for name in ("sheet_width", "sheet_height", "frame_band", "cell_size"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"LandmarkLayout.{name} must be > 0, got {getattr(self, name)!r}")
        if self.margin < 0.0 or self.min_gap_cells < 0.0:
            raise ValueError("LandmarkLayout.margin and min_gap_cells must be >= 0")
        if self.cols < 1 or self.rows < 1:
            raise ValueError(f"LandmarkLayout needs at least one cell, got {self.cols} x {self.rows}")
        iw, ih = self.inner_frame_size
        if iw <= 0.0 or ih <= 0.0:
            raise ValueError(
                f"margin + frame band leave no inner frame on a {self.sheet_width} x {self.sheet_height} m sheet"
            )
        gx, gy = self.gap
        need = self.min_gap_cells * self.cell_size
        if gx < need - 1e-12 or gy < need - 1e-12:
            raise ValueError(
                f"the {self.cols} x {self.rows} grid of {self.cell_size * 1e3:g} mm cells leaves a "
                f"green gap of {gx * 1e3:.1f} x {gy * 1e3:.1f} mm; at least {need * 1e3:.1f} mm "
                f"({self.min_gap_cells:g} cell) is needed on every side"
            )
        for name in ("black_srgb", "green_srgb", "white_srgb"):
            c = getattr(self, name)
            if len(c) != 3 or any(not 0 <= int(v) <= 255 for v in c):
                raise ValueError(f"LandmarkLayout.{name} must be three values in 0..255, got {c!r}")

    # ---- sizes -------------------------------------------------------------------------------------

    @property
    def sheet_size(self) -> tuple[float, float]:
        """(width, height) of the sheet."""
        return (self.sheet_width, self.sheet_height)

    @property
    def outer_frame_size(self) -> tuple[float, float]:
        """(width, height) of the black frame's outer edge."""
        return (self.sheet_width - 2.0 * self.margin, self.sheet_height - 2.0 * self.margin)

    @property
    def inner_frame_size(self) -> tuple[float, float]:
        """(width, height) of the green rectangle bounded by the frame's inner edges: the rectangle whose
        four corners the pipeline measures (its half-height is the paper's edge half-length, eq. 9)."""
        ow, oh = self.outer_frame_size
        return (ow - 2.0 * self.frame_band, oh - 2.0 * self.frame_band)

    @property
    def grid_size(self) -> tuple[float, float]:
        """(width, height) of the code grid."""
        return (self.cols * self.cell_size, self.rows * self.cell_size)

    @property
    def gap(self) -> tuple[float, float]:
        """Green gap (x, y) between the code grid and the inner frame edge, on each side."""
        iw, ih = self.inner_frame_size
        gw, gh = self.grid_size
        return ((iw - gw) / 2.0, (ih - gh) / 2.0)

    @property
    def n_cells(self) -> int:
        """Number of code cells (bits)."""
        return self.cols * self.rows

    # ---- positions ---------------------------------------------------------------------------------

    @property
    def inner_origin(self) -> tuple[float, float]:
        """Sheet coordinates of the inner frame's top-left corner (origin of the inner-frame system)."""
        d = self.margin + self.frame_band
        return (d, d)

    @property
    def grid_origin(self) -> tuple[float, float]:
        """Inner-frame coordinates of the code grid's top-left corner."""
        return self.gap

    def inner_corners(self) -> np.ndarray:
        """(4, 2) inner-frame corners TL, TR, BR, BL in the inner-frame system (metres)."""
        w, h = self.inner_frame_size
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])

    def outer_corners(self) -> np.ndarray:
        """(4, 2) outer frame corners TL, TR, BR, BL in the inner-frame system (metres)."""
        w, h = self.inner_frame_size
        b = self.frame_band
        return np.array([[-b, -b], [w + b, -b], [w + b, h + b], [-b, h + b]])

    def sheet_corners(self) -> np.ndarray:
        """(4, 2) sheet corners TL, TR, BR, BL in the inner-frame system (metres)."""
        ox, oy = self.inner_origin
        w, h = self.sheet_size
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) - [ox, oy]

    def cell_centres(self) -> np.ndarray:
        """(rows * cols, 2) cell centres in the inner-frame system (metres), row-major: index r * cols + c
        is row r (from the top) and column c (from the left), the bit order of ``codec.encode``."""
        gx, gy = self.grid_origin
        r, c = np.divmod(np.arange(self.n_cells), self.cols)
        return np.column_stack([gx + (c + 0.5) * self.cell_size, gy + (r + 0.5) * self.cell_size])

    def cell_boxes(self) -> np.ndarray:
        """(rows * cols, 4) cell rectangles [x0, y0, x1, y1] in the inner-frame system, row-major."""
        ctr = self.cell_centres()
        h = self.cell_size / 2.0
        return np.column_stack([ctr - h, ctr + h])

    def inner_to_sheet(self, points: np.ndarray) -> np.ndarray:
        """Sheet coordinates of inner-frame points (..., 2)."""
        return np.asarray(points, dtype=float) + np.asarray(self.inner_origin)

    def sheet_to_inner(self, points: np.ndarray) -> np.ndarray:
        """Inner-frame coordinates of sheet points (..., 2)."""
        return np.asarray(points, dtype=float) - np.asarray(self.inner_origin)

    # ---- serialisation -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: the parameters (units in the keys) plus the derived geometry."""
        iw, ih = self.inner_frame_size
        ow, oh = self.outer_frame_size
        gx, gy = self.gap
        return {
            "sheet_width_m": self.sheet_width,
            "sheet_height_m": self.sheet_height,
            "margin_m": self.margin,
            "frame_band_m": self.frame_band,
            "cols": self.cols,
            "rows": self.rows,
            "cell_size_m": self.cell_size,
            "min_gap_cells": self.min_gap_cells,
            "black_srgb8": list(self.black_srgb),
            "green_srgb8": list(self.green_srgb),
            "white_srgb8": list(self.white_srgb),
            "outer_frame_width_m": ow,
            "outer_frame_height_m": oh,
            "inner_frame_width_m": iw,
            "inner_frame_height_m": ih,
            "gap_x_m": gx,
            "gap_y_m": gy,
            "inner_origin_on_sheet_m": list(self.inner_origin),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LandmarkLayout:
        """Inverse of ``to_dict`` (derived keys are ignored; missing keys take the defaults)."""
        keys = {
            "sheet_width": "sheet_width_m",
            "sheet_height": "sheet_height_m",
            "margin": "margin_m",
            "frame_band": "frame_band_m",
            "cols": "cols",
            "rows": "rows",
            "cell_size": "cell_size_m",
            "min_gap_cells": "min_gap_cells",
            "black_srgb": "black_srgb8",
            "green_srgb": "green_srgb8",
            "white_srgb": "white_srgb8",
        }
        kw: dict[str, Any] = {}
        for f in fields(cls):
            k = keys[f.name]
            if k in d:
                v = d[k]
                kw[f.name] = tuple(int(x) for x in v) if f.name.endswith("_srgb") else v
        return cls(**kw)

    def replace(self, **changes: Any) -> LandmarkLayout:
        """A copy with some fields changed (validated)."""
        return LandmarkLayout(**{**asdict(self), **changes})


DEFAULT_LAYOUT = LandmarkLayout()
