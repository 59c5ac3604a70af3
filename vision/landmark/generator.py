"""Landmark images and print-ready PDFs (paper section 2.2).

``render_landmark`` draws the whole sheet as an sRGB raster (the simulator's texture, test images) with
exact geometry: every shape is an axis-aligned rectangle, so each pixel's area coverage by each colour is
computed exactly (separable overlap lengths) and the colours are mixed in linear light, as a camera
integrating over the pixel would. ``landmark_pdf`` writes one vector A4 page per landmark at true scale
(1 mm on paper = 1 mm in the PDF; print at 100 % / "actual size"). Both put the id in small grey text in
the white quiet zone below the frame, never on the frame or the green field.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import ArrayLike

from vision.landmark.codec import COLS, N_IDS, ROWS, encode
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout

if TYPE_CHECKING:
    from matplotlib.transforms import Affine2D

M_PER_INCH = 0.0254
MM = 1e-3


def _layout(layout: LandmarkLayout | None) -> LandmarkLayout:
    lay = DEFAULT_LAYOUT if layout is None else layout
    if (lay.rows, lay.cols) != (ROWS, COLS):
        raise ValueError(
            f"the landmark code is defined for a {COLS} x {ROWS} grid (cols x rows); "
            f"the layout has {lay.cols} x {lay.rows}"
        )
    return lay


def image_size(px_per_m: float, layout: LandmarkLayout | None = None) -> tuple[int, int]:
    """(width, height) in pixels of ``render_landmark`` at ``px_per_m``: the sheet size rounded."""
    if not px_per_m > 0.0:
        raise ValueError(f"px_per_m must be > 0, got {px_per_m!r}")
    lay = DEFAULT_LAYOUT if layout is None else layout
    w = max(1, round(lay.sheet_width * px_per_m))
    h = max(1, round(lay.sheet_height * px_per_m))
    return w, h


def inner_to_pixel(
    points: np.ndarray, image_shape: tuple[int, ...], layout: LandmarkLayout | None = None
) -> np.ndarray:
    """Pixel coordinates (u, v) (OpenCV: pixel (row i, col j) centre at (j, i)) in a ``render_landmark``
    image of ``image_shape`` of inner-frame points (..., 2) in metres.

    The image spans the sheet exactly: the sheet's left edge is u = -0.5, its right edge u = W - 0.5, so
    the scale per axis is W / sheet_width and H / sheet_height (equal to px_per_m up to the rounding of
    the image size)."""
    lay = DEFAULT_LAYOUT if layout is None else layout
    h, w = image_shape[:2]
    xy = lay.inner_to_sheet(points)
    return np.stack([xy[..., 0] * (w / lay.sheet_width) - 0.5, xy[..., 1] * (h / lay.sheet_height) - 0.5], -1)


def srgb_to_linear(srgb: ArrayLike) -> np.ndarray:
    """8-bit sRGB values to linear light in [0, 1] (the sRGB transfer curve)."""
    c = np.asarray(srgb, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb8(x: np.ndarray) -> np.ndarray:
    """Linear light (clipped to [0, 1]) to 8-bit sRGB, rounded: the inverse of :func:`srgb_to_linear`."""
    x = np.clip(x, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


def pixel_coverage(n: int, scale: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, k) fraction of each of n pixels (pixel j spans [j, j+1] in pixel units) covered by each of the
    k intervals [a, b] (metres, scaled by ``scale`` px/m)."""
    j = np.arange(n, dtype=float)[:, None]
    lo = np.clip(np.asarray(a, dtype=float)[None, :] * scale, j, j + 1.0)
    hi = np.clip(np.asarray(b, dtype=float)[None, :] * scale, j, j + 1.0)
    return hi - lo


