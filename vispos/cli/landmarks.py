"""``vispos landmarks print|image``: print-ready pages and raster images of the coded A4 landmarks (paper 2.2).

- ``vispos landmarks print --ids 0-9 --out F.pdf``: one vector A4 page per landmark at true scale (1 mm on
  paper = 1 mm in the PDF; print at 100 % / "actual size"), the id printed small in the quiet zone below the
  frame (:func:`vision.landmark.generator.landmark_pdf`). ``--ids`` takes ids and inclusive ranges,
  comma-separated (``0-9,12,200-203``), each in 0..255.
- ``vispos landmarks image --id N --px-per-mm 4 --out F.png``: the whole sheet as an sRGB PNG at that
  resolution (:func:`vision.landmark.generator.render_landmark`: exact area coverage, anti-aliased), e.g. a
  texture or a test image.

Files are written atomically (a temporary file in the target folder, then ``os.replace``); parent folders are
created. The command prints one line naming what it wrote. Bad ids, resolutions or output names print
``error: ...`` and exit 2.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from vision.atomic import staged_file, write_files_atomically
from vispos.files import encode_png, ensure_parent

__all__ = ["MAX_PX_PER_MM", "add_parser", "image_command", "print_command"]

MAX_PX_PER_MM = 20.0
"""Largest ``--px-per-mm`` of ``landmarks image`` (4200 x 5940 pixels, ~75 MB in memory for A4)."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``landmarks print`` and ``landmarks image`` on an argparse ``subparsers`` object."""
    landmarks = subparsers.add_parser(
        "landmarks",
        description="Generate the coded A4 landmarks of the on-board vision system (paper section 2.2): black "
        "frame, green filling, 3 x 6 code cells carrying one of 256 ids.",
    )
    actions = landmarks.add_subparsers(dest="landmarks_command", required=True, metavar="ACTION")

    pr = actions.add_parser(
        "print",
        help="write print-ready A4 pages (PDF), one landmark per page, at true scale",
        description="Write one vector A4 page per landmark at true scale (print at 100 %, 'actual size'); the "
        "id is printed small below the frame.",
    )
    pr.add_argument(
        "--ids",
        required=True,
        metavar="SPEC",
        help="landmark ids: ids and inclusive ranges, comma-separated, e.g. 0-9 or 0-9,12,200-203 (each in 0..255)",
    )
    pr.add_argument("--out", required=True, metavar="F.pdf", help="output PDF (parent folders are created)")
    pr.set_defaults(func=print_command)

    im = actions.add_parser(
        "image",
        help="write one landmark sheet as a PNG image",
        description="Render one landmark sheet (the whole A4 sheet, quiet zone included) as an sRGB PNG.",
    )
    im.add_argument("--id", required=True, type=int, metavar="N", help="landmark id, 0..255")
    im.add_argument(
        "--px-per-mm",
        type=float,
        default=4.0,
        metavar="R",
        help=f"resolution in pixels per millimetre of paper (default: 4; at most {MAX_PX_PER_MM:g})",
    )
    im.add_argument("--no-label", action="store_true", help="leave out the small id label below the frame")
    im.add_argument("--out", required=True, metavar="F.png", help="output PNG (parent folders are created)")
    im.set_defaults(func=image_command)
    return landmarks


def _out_path(out: str, suffix: str, option: str = "--out") -> Path:
    path = Path(out)
    if path.suffix.lower() != suffix:
        raise ValueError(f"{option} {out!r}: the output must be a {suffix} file")
    if path.is_dir():
        raise ValueError(f"{option} {out!r} is a folder; give a file name ending in {suffix}")
    ensure_parent(path)
    return path


def print_command(args: argparse.Namespace) -> int:
    """Handler of ``landmarks print``: writes the PDF atomically; returns 0."""
    from vision.landmark.generator import landmark_pdf, parse_ids

    ids = parse_ids(args.ids)  # ValueError naming the bad item
    out = _out_path(args.out, ".pdf")
    with staged_file(out) as tmp:
        pages = landmark_pdf(ids, tmp)
    print(f"wrote {out} ({pages} A4 page{'s' if pages != 1 else ''}: ids {args.ids.strip()}; print at 100 %)")
    return 0


def image_command(args: argparse.Namespace) -> int:
    """Handler of ``landmarks image``: writes the PNG atomically; returns 0."""
    from vision.landmark.codec import N_IDS
    from vision.landmark.generator import render_landmark

    if not 0 <= args.id < N_IDS:
        raise ValueError(f"--id {args.id} is out of range 0..{N_IDS - 1}")
    r = float(args.px_per_mm)
    if not (math.isfinite(r) and 0.0 < r <= MAX_PX_PER_MM):
        raise ValueError(f"--px-per-mm {args.px_per_mm:g} must be in (0, {MAX_PX_PER_MM:g}]")
    out = _out_path(args.out, ".png")
    image = render_landmark(int(args.id), r * 1000.0, label=not args.no_label)
    write_files_atomically([(out, encode_png(image))])
    print(f"wrote {out} ({image.shape[1]} x {image.shape[0]} px, landmark id {args.id})")
    return 0
