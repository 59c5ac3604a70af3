"""Tests of the coded A4 landmark (paper section 2.2): layout, codec, raster and PDF generator."""

from __future__ import annotations

import hashlib
import itertools
import re
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from vision.landmark import codec, generator
from vision.landmark import layout as layout_mod
from vision.landmark.codec import MIN_DISTANCE, N_IDS, decode, encode
from vision.landmark.generator import inner_to_pixel, landmark_pdf, parse_ids, render_landmark
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout

LAY = DEFAULT_LAYOUT


def _all_words() -> tuple[np.ndarray, np.ndarray]:
    up = np.array([codec.bits_to_word(encode(i)) for i in range(N_IDS)], dtype=np.int64)
    return up, codec.rotate_words(up)


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return codec.popcount(a[:, None] ^ b[None, :])


# ---- layout --------------------------------------------------------------------------------------


def test_layout_geometry_defaults() -> None:
    assert (LAY.rows, LAY.cols) == (codec.ROWS, codec.COLS)
    assert LAY.sheet_size == (0.210, 0.297)
    np.testing.assert_allclose(LAY.outer_frame_size, (0.190, 0.277))
    np.testing.assert_allclose(LAY.inner_frame_size, (0.154, 0.241))
    gx, gy = LAY.gap
    assert gx >= LAY.cell_size and gy >= LAY.cell_size  # clean black/green inner edge
    assert 533.0 * LAY.cell_size / 5.0 >= 3.0  # >= 3 px per cell at 5 m, f = 533 px
    np.testing.assert_allclose(LAY.inner_corners(), [[0, 0], [0.154, 0], [0.154, 0.241], [0, 0.241]])
    np.testing.assert_allclose(LAY.outer_corners()[0], [-0.018, -0.018])
    np.testing.assert_allclose(LAY.sheet_corners()[2] - LAY.sheet_corners()[0], LAY.sheet_size)
    ctr = LAY.cell_centres()
    assert ctr.shape == (18, 2)
    np.testing.assert_allclose(ctr[0], [gx + 0.015, gy + 0.015])
    np.testing.assert_allclose(ctr[1] - ctr[0], [LAY.cell_size, 0.0])  # row-major
    np.testing.assert_allclose(ctr[3] - ctr[0], [0.0, LAY.cell_size])
    np.testing.assert_allclose(ctr.mean(0), np.array(LAY.inner_frame_size) / 2)  # centred
    np.testing.assert_allclose(LAY.inner_to_sheet([0.0, 0.0]), [0.028, 0.028])
    np.testing.assert_allclose(LAY.sheet_to_inner(LAY.inner_to_sheet(ctr)), ctr)


def test_layout_dict_round_trip_and_validation() -> None:
    d = LAY.to_dict()
    assert d["inner_frame_width_m"] == pytest.approx(0.154) and d["cell_size_m"] == 0.030
    assert LandmarkLayout.from_dict(d) == LAY
    assert LAY.replace(margin=0.012, frame_band=0.016) == LandmarkLayout(margin=0.012, frame_band=0.016)
    with pytest.raises(ValueError, match="green gap"):
        LandmarkLayout(cols=4)
    with pytest.raises(ValueError, match="cell_size"):
        LandmarkLayout(cell_size=0.0)
    with pytest.raises(ValueError, match="green_srgb"):
        LandmarkLayout(green_srgb=(0, 300, 0))
    assert layout_mod.LandmarkLayout is LandmarkLayout


# ---- codec ---------------------------------------------------------------------------------------


def test_round_trip_all_ids_both_orientations() -> None:
    seen = set()
    for i in range(N_IDS):
        bits = encode(i)
        assert bits.shape == (codec.ROWS, codec.COLS) and bits.dtype == bool
        seen.add(bits.tobytes())
        r = decode(bits)
        assert (r.id, r.rotated, r.distance, r.valid) == (i, False, 0, True)
        r = decode(np.rot90(bits, 2))
        assert (r.id, r.rotated, r.distance, r.valid) == (i, True, 0, True)
    assert len(seen) == N_IDS


def test_minimum_distance_and_orientation() -> None:
    up, rot = _all_words()
    d_uu = _pairwise(up, up)
    np.fill_diagonal(d_uu, 99)
    assert d_uu.min() == MIN_DISTANCE
    # reading upside down: every rotated codeword (of any id, incl. its own) is >= MIN_DISTANCE away
    assert _pairwise(up, rot).min() >= MIN_DISTANCE
    assert np.all(up != rot)  # no 180-symmetric codeword
    w = codec.popcount(up)
    assert w.min() >= codec.MIN_CELLS_PER_COLOUR and w.max() <= codec.N_CELLS - codec.MIN_CELLS_PER_COLOUR