def _rect_coverage(w: int, h: int, sx: float, sy: float, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    cx = pixel_coverage(w, sx, np.array([x0]), np.array([x1]))[:, 0]
    cy = pixel_coverage(h, sy, np.array([y0]), np.array([y1]))[:, 0]
    return cy[:, None] * cx[None, :]


def render_landmark(
    landmark_id: int, px_per_m: float, layout: LandmarkLayout | None = None, *, label: bool = True
) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image of the whole sheet of landmark ``landmark_id`` (paper section 2.2).

    W, H = ``image_size(px_per_m, layout)``; use ``inner_to_pixel`` for the exact pixel position of any
    layout point. Edges are anti-aliased by exact area coverage, mixed in linear light. With ``label`` the
    id is written small and grey in the quiet zone below the frame when that band is at least ~8 px high
    (it never touches the frame: the pipeline's edges stay clean either way).
    """
    lay = _layout(layout)
    bits = encode(landmark_id)
    w, h = image_size(px_per_m, lay)
    sx, sy = w / lay.sheet_width, h / lay.sheet_height
    ox, oy = lay.inner_origin
    iw, ih = lay.inner_frame_size
    b = lay.frame_band

    outer = _rect_coverage(w, h, sx, sy, ox - b, oy - b, ox + iw + b, oy + ih + b)
    inner = _rect_coverage(w, h, sx, sy, ox, oy, ox + iw, oy + ih)
    gx, gy = lay.grid_origin
    c = lay.cell_size
    xs = ox + gx + c * np.arange(COLS)
    ys = oy + gy + c * np.arange(ROWS)
    cov_x = pixel_coverage(w, sx, xs, xs + c)  # (w, cols)
    cov_y = pixel_coverage(h, sy, ys, ys + c)  # (h, rows)
    cells = cov_y @ bits.astype(float) @ cov_x.T  # black-cell coverage: cells are disjoint, so it adds up

    a_black = np.clip(outer - inner + cells, 0.0, 1.0)
    a_green = np.clip(inner - cells, 0.0, 1.0)
    a_white = np.clip(1.0 - outer, 0.0, 1.0)
    lin = (
        a_black[..., None] * srgb_to_linear(lay.black_srgb)
        + a_green[..., None] * srgb_to_linear(lay.green_srgb)
        + a_white[..., None] * srgb_to_linear(lay.white_srgb)
    )
    img = linear_to_srgb8(lin)
    if label:
        _draw_label(img, f"id {int(landmark_id)}", lay, sx, sy)
    return img


def _draw_label(img: np.ndarray, text: str, lay: LandmarkLayout, sx: float, sy: float) -> None:
    """Small grey text in the bottom quiet zone, kept >= 25 % of the margin away from the frame."""
    band_top = (lay.sheet_height - lay.margin) * sy  # outer frame bottom edge, pixel units (edge = 0)
    band_px = lay.margin * sy
    target_h = 0.4 * band_px
    if target_h < 6.0:
        return
    font = cv2.FONT_HERSHEY_SIMPLEX
    (_, th1), _ = cv2.getTextSize(text, font, 1.0, 1)
    scale = target_h / th1
    thickness = max(1, round(scale * 1.5))
    (tw, th), base = cv2.getTextSize(text, font, scale, thickness)
    x = round(lay.margin * sx)
    y = round(band_top + 0.25 * band_px + th)  # baseline; glyph tops >= band_top + 25 % of margin
    if y + base >= img.shape[0] or x + tw >= img.shape[1]:
        return
    cv2.putText(img, text, (x, y), font, scale, (128, 128, 128), thickness, cv2.LINE_AA)


def parse_ids(spec: str) -> list[int]:
    """Landmark ids from a spec like ``"0-9,12,200-203"``: comma-separated ids and inclusive ranges,
    spaces allowed, order kept, duplicates dropped. Raises ValueError naming the bad item."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("empty landmark id spec: expected e.g. '0-9,12,200-203'")
    out: list[int] = []
    seen: set[int] = set()
    for raw in spec.split(","):
        item = raw.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", item)
        if m is None:
            raise ValueError(
                f"bad landmark id item {item!r} in {spec!r}: expected 'N' or 'A-B' with 0 <= N, A <= B <= {N_IDS - 1}"
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if lo > hi:
            raise ValueError(f"bad landmark id range {item!r}: start {lo} > end {hi}")
        if hi >= N_IDS:
            raise ValueError(f"landmark id {hi} in {item!r} is out of range 0..{N_IDS - 1}")
        for i in range(lo, hi + 1):
            if i not in seen:
                seen.add(i)
                out.append(i)
    return out


def landmark_pdf(
    ids: Iterable[int] | str, path: str | os.PathLike[str], layout: LandmarkLayout | None = None, dpi: int = 300
) -> int:
    """Write print-ready pages, one landmark per page, at true scale; returns the number of pages.

    Vector output: the page is exactly the sheet (A4: 595.28 x 841.89 pt), drawn in millimetre
    coordinates with matplotlib patches: the black frame (pure black ink), the green field on top of it,
    the black cells as one compound path (no hairline seams between neighbouring cells), and a small grey
    label in the quiet zone below the frame with the id and "print at 100 %". ``ids`` may be a
    ``parse_ids`` spec. ``dpi`` only matters for raster content (there is none).
    """
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch, Rectangle
    from matplotlib.path import Path

    lay = _layout(layout)
    id_list = parse_ids(ids) if isinstance(ids, str) else [int(i) for i in ids]
    if not id_list:
        raise ValueError("no landmark ids to print")
    bit_list = [encode(i) for i in id_list]  # validates every id before writing anything
    sw, sh = lay.sheet_width / MM, lay.sheet_height / MM
    ox, oy = (v / MM for v in lay.inner_origin)
    iw, ih = (v / MM for v in lay.inner_frame_size)
    b = lay.frame_band / MM
    green = tuple(v / 255.0 for v in lay.green_srgb)
    boxes = lay.cell_boxes() / MM + np.array([ox, oy, ox, oy])
    meta = {"Title": "vispos coded landmarks", "Creator": "vispos vision.landmark.generator", "CreationDate": None}
    with PdfPages(os.fspath(path), metadata=meta) as pdf:
        for lid, bits in zip(id_list, bit_list, strict=True):
            fig = Figure(figsize=(lay.sheet_width / M_PER_INCH, lay.sheet_height / M_PER_INCH), dpi=dpi)
            fig.patch.set_visible(False)  # no page fill: white is the paper, only ink is drawn
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_xlim(0.0, sw)
            ax.set_ylim(sh, 0.0)  # y down, as on the sheet
            ax.set_aspect("auto")
            ax.set_axis_off()
            ax.add_patch(
                Rectangle((ox - b, oy - b), iw + 2 * b, ih + 2 * b, facecolor="black", edgecolor="none", linewidth=0)
            )
            ax.add_patch(Rectangle((ox, oy), iw, ih, facecolor=green, edgecolor="none", linewidth=0))
            black = [
                Path.unit_rectangle().transformed(_box_transform(bx))
                for bx, on in zip(boxes, bits.ravel(), strict=True)
                if on
            ]
            if black:
                ax.add_patch(
                    PathPatch(Path.make_compound_path(*black), facecolor="black", edgecolor="none", linewidth=0)
                )
            label = (
                f"vispos landmark id {lid}    print at 100 % (actual size): inner frame "
                f"{iw:.0f} x {ih:.0f} mm, cells {lay.cell_size / MM:.0f} mm"
            )
            ax.text(lay.margin / MM, sh - lay.margin / MM / 2.0, label, fontsize=6, color="0.5", ha="left", va="center")
            pdf.savefig(fig)
    return len(id_list)


def _box_transform(box: np.ndarray) -> Affine2D:
    """Affine transform taking the unit square to box [x0, y0, x1, y1]."""
    from matplotlib.transforms import Affine2D  # lazy: matplotlib only for PDFs

    x0, y0, x1, y1 = (float(v) for v in box)
    return Affine2D().scale(x1 - x0, y1 - y0).translate(x0, y0)
