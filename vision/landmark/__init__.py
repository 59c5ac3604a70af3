"""Coded A4 landmarks of the on-board vision system (paper section 2.2).

An A4 sheet with a black orthogonal frame, a bright green filling and a 3 x 6 chessboard-like code of
black/green cells carrying one of 256 ids. ``layout`` fixes the geometry (metres) measured by the
pipeline (the inner frame's four corners, the cell centres), ``codec`` the id <-> cell pattern code
(minimum Hamming distance 5 across both orientations), ``generator`` the raster textures and the
print-ready PDF pages.
"""

from vision.landmark.codec import (
    COLS,
    MIN_DISTANCE,
    N_CELLS,
    N_IDS,
    ROWS,
    DecodeResult,
    codewords,
    decode,
    encode,
)
from vision.landmark.generator import image_size, inner_to_pixel, landmark_pdf, parse_ids, render_landmark
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout

__all__ = [
    "COLS",
    "DEFAULT_LAYOUT",
    "MIN_DISTANCE",
    "N_CELLS",
    "N_IDS",
    "ROWS",
    "DecodeResult",
    "LandmarkLayout",
    "codewords",
    "decode",
    "encode",
    "image_size",
    "inner_to_pixel",
    "landmark_pdf",
    "parse_ids",
    "render_landmark",
]