def test_all_errors_below_min_distance_are_detected() -> None:
    """Exhaustive: every pattern with 1..MIN_DISTANCE-1 flipped cells of every codeword, upright or
    rotated, is no codeword in either orientation."""
    up, rot = _all_words()
    table = np.zeros(1 << codec.N_CELLS, dtype=bool)
    table[up] = True
    table[rot] = True
    masks = [
        sum(1 << k for k in ks)
        for t in range(1, MIN_DISTANCE)
        for ks in itertools.combinations(range(codec.N_CELLS), t)
    ]
    masks_a = np.array(masks, dtype=np.int64)
    words = np.concatenate([up, rot])
    assert not table[words[:, None] ^ masks_a[None, :]].any()
    # and through the public API on a fixed random sample
    rng = np.random.default_rng(7)
    for _ in range(1500):
        i = int(rng.integers(N_IDS))
        bits = encode(i)
        if rng.random() < 0.5:
            bits = np.rot90(bits, 2).copy()
        t = int(rng.integers(1, MIN_DISTANCE))
        flat = bits.ravel()
        flat[rng.choice(codec.N_CELLS, t, replace=False)] ^= True
        r = decode(flat.reshape(bits.shape))
        assert not r.valid and r.id is None and 1 <= r.distance <= t


def test_decode_reports_nearest_and_orientation() -> None:
    bits = np.rot90(encode(42), 2).copy()
    bits[2, 1] ^= True
    r = decode(bits)
    assert (r.id, r.valid, r.distance, r.rotated, r.nearest_id) == (None, False, 1, True, 42)
    with pytest.raises(ValueError, match="cell grid"):
        decode(np.zeros((5, 3), dtype=bool))


@pytest.mark.parametrize("bad", [-1, 256, 1000])
def test_invalid_ids_raise(bad: int) -> None:
    with pytest.raises(ValueError, match=str(bad)):
        encode(bad)
    with pytest.raises(ValueError, match=str(bad)):
        render_landmark(bad, 1000.0)


def test_invalid_id_types_raise() -> None:
    for bad in (3.0, "3", True):
        with pytest.raises(ValueError):
            encode(bad)  # type: ignore[arg-type]


@pytest.mark.slow
def test_codebook_is_frozen_and_reproduced_by_the_search() -> None:
    assert codec.search_construction(codec.SEARCH_SEED) == (codec._BASIS, codec._COSET)
    # ids of printed landmarks must never change
    digest = hashlib.sha256(codec.codewords().astype("<i8").tobytes()).hexdigest()
    assert digest == FROZEN_CODEBOOK_SHA256
    assert codec.codewords()[0] == 39 and not codec.codewords().flags.writeable


FROZEN_CODEBOOK_SHA256 = "de881643a37cbf6ee34a347a0a3cebafc5882fd4981abb43dbdf8a12a661070b"


# ---- raster --------------------------------------------------------------------------------------


@pytest.mark.parametrize("lid", [0, 1, 77, 128, 255])
def test_render_cell_colours_match_code(lid: int) -> None:
    img = render_landmark(lid, 2000.0)
    uv = np.rint(inner_to_pixel(LAY.cell_centres(), img.shape)).astype(int)
    colours = img[uv[:, 1], uv[:, 0]]
    black = np.all(colours == LAY.black_srgb, axis=1)
    green = np.all(colours == LAY.green_srgb, axis=1)
    assert np.all(black | green)
    np.testing.assert_array_equal(black, encode(lid).ravel())


