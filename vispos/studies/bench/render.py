"""``vispos bench render``: how much a fish-eye frame costs against a plain TinyRenderer frame.

All cases run in ONE process, interleaved round-robin (one frame of every case per repeat), so machine
load affects them alike; each result is the median over the repeats. Cases, all of the same scene and
downward camera pose (the overhead camera's), robot LEDs on:

- ``raw_pinhole_ms``: one raw TinyRenderer pinhole frame at the camera's resolution (640x480 in the lab
  scenario) with focal length W / 2 px (a 90 deg field of view, like the central cube face);
- ``fisheye_full_ms``: the whole fish-eye frame (cube-map faces + remap), supersample 1;
- ``fisheye_roi_ms``: a 128x128 fish-eye region of interest, supersample 1, centred on the true image
  position of the robot placed at 0, 20, 40 and 60 deg off the optical axis (median over all positions;
  per-position medians in ``roi_positions``);
- the same two fish-eye cases at the camera's scenario supersample factor, under ``ss2``;
- ``onboard``: the on-board frame with and without the landmark sheets' finer regions and one landmark
  campaign trial, at the scenario's and at the former settings (:mod:`vispos.studies.bench.onboard`).

The fish-eye tables (rays, full-frame plan, ROI plans) are built before timing; their build times are
reported as ``tables_ms`` (camera + full-frame plan) and ``roi_tables_ms`` (median per ROI plan).
Ratios: ``fisheye_over_raw`` = full / raw, ``roi_speedup`` = full / ROI; ``goals`` says whether they
meet the targets (full fish-eye <= 2.5 x raw, ROI >= 10 x faster than full). Times are wall-clock ms.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.scenario import OverheadCamera, Scenario
from vispos.progress import progress
from vispos.studies.bench.common import machine_info, robot_off_axis
from vispos.studies.bench.onboard import POSES as ONBOARD_POSES
from vispos.studies.bench.onboard import bench_onboard

__all__ = ["GOALS", "OFF_AXIS_DEG", "ROI_SIZE", "bench_render", "format_table"]

OFF_AXIS_DEG = (0.0, 20.0, 40.0, 60.0)
ROI_SIZE = 128
GOALS = {"fisheye_over_raw_max": 2.5, "roi_speedup_min": 10.0}


@dataclass(frozen=True)
class _Case:
    key: str
    setup: Callable[[], None]
    run: Callable[[], object]


def _ms(samples: list[float]) -> float:
    return round(1e3 * statistics.median(samples), 3)


def roi_around(uv: np.ndarray, resolution: tuple[int, int], size: int = ROI_SIZE) -> tuple[int, int, int, int]:
    """A ``size`` x ``size`` region of interest centred on ``uv``, shifted to lie inside the image."""
    W, H = resolution
    if size > W or size > H:
        raise ValueError(f"a {size}x{size} region of interest does not fit the {W}x{H} image")
    u0 = min(max(round(float(uv[0]) - size / 2), 0), W - size)
    v0 = min(max(round(float(uv[1]) - size / 2), 0), H - size)
    return (int(u0), int(v0), size, size)


def bench_render(
    scenario: Scenario, camera: str | None = None, repeats: int = 15, onboard_poses: int = ONBOARD_POSES
) -> dict[str, Any]:
    """Run the render benchmark (see the module docstring); returns the JSON-ready results."""
    from sim.fisheye import FisheyeCamera
    from sim.render import render_raw
    from sim.testbed import Testbed
    from vision.pinhole import PinholeIntrinsics

    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    cam: OverheadCamera = scenario.cameras[0] if camera is None else scenario.camera(camera)
    robot = scenario.robot().name
    factors = {"ss1": 1, "ss2": int(cam.supersample)}
    W, H = cam.resolution
    K_raw = PinholeIntrinsics(W, H, W / 2.0, W / 2.0, (W - 1) / 2.0, (H - 1) / 2.0)

    with Testbed(scenario) as tb:
        client = tb.world.client
        tb.leds(robot, True)
        emitters = tb.world.emitters()

        fisheyes: dict[str, FisheyeCamera] = {}
        tables_ms: dict[str, float] = {}
        for tag, ss in factors.items():
            t0 = time.perf_counter()
            fe = FisheyeCamera(cam, supersample=ss)
            _ = fe._full_plan  # the full-frame tables (cached on the camera)
            tables_ms[tag] = round(1e3 * (time.perf_counter() - t0), 3)
            fisheyes[tag] = fe

        placements = []
        for angle in OFF_AXIS_DEG:
            pose, uv = robot_off_axis(scenario, fisheyes["ss1"], robot, angle)
            placements.append(
                {
                    "off_axis_deg": angle,
                    "robot_pose": [round(float(v), 6) for v in pose],
                    "uv": [round(float(v), 3) for v in uv],
                    "roi": list(roi_around(uv, cam.resolution)),
                }
            )
        roi_tables: dict[str, list[float]] = {tag: [] for tag in factors}
        for tag, fe in fisheyes.items():
            for place in placements:
                t0 = time.perf_counter()
                fe._roi_plan(tuple(place["roi"]))  # build (and cache) the ROI's plan
                roi_tables[tag].append(time.perf_counter() - t0)

        def placer(pose: list[float]) -> Callable[[], None]:
            return lambda: tb.place(robot, np.asarray(pose))

        home = placer(placements[0]["robot_pose"])
        cases = [_Case("raw", home, lambda: render_raw(client, K_raw, fisheyes["ss1"].R_wc, fisheyes["ss1"].t_wc))]
        for tag, fe in fisheyes.items():
            cases.append(_Case(f"{tag}:full", home, lambda fe=fe: fe.render(client, emitters)))
            for i, place in enumerate(placements):
                roi = tuple(place["roi"])
                cases.append(
                    _Case(
                        f"{tag}:roi:{i}",
                        placer(place["robot_pose"]),
                        lambda fe=fe, roi=roi: fe.render(client, emitters, roi=roi),
                    )
                )
        for case in cases:  # warm-up, untimed
            case.setup()
            case.run()
        samples: dict[str, list[float]] = {case.key: [] for case in cases}
        for _ in progress(range(repeats), desc="bench render", unit="round"):
            for case in cases:
                case.setup()
                t0 = time.perf_counter()
                case.run()
                samples[case.key].append(time.perf_counter() - t0)

    raw_ms = _ms(samples["raw"])
    sections = {}
    for tag, ss in factors.items():
        roi_all = [s for i in range(len(placements)) for s in samples[f"{tag}:roi:{i}"]]
        full_ms, roi_ms = _ms(samples[f"{tag}:full"]), _ms(roi_all)
        over_raw, speedup = round(full_ms / raw_ms, 3), round(full_ms / roi_ms, 3)
        sections[tag] = {
            "supersample": ss,
            "raw_pinhole_ms": raw_ms,
            "fisheye_full_ms": full_ms,
            "fisheye_roi_ms": roi_ms,
            "fisheye_over_raw": over_raw,
            "roi_speedup": speedup,
            "tables_ms": tables_ms[tag],
            "roi_tables_ms": _ms(roi_tables[tag]),
            "goals": {
                **GOALS,
                "met": {
                    "fisheye_over_raw": over_raw <= GOALS["fisheye_over_raw_max"],
                    "roi_speedup": speedup >= GOALS["roi_speedup_min"],
                    "all": over_raw <= GOALS["fisheye_over_raw_max"] and speedup >= GOALS["roi_speedup_min"],
                },
            },
            "roi_positions": [
                {**place, "fisheye_roi_ms": _ms(samples[f"{tag}:roi:{i}"])} for i, place in enumerate(placements)
            ],
        }
    result = dict(sections["ss1"])
    result.update(
        {
            "ss2": sections["ss2"],
            "repeats": repeats,
            "camera": cam.name,
            "scenario": scenario.source,
            "image_size": [W, H],
            "roi_size": [ROI_SIZE, ROI_SIZE],
            "raw_pinhole": {"image_size": [W, H], "focal_px": K_raw.fx},
            "onboard": bench_onboard(scenario, onboard_poses),
            "machine": machine_info(),
            "method": "interleaved round-robin in one process, medians over repeats, wall-clock ms",
        }
    )
    return result


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable table of :func:`bench_render` results."""
    ss2, goals = result["ss2"], result["goals"]

    def row(label: str, a: float | str, b: float | str = "", fmt: str = ".1f", note: str = "") -> str:
        cells = [f"{x:>10{fmt}}" if isinstance(x, float) else f"{x:>10}" for x in (a, b)]
        return f"{label:<36}{cells[0]}{cells[1]}{note}".rstrip()

    W, H = result["image_size"]
    lines = [
        f"bench render: camera {result['camera']}, {W}x{H}, medians of {result['repeats']} interleaved "
        f"repeats, {result['machine']['cpu_count']} cpus (wall-clock ms)",
        row("case", "ss1 ms", f"ss{ss2['supersample']} ms"),
        row("raw pinhole (1 TinyRenderer frame)", result["raw_pinhole_ms"]),
        row("fish-eye full frame", result["fisheye_full_ms"], ss2["fisheye_full_ms"]),
        row("fish-eye 128x128 ROI (all positions)", result["fisheye_roi_ms"], ss2["fisheye_roi_ms"], ".2f"),
    ]
    for a, b in zip(result["roi_positions"], ss2["roi_positions"], strict=True):
        lines.append(
            row(f"  ROI, robot {a['off_axis_deg']:g} deg off axis", a["fisheye_roi_ms"], b["fisheye_roi_ms"], ".2f")
        )
    lines += [
        row("tables build (camera + full plan)", result["tables_ms"], ss2["tables_ms"]),
        row(
            "fish-eye full / raw",
            result["fisheye_over_raw"],
            ss2["fisheye_over_raw"],
            ".2f",
            f"   goal <= {goals['fisheye_over_raw_max']:g}",
        ),
        row(
            "ROI speed-up (full / ROI)",
            result["roi_speedup"],
            ss2["roi_speedup"],
            ".1f",
            f"   goal >= {goals['roi_speedup_min']:g}",
        ),
        f"goals met at supersample 1: {'yes' if goals['met']['all'] else 'NO'} "
        f"(fisheye_over_raw: {goals['met']['fisheye_over_raw']}, roi_speedup: {goals['met']['roi_speedup']})",
    ]
    onboard = result["onboard"]
    c, frame, trial = onboard["camera"], onboard["frame_ms"], onboard["trial_ms"]
    lines += [
        f"on-board, medians over {onboard['poses']} landmark campaign poses (wall-clock ms):",
        row(f"frame ss{c['supersample']} + sheet regions {c['landmark_supersample']}x", frame["regions"]),
        row(f"frame ss{c['supersample']} without regions", frame["plain"]),
        row(f"frame ss{c['former_supersample']} (former)", frame["former"]),
        row("landmark trial, scenario settings", trial["scenario"]),
        row("landmark trial, former settings", trial["former"]),
    ]
    return "\n".join(lines)
