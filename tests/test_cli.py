"""The ``vispos`` command line: scenario check, render overhead / onboard, bench render, error policy."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from sim.scenario import default_scenario_path
from vision.atomic import write_files_atomically
from vispos import cli, progress
from vispos.cli import render as render_cmd

OVERHEAD_KEYS = {
    "camera",
    "robot",
    "robot_pose",
    "image_size",
    "leds",
    "seed",
    "leds_state",
    "roi",
    "supersample",
    "scenario",
    "lens",
    "true_lens",
}
LED_KEYS = {"u", "v", "visible", "robot", "index", "pixels"}
ONBOARD_KEYS = {"camera", "robot", "robot_pose", "image_size", "landmarks", "seed"}
BENCH_KEYS = {
    "raw_pinhole_ms",
    "fisheye_full_ms",
    "fisheye_roi_ms",
    "fisheye_over_raw",
    "roi_speedup",
    "goals",
    "supersample",
    "ss2",
    "roi_positions",
    "machine",
    "repeats",
    "tables_ms",
    "onboard",
}


def _strict_json(path: Path) -> dict[str, Any]:
    def no_constant(name: str) -> None:
        raise AssertionError(f"{path.name} holds {name}: not strict JSON")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=no_constant)


def _png_size(path: Path) -> list[int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"{path} is not a readable PNG"
    return [image.shape[1], image.shape[0]]


@pytest.fixture(scope="module")
def n_robots(lab) -> int:
    return len(lab.robots)


@pytest.fixture(scope="module")
def overhead(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    """One full-frame overhead render (written into a folder that does not exist yet)."""
    out = tmp_path_factory.mktemp("overhead") / "new" / "frame.png"
    rc = cli.main(
        [
            "render",
            "overhead",
            "--camera",
            "cam_west",
            "--robot-pose",
            "3.5",
            "3.0",
            "-0.7",
            "--seed",
            "7",
            "--out",
            str(out),
        ]
    )
    return rc, out


@pytest.fixture(scope="module")
def onboard(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    out = tmp_path_factory.mktemp("onboard") / "view.png"
    rc = cli.main(
        ["render", "onboard", "--robot-pose", "10.0", "2.3", "1.0", "--face-landmark", "3", "--out", str(out)]
    )
    return rc, out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("vispos ")


def test_scenario_check_default(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["scenario", "check", str(default_scenario_path())]) == 0
    assert "lab" in capsys.readouterr().out


@pytest.mark.slow
def test_render_overhead_writes_png_and_json(overhead: tuple[int, Path], n_robots: int) -> None:
    rc, out = overhead
    assert rc == 0
    record = _strict_json(out.with_suffix(".json"))
    assert record.keys() >= OVERHEAD_KEYS
    assert record["camera"] == "cam_west"
    assert record["robot"] == "labmate"
    assert record["robot_pose"] == pytest.approx([3.5, 3.0, -0.7])
    assert record["image_size"] == _png_size(out) == [640, 480]
    assert record["leds_state"] == "on" and record["seed"] == 7 and record["roi"] is None
    assert record["lens"] == "equisolid" and "not a calibration" in record["true_lens"]["note"]
    assert len(record["leds"]) == 4 * n_robots
    assert all(led.keys() >= LED_KEYS for led in record["leds"])
    own = [led for led in record["leds"] if led["robot"] == "labmate"]
    assert [led["index"] for led in own] == [0, 1, 2, 3]
    assert all(led["visible"] and 0 <= led["u"] < 640 and 0 <= led["v"] < 480 for led in own)
    assert not list(out.parent.glob("*.tmp")), "temporary files left behind"


@pytest.mark.slow
def test_render_overhead_pair_with_roi(tmp_path: Path, n_robots: int) -> None:
    out = tmp_path / "pair.png"
    rc = cli.main(
        [
            "render",
            "overhead",
            "--camera",
            "cam_west",
            "--robot-pose",
            "3.5",
            "3.0",
            "0.3",
            "--leds",
            "pair",
            "--roi",
            "320",
            "180",
            "96",
            "80",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    on, off = tmp_path / "pair_on.png", tmp_path / "pair_off.png"
    record = _strict_json(tmp_path / "pair.json")
    assert not out.exists()
    assert _png_size(on) == _png_size(off) == record["image_size"] == [96, 80]
    assert record["leds_state"] == "pair" and record["roi"] == [320, 180, 96, 80]
    assert record["images"] == {"on": "pair_on.png", "off": "pair_off.png"}
    assert len(record["leds"]) == 4 * n_robots
    assert sum(led["visible"] for led in record["leds"] if led["robot"] == "labmate") >= 3
    diff = cv2.imread(str(on), cv2.IMREAD_GRAYSCALE).astype(int) - cv2.imread(str(off), cv2.IMREAD_GRAYSCALE)
    assert diff.max() > 60, "the lit LEDs should stand out in the difference image"


@pytest.mark.slow
def test_render_onboard_faces_landmark(onboard: tuple[int, Path]) -> None:
    rc, out = onboard
    assert rc == 0
    record = _strict_json(out.with_suffix(".json"))
    assert record.keys() >= ONBOARD_KEYS
    assert record["camera"] == "onboard:labmate"
    assert record["image_size"] == _png_size(out)
    x, y, theta = record["robot_pose"]
    assert (x, y) == (10.0, 2.3) and theta != pytest.approx(1.0)  # THETA replaced by the facing heading
    marks = {lm["id"]: lm for lm in record["landmarks"]}
    assert marks[3]["visible"] and len(marks[3]["corners_px"]) == 4
    u = [c[0] for c in marks[3]["corners_px"]]
    assert abs(sum(u) / 4 - record["image_size"][0] / 2) < 20  # facing it: near the image centre


@pytest.mark.slow
def test_render_onboard_png_is_rgb(onboard: tuple[int, Path]) -> None:
    """The landmark sheet is green on the page: in RGB order the green channel dominates its centre."""
    _, out = onboard
    record = _strict_json(out.with_suffix(".json"))
    corners = next(lm for lm in record["landmarks"] if lm["id"] == 3)["corners_px"]
    bgr = cv2.imread(str(out), cv2.IMREAD_COLOR)
    us, vs = [c[0] for c in corners], [c[1] for c in corners]
    du, dv = (max(us) - min(us)) / 4, (max(vs) - min(vs)) / 4
    patch = bgr[int(min(vs) + dv) : int(max(vs) - dv), int(min(us) + du) : int(max(us) - du)]
    b, g, r = patch.reshape(-1, 3).mean(axis=0)
    assert g > r + 30 and g > b + 30


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["render", "overhead", "--camera", "nope", "--robot-pose", "3", "3", "0"], "cam_west"),
        (["render", "overhead", "--camera", "cam_west", "--robot-pose", "30", "3", "0"], "outside the room"),
        (
            [
                "render",
                "overhead",
                "--camera",
                "cam_west",
                "--robot-pose",
                "3",
                "3",
                "0",
                "--roi",
                "600",
                "0",
                "128",
                "128",
            ],
            "--roi",
        ),
        (["render", "overhead", "--camera", "cam_west", "--robot", "bob", "--robot-pose", "3", "3", "0"], "labmate"),
        (["render", "onboard", "--robot-pose", "3", "3", "0", "--face-landmark", "5"], "known: 3, 17, 42"),
        (
            ["render", "onboard", "--robot-pose", "3", "3", "0", "--scenario", "/no/such/file.toml"],
            "/no/such/file.toml",
        ),
    ],
)
def test_errors_are_one_line(argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([*argv, "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert needle in err and "Traceback" not in err
    assert not list(tmp_path.iterdir()), "nothing may be written on an error"


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG file that declares ``width`` x ``height`` RGB pixels and holds the data of a few (made here)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(bytes(301))) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)
    return path


@pytest.mark.parametrize(("width", "height"), [(100_000, 100_000), (640, 480)])
@pytest.mark.parametrize("detector", ["landmark", "leds"])
def test_images_the_codec_refuses_are_one_line_errors(
    width: int, height: int, detector: str, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A PNG declaring more pixels than OpenCV decodes, or fewer bytes than it declares: exit 2 and one line naming
    the file (with the codec's own complaint), nothing from the codec beside it and no traceback."""
    bad = _png_header_only(tmp_path / "bad.png", width, height)
    argv = ["detect", "landmark", str(bad)]
    if detector == "leds":
        off = tmp_path / "off.png"
        cv2.imwrite(str(off), np.zeros((480, 640), np.uint8))
        argv = ["detect", "leds", str(bad), str(off), "--camera", "cam_west"]
    assert cli.main(argv) == 2
    err = capfd.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert str(bad) in err and "cannot read the image" in err and "Traceback" not in err