def _srgb_lin(v: np.ndarray) -> np.ndarray:
    c = np.asarray(v, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _edge_position(profile: np.ndarray, dark_to_bright: bool) -> float:
    """Sub-pixel position (OpenCV centre convention) of a step in a 1-D green-channel profile, from the
    area coverage: sum of the dark fraction over the window."""
    lin = _srgb_lin(profile)
    lo, hi = _srgb_lin(LAY.black_srgb[1]), _srgb_lin(LAY.green_srgb[1])
    f = np.clip((lin - lo) / (hi - lo), 0.0, 1.0)
    dark = (1.0 - f) if dark_to_bright else f
    return float(dark.sum()) - 0.5


@pytest.mark.parametrize("ppm", [1234.5, 3000.0])
def test_render_inner_frame_edges_match_layout(ppm: float) -> None:
    img = render_landmark(3, ppm)
    w, h = generator.image_size(ppm)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    g = img[..., 1]
    ox, oy = LAY.inner_origin
    iw, ih = LAY.inner_frame_size
    b = LAY.frame_band
    # scanline in the green gap (between inner edge and grid), away from the cells
    v_mid = round((oy + LAY.gap[1] / 2) * ppm)
    u_mid = round((ox + LAY.gap[0] / 2) * ppm)
    a = int((ox - b / 2) * ppm)  # window from inside the frame band into the gap
    left = a + _edge_position(g[v_mid, a:u_mid], True)
    top = int((oy - b / 2) * ppm) + _edge_position(
        g[int((oy - b / 2) * ppm) : int((oy + LAY.gap[1] / 2) * ppm), u_mid], True
    )
    r0 = int((ox + iw - LAY.gap[0] / 2) * ppm)
    r1 = int((ox + iw + b / 2) * ppm)
    right = r0 + _edge_position(g[v_mid, r0:r1], False)  # bright-to-dark: window start + green sum
    b0 = int((oy + ih - LAY.gap[1] / 2) * ppm)
    b1 = int((oy + ih + b / 2) * ppm)
    bottom = b0 + _edge_position(g[b0:b1, u_mid], False)
    expect_nominal = np.array([ox * ppm, oy * ppm, (ox + iw) * ppm, (oy + ih) * ppm]) - 0.5
    measured = np.array([left, top, right, bottom])
    assert np.abs(measured - expect_nominal).max() < 1.0
    corners = inner_to_pixel(LAY.inner_corners(), img.shape)
    exact = np.array([corners[0, 0], corners[0, 1], corners[2, 0], corners[2, 1]])
    assert np.abs(measured - exact).max() < 0.05


def test_label_stays_in_quiet_zone() -> None:
    ppm = 4000.0
    with_label = render_landmark(9, ppm, label=True).astype(int)
    without = render_landmark(9, ppm, label=False).astype(int)
    diff = np.any(with_label != without, axis=2)
    assert diff.any()
    outer = inner_to_pixel(LAY.outer_corners(), with_label.shape)
    u0, v0 = np.floor(outer[0]).astype(int) - 1
    u1, v1 = np.ceil(outer[2]).astype(int) + 1
    assert not diff[v0 : v1 + 1, u0 : u1 + 1].any()
    # too small to read: no label at all
    assert np.array_equal(render_landmark(9, 500.0), render_landmark(9, 500.0, label=False))


def test_vision_does_not_import_pybullet() -> None:
    code = "import sys, vision.landmark; assert 'pybullet' not in sys.modules"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root, env={"PYTHONPATH": str(root), "PATH": ""})


# ---- PDF -----------------------------------------------------------------------------------------


def _pdf_paths_extent(data: bytes) -> list[tuple[float, float, float, float]]:
    """Bounding boxes (pt) of the paths in each page content stream (tiny parser; page streams are the
    clipped ones, font glyph streams are skipped)."""
    boxes = []
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", data, re.S):
        try:
            s = zlib.decompress(m.group(1))
        except zlib.error:
            continue
        if b" re W n" not in s:
            continue
        pts = np.array([[float(x), float(y)] for x, y in re.findall(rb"([-\d.]+) ([-\d.]+) [ml]\b", s)])
        if pts.size:
            boxes.append((pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()))
    return boxes


def test_pdf_pages_and_true_scale(tmp_path: Path) -> None:
    path = tmp_path / "marks.pdf"
    n = landmark_pdf("0-2,200", path)
    assert n == 4 and path.exists()
    data = path.read_bytes()
    assert len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", data)) == 4
    boxes = re.findall(rb"/MediaBox\s*\[\s*([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s*\]", data)
    assert len(boxes) == 4
    for box in boxes:
        x0, y0, x1, y1 = map(float, box)
        assert abs(x1 - x0 - 595.28) < 0.5 and abs(y1 - y0 - 841.89) < 0.5
    # the black frame's outer edge is 10 mm from the sheet edge on every page
    mm = 72.0 / 25.4
    extents = _pdf_paths_extent(data)
    assert extents
    x0, y0, x1, y1 = (
        min(e[0] for e in extents),
        min(e[1] for e in extents),
        max(e[2] for e in extents),
        max(e[3] for e in extents),
    )
    np.testing.assert_allclose([x0, y0, x1, y1], np.array([10, 10, 200, 287]) * mm, atol=0.01)


def test_pdf_rejects_bad_ids(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="256"):
        landmark_pdf([1, 256], tmp_path / "x.pdf")
    assert not (tmp_path / "x.pdf").exists()
    with pytest.raises(ValueError):
        landmark_pdf([], tmp_path / "y.pdf")


# ---- parse_ids -----------------------------------------------------------------------------------


def test_parse_ids_cases() -> None:
    assert parse_ids("0-9,12,200-203") == [*range(10), 12, 200, 201, 202, 203]
    assert parse_ids(" 5 , 3-4 ,5") == [5, 3, 4]
    assert parse_ids("255") == [255]
    assert parse_ids("0-255") == list(range(256))
    for bad, msg in [
        ("", "empty"),
        ("  ", "empty"),
        ("1,,2", "bad landmark id item"),
        ("9-3", "start 9 > end 3"),
        ("250-300", "300"),
        ("256", "256"),
        ("-3", "-3"),
        ("a", "'a'"),
        ("1-2-3", "1-2-3"),
        ("1.5", "1.5"),
    ]:
        with pytest.raises(ValueError, match=re.escape(msg)):
            parse_ids(bad)