def _black_pair(folder: Path) -> list[str]:
    """An ON and an OFF frame of cam_west's size, all black, written in ``folder``: their paths."""
    frames = [folder / "on.png", folder / "off.png"]
    for f in frames:
        cv2.imwrite(str(f), np.zeros((480, 640), np.uint8))
    return [str(f) for f in frames]


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("center_px", [320.0], "center_px"),
        ("focal_c_px", float("nan"), "focal_c_px"),
        ("position_m", [2.6, None, 2.95], "position_m"),
        ("image_size", [640.5, 480], "image_size"),
        ("theta_coeffs", "abc", "theta_coeffs"),
        ("maps.sigma_u_fisheye", [[float("nan")]], "maps.sigma_u_fisheye"),
        ("maps.grid_u", [0.0], "maps.grid_u"),
        ("frame_noise.r_data_px", 0.0, "r_data_px"),
        ("errors.modes.height", [0.0], "mode 'height'"),
        ("r_max_px", None, "r_max_px"),
    ],
)
def test_detect_leds_names_a_malformed_calibration_field(
    field: str, value: Any, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A calibration file with a field of the wrong shape, type or value: exit 2 and one line naming the file and
    the field, before any image is processed (the shipped calibration, one field changed)."""
    from vision.overhead.calibration import default_calibration

    data = default_calibration("lab", "cam_west").to_dict()
    *parents, last = field.split(".")
    node = data
    for key in parents:
        node = node[key]
    node[last] = value
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps(data))
    argv = ["detect", "leds", *_black_pair(tmp_path), "--camera", "cam_west", "--calibration", str(calib)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert str(calib) in err and needle in err and "Traceback" not in err


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n" + bytes(64), b"\xff\xfe{}"])
def test_detect_leds_names_a_calibration_file_that_is_not_text(
    content: bytes, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A binary file given as the calibration (an image, UTF-16): exit 2 and one line naming the file."""
    calib = tmp_path / "calib.json"
    calib.write_bytes(content)
    argv = ["detect", "leds", *_black_pair(tmp_path), "--camera", "cam_west", "--calibration", str(calib)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {calib}: cannot read calibration") and err.count("\n") == 1, err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [(["detect", "landmark", "{dir}"], "a folder, not an image file"), (["frames", "check", "{file}"], "a file, not")],
)
def test_a_folder_for_a_file_and_a_file_for_a_folder_are_named(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a.png").write_bytes(b"")
    filled = [a.format(dir=tmp_path, file=tmp_path / "a.png") for a in argv]
    assert cli.main(filled) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {filled[-1]}: {needle}") and err.count("\n") == 1, err


def test_detect_leds_prior_far_off_the_room_is_outside_fov_quietly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A prior at 1e300 m: the result says ``outside_fov`` (exit 1) and nothing but the JSON is printed (no
    overflow warning of its projection)."""
    argv = ["detect", "leds", *_black_pair(tmp_path), "--camera", "cam_west", "--prior", "1e300", "3", "0"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cli.main(argv) == 1
    out = capsys.readouterr()
    assert json.loads(out.out)["reason"] == "outside_fov" and out.err == ""


def test_error_wrong_extension(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["render", "onboard", "--robot-pose", "3", "3", "0", "--out", str(tmp_path / "x.jpg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and ".png" in err and "Traceback" not in err


def test_verbose_shows_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["-v", "render", "onboard", "--robot-pose", "-1", "3", "0", "--out", str(tmp_path / "x.png")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.rstrip().splitlines()[-1].startswith("error: ")


def test_usage_error_returns_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["render", "onboard", "--robot-pose", "1", "2"]) == 2
    assert "expected 3 arguments" in capsys.readouterr().err


def test_keyboard_interrupt_returns_130(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    def interrupted(args: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(render_cmd, "onboard_command", interrupted)
    assert cli.main(["render", "onboard", "--robot-pose", "1", "2", "0", "--out", str(tmp_path / "x.png")]) == 130


def test_atomic_write_keeps_old_files_on_failure(tmp_path: Path) -> None:
    old = tmp_path / "a.json"
    old.write_text("old")
    with pytest.raises(OSError):
        write_files_atomically([(old, b"new"), (tmp_path / "missing" / "b.json", b"x")])
    assert old.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_progress_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(progress.ENV_VAR, "1")
    assert progress.progress_enabled() and progress.progress_mode() == "bar"
    monkeypatch.setenv(progress.ENV_VAR, "0")
    assert not progress.progress_enabled() and progress.progress_mode() == "off"
    assert list(progress.progress(range(3), desc="x")) == [0, 1, 2]
    monkeypatch.delenv(progress.ENV_VAR)
    assert progress.progress_mode() == "lines"  # pytest's captured stderr is no terminal


def test_progress_in_a_pipe_is_plain_lines(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Not on a terminal: a line at each tenth done (none within 5 s of the last, one at least every minute) and
    a last one with the total time, no carriage returns."""
    monkeypatch.setenv(progress.ENV_VAR, "lines")
    clock = iter(range(0, 10_000, 2))  # every reading of the clock 2 s later
    monkeypatch.setattr(progress.time, "monotonic", lambda: float(next(clock)))
    assert list(progress.progress(range(40), desc="validate overhead", unit="trial")) == list(range(40))
    lines = capsys.readouterr().err.splitlines()
    # 2 s per step: the tenths at 4, 8, ... trials are 8 s apart, so every one of them is printed
    assert lines[0] == "validate overhead: 4/40 trials (10 %), 8.0 s"
    assert len(lines) == 10 and lines[-2].startswith("validate overhead: 36/40 trials (90 %)")
    assert lines[-1].startswith("validate overhead: 40/40 trials (100 %), done in 1 min")
    assert "\r" not in "".join(lines)
    bar = progress.progress_bar(None, "render", "frame")
    for _ in range(40):
        bar.update(1)  # no total: a line a minute (every 30 steps here)
    bar.close()
    assert capsys.readouterr().err.splitlines() == [
        "render: 30 frames, 1 min 0 s",
        "render: 40 frames, done in 1 min 22 s",
    ]


@pytest.mark.slow
def test_bench_render_json_slower(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The slowest test here (~8 s): one interleaved round of every benchmark case."""
    out = tmp_path / "deep" / "bench.json"
    assert cli.main(["bench", "render", "--repeats", "1", "--onboard-poses", "1", "--json", str(out)]) == 0
    assert "fish-eye" in capsys.readouterr().out
    result = _strict_json(out)
    assert result.keys() >= BENCH_KEYS
    assert result["supersample"] == 1 and result["repeats"] == 1
    assert {"fisheye_over_raw_max", "roi_speedup_min", "met"} <= result["goals"].keys()
    assert result["goals"]["fisheye_over_raw_max"] == 2.5 and result["goals"]["roi_speedup_min"] == 10
    assert {"fisheye_full_ms", "fisheye_roi_ms", "fisheye_over_raw", "roi_speedup"} <= result["ss2"].keys()
    assert result["ss2"]["supersample"] == 2
    assert [p["off_axis_deg"] for p in result["roi_positions"]] == [0, 20, 40, 60]
    assert {"cpu_count", "python", "pybullet"} <= result["machine"].keys()
    assert result["onboard"]["poses"] == 1
    assert result["onboard"]["frame_ms"].keys() == {"regions", "plain", "former"}
    assert result["onboard"]["trial_ms"].keys() == {"scenario", "former"}
    assert result["fisheye_over_raw"] == pytest.approx(result["fisheye_full_ms"] / result["raw_pinhole_ms"], rel=1e-2)
    assert result["roi_speedup"] == pytest.approx(result["fisheye_full_ms"] / result["fisheye_roi_ms"], rel=1e-2)
    # every time is a measured, positive, finite duration; how large the ratios are is the benchmark's own
    # finding (its "goals"), never a test's: one sample on a loaded 2-core machine moves them by 3x and more
    frames, trials = result["onboard"]["frame_ms"], result["onboard"]["trial_ms"]
    times = [result["fisheye_full_ms"], result["fisheye_roi_ms"], result["raw_pinhole_ms"]]
    times += [result["ss2"]["fisheye_full_ms"], result["ss2"]["fisheye_roi_ms"], *frames.values(), *trials.values()]
    assert all(math.isfinite(t) and t > 0 for t in times), times


def test_help_texts_print_no_format_escapes() -> None:
    """argparse %-formats help strings but not descriptions: a "%%" meant as "%" in a description shows up
    doubled. Every command's and subcommand's help, as the user sees it."""

    def walk(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
        yield parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    yield from walk(sub)

    parsers = list(walk(cli.build_parser(complete=True)))
    assert len(parsers) > 20
    for parser in parsers:
        assert "%%" not in parser.format_help(), parser.prog
    landmarks_print = next(p for p in parsers if p.prog.endswith("landmarks print"))
    assert "print at 100 %" in " ".join(landmarks_print.format_help().split())


def test_help_loads_no_command_library() -> None:
    """``vispos --help`` (and parsing any one command's line) registers the other commands by name only, so it
    imports neither the renderer, the plotting library, OpenCV nor SciPy's statistics."""
    heavy = ("pybullet", "matplotlib", "cv2", "scipy.stats", "distributed")
    probe = (
        "import sys\n"
        "from vispos import cli\n"
        "cli.build_parser()\n"
        "cli.build_parser('bench')\n"
        f"print(','.join(m for m in {heavy!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == ""
    out = subprocess.run([sys.executable, "-m", "vispos", "--help"], capture_output=True, text=True, check=True)
    assert all(f"    {name}" in out.stdout for name in cli.COMMANDS)
