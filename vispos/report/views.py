"""Section "views": what the testbed's cameras see, with their ground truth.

For every overhead camera: the LEDs-on frame (the paper's Fig. 2A), the LEDs-off frame and their
absolute difference (the image that is thresholded in Fig. 2B), and the on frame annotated with the
true LED positions. Then the first robot's on-board view of a landmark (cf. Fig. 4) with the true sheet
corners, the room layout from above (cf. Fig. 14), and how an LED's image shrinks with the angle off
the optical axis (the documentation of the LED appearance model), with the render timings.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from matplotlib.figure import Figure as MplFigure

from sim.fisheye import FisheyeCamera
from sim.groundtruth import LedTruth, QuadTruth
from sim.placement import footprint, is_free
from sim.scenario.model import Robot
from sim.testbed import OverheadPair
from vispos.progress import progress
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.report.layout import draw_layout

__all__ = ["LED_ANGLES_DEG", "LED_ANGLES_QUICK_DEG", "LED_PIXELS_COLUMN", "views_section"]

LED_ANGLES_DEG = (0.0, 15.0, 30.0, 45.0, 60.0, 70.0)
LED_ANGLES_QUICK_DEG = (0.0, 45.0, 70.0)
LED_PIXELS_COLUMN = "seen area mean (px)"
VIEW_DISTANCE_M = 1.2
VIEW_HEADING_DEG = 30.0
LANDMARK_DISTANCES_M = (2.5, 2.0, 3.0)
README_FIGURE = "fisheye_on.png"
README_CAMERA = "cam_west"
PEAK_RADIUS_PX = 3
DPI = 110
CLEARANCE_M = 0.05


# ----------------------------------------------------------------------------- placement
def _others(ctx: Context, robot: str) -> list[np.ndarray]:
    return [footprint(r.spec, r.pose) for name, r in ctx.testbed.world.robots.items() if name != robot]


def _free_pose(
    ctx: Context, robot: Robot, centre: np.ndarray, distances: list[float], heading: Callable[[float], float]
) -> tuple[float, list[np.ndarray]] | None:
    """First azimuth (from world +x, 15 deg steps) along which the robot fits at every distance from
    ``centre``; returns it with the poses."""
    others = _others(ctx, robot.name)
    for az in np.radians(np.arange(0.0, 360.0, 15.0)):
        d = np.array([np.cos(az), np.sin(az)])
        poses = [np.array([*(centre + r * d), heading(float(az))]) for r in distances]
        if all(is_free(ctx.scenario, robot, p, CLEARANCE_M, others) for p in poses):
            return float(az), poses
    return None


def _distance_at_angle(fe: FisheyeCamera, azimuth: float, angle: float, height: float) -> tuple[np.ndarray, float]:
    """Floor point (x, y) along ``azimuth`` from the point under the camera at which a point at
    ``height`` is ``angle`` rad off the optical axis (bisection; handles a tilted mount), and its distance."""
    base = fe.t_wc[:2]
    d = np.array([np.cos(azimuth), np.sin(azimuth)])
    axis = fe.R_wc[:, 2]

    def off_axis(r: float) -> float:
        ray = np.array([*(base + r * d), height]) - fe.t_wc
        return float(np.arccos(np.clip(ray @ axis / np.linalg.norm(ray), -1, 1)))

    lo, hi = 0.0, 50.0
    if angle <= off_axis(0.0):
        return base.copy(), 0.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if off_axis(mid) < angle else (lo, mid)
    r = (lo + hi) / 2
    return base + r * d, r


def _led_angles_deg(fe: FisheyeCamera, leds_w: np.ndarray) -> np.ndarray:
    rays = leds_w - fe.t_wc
    return np.degrees(np.arccos(np.clip(rays @ fe.R_wc[:, 2] / np.linalg.norm(rays, axis=1), -1, 1)))


# ----------------------------------------------------------------------------- images
def _diff(pair: OverheadPair) -> np.ndarray:
    return np.abs(pair.on.astype(np.int16) - pair.off.astype(np.int16)).astype(np.uint8)


def _stretch(image: np.ndarray) -> np.ndarray:
    top = max(float(image.max()), 1.0)
    return np.clip(image.astype(np.float32) * (255.0 / top), 0, 255).astype(np.uint8)


def _peak(diff: np.ndarray, led: LedTruth) -> float:
    """Peak grey level of the difference image within PEAK_RADIUS_PX of an LED's true position."""
    if not np.isfinite(led.u) or not np.isfinite(led.v):
        return float("nan")
    u, v, r = round(led.u), round(led.v), PEAK_RADIUS_PX
    win = diff[max(v - r, 0) : v + r + 1, max(u - r, 0) : u + r + 1]
    return float(win.max()) if win.size else float("nan")


def _save(fig: MplFigure, path: Any) -> None:
    fig.savefig(path, dpi=DPI)


def _annotated_overhead(pair: OverheadPair, robot: str, path: Any) -> None:
    """The LEDs-on frame (Fig. 2A) with the true LED positions and the image centre, plus a zoom."""
    h, w = pair.on.shape[:2]
    fig = MplFigure(figsize=(11.0, 4.4))
    ax_full, ax_zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.35, 1]})
    lit = [t for t in pair.leds if t.robot == robot and np.isfinite(t.u)]
    centre = np.mean([[t.u, t.v] for t in lit], axis=0) if lit else np.array([(w - 1) / 2, (h - 1) / 2])
    half = 40
    for ax, zoom in ((ax_full, False), (ax_zoom, True)):
        ax.imshow(pair.on, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        for t in pair.leds:
            if not np.isfinite(t.u):
                continue
            own = t.robot == robot
            size = (20 if zoom else 7) if own else (12 if zoom else 4)
            if t.visible:
                ax.plot(t.u, t.v, "o", ms=size, mfc="none", mec="#00d000" if own else "#80ff80", mew=1.2)
            else:
                ax.plot(t.u, t.v, "x", ms=size, color="red", mew=1.4)
        ax.plot((w - 1) / 2, (h - 1) / 2, "+", ms=14, color="#ffcc00", mew=1.5)
        if zoom:
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] + half, centre[1] - half)
            ax.set_title(f"zoom on {robot} (LEDs on)", fontsize=9)
        else:
            ax.set_title(f"{pair.camera}: LEDs on; green o visible LED, red x hidden, + image centre", fontsize=9)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
    fig.tight_layout()
    _save(fig, path)


def _annotated_onboard(image: np.ndarray, truths: tuple[QuadTruth, ...], title: str, path: Any) -> None:
    fig = MplFigure(figsize=(6.4, 5.0))
    ax = fig.subplots()
    ax.imshow(image, interpolation="nearest")
    h, w = image.shape[:2]
    for q in truths:
        c = q.corners_px
        if not np.all(np.isfinite(c)) or np.all((c[:, 0] < 0) | (c[:, 0] > w) | (c[:, 1] < 0) | (c[:, 1] > h)):
            continue
        colour = "#00d000" if q.visible else "red"
        loop = np.vstack([c, c[:1]])
        ax.plot(loop[:, 0], loop[:, 1], "-", color=colour, lw=1.0)
        for name, (u, v), (dx, dy) in zip(
            ("TL", "TR", "BR", "BL"), c, ((-1, 1), (1, 1), (1, -1), (-1, -1)), strict=True
        ):
            ax.plot(u, v, "o", ms=5, mfc="none", mec=colour, mew=1.2)
            ax.annotate(
                name,
                (u, v),
                xytext=(5 * dx, 5 * dy),
                textcoords="offset points",
                color=colour,
                fontsize=7,
                ha="right" if dx < 0 else "left",
                va="bottom" if dy > 0 else "top",
            )
        ax.annotate(
            f"landmark {q.id}",
            (c[:, 0].mean(), c[:, 1].min()),
            xytext=(0, 20),
            textcoords="offset points",
            color=colour,
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def _montage(crops: list[tuple[float, list[np.ndarray], float]], path: Any) -> None:
    """LED images at increasing off-axis angles: the robot (cropped to its LEDs) and one LED close up
    (LEDs-on frame and difference, 15 x 15 px, the same scale in every column), enlarged."""
    n = len(crops)
    fig = MplFigure(figsize=(1.9 * n + 0.4, 5.6))
    axes = fig.subplots(3, n, squeeze=False)
    for k, (angle, images, pixels) in enumerate(crops):
        for row, image in enumerate(images):
            axes[row, k].imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            axes[row, k].set_xticks([])
            axes[row, k].set_yticks([])
        axes[0, k].set_title(f"{angle:.0f} deg\n{pixels:.2f} px per LED", fontsize=8)
    for row, label in enumerate(("robot, LEDs on", "LED 0, on (15 px)", "LED 0, |on - off|")):
        axes[row, 0].set_ylabel(label, fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _crop(image: np.ndarray, u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    """Pixels [v0, v1] x [u0, u1] (rounded, inclusive), zero-padded outside the image."""
    pad = 64
    padded = np.pad(image, pad, mode="constant")
    j0, j1, i0, i1 = (round(x) + pad for x in (u0, u1, v0, v1))
    return padded[i0 : i1 + 1, j0 : j1 + 1]


def _led_crops(pair: OverheadPair, diff: np.ndarray, robot: str) -> list[np.ndarray]:
    own = [t for t in pair.leds if t.robot == robot and np.isfinite(t.u)]
    uv = np.array([[t.u, t.v] for t in own])
    lo, hi = uv.min(axis=0) - 6, uv.max(axis=0) + 6
    side = float(max(hi - lo))
    mid = (lo + hi) / 2
    half = 7
    u, v = own[0].u, own[0].v
    return [
        _crop(pair.on, mid[0] - side / 2, mid[1] - side / 2, mid[0] + side / 2, mid[1] + side / 2),
        _crop(pair.on, u - half, v - half, u + half, v + half),
        _crop(diff, u - half, v - half, u + half, v + half),
    ]


# ----------------------------------------------------------------------------- the section
def views_section(ctx: Context) -> Section:
    """Build the "views" section: overhead pairs per camera (Fig. 2A and the difference image thresholded
    in Fig. 2B), the on-board landmark view, the room layout and the LED appearance vs. off-axis angle."""
    sc, tb = ctx.scenario, ctx.testbed
    robot, robot_name = sc.robot(), sc.robot().name
    rng = ctx.rng("views")
    section = Section("views", "Camera views and LED appearance")
    timings: list[list[Any]] = []
    data: dict[str, Any] = {"cameras": {}, "readme_figure": None}
    angles = LED_ANGLES_QUICK_DEG if ctx.quick else LED_ANGLES_DEG
    steps: list[tuple[str, Callable[[], None]]] = []

    def fig(rel: str, caption: str) -> Any:
        section.figures.append(Figure(rel, caption))
        return ctx.path(rel)

    def timed(label: str, camera: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        out = fn()
        timings.append([label, camera, time.perf_counter() - t0])
        return out

    def overhead(cam_name: str) -> None:
        fe = timed("fish-eye ray tables", cam_name, lambda: tb.fisheye(cam_name))
        found = _free_pose(ctx, robot, fe.t_wc[:2], [VIEW_DISTANCE_M], lambda az: np.radians(VIEW_HEADING_DEG))
        if found is None:
            section.paragraphs.append(f"{cam_name}: no free pose {VIEW_DISTANCE_M} m from the camera; skipped.")
            return
        tb.place(robot_name, found[1][0])
        pair = timed(
            "LEDs on/off pair, whole frame (+ building the remap plan)",
            cam_name,
            lambda: tb.overhead_pair(fe, robot_name, rng),
        )
        diff = _diff(pair)
        base = f"views/{cam_name}"
        cv2.imwrite(
            str(
                fig(
                    f"{base}/on.png",
                    f"{cam_name}: sensed frame, LEDs of {robot_name} on (cf. Fig. 2A); "
                    f"robot {VIEW_DISTANCE_M} m from the camera, heading "
                    f"{VIEW_HEADING_DEG:.0f} deg.",
                )
            ),
            pair.on,
        )
        cv2.imwrite(str(fig(f"{base}/off.png", f"{cam_name}: the same scene a moment later, LEDs off.")), pair.off)
        cv2.imwrite(
            str(
                fig(
                    f"{base}/diff.png",
                    f"{cam_name}: |on - off|, contrast-stretched (peak "
                    f"{int(diff.max())} grey levels -> 255); the image thresholded "
                    f"in Fig. 2B.",
                )
            ),
            _stretch(diff),
        )
        _annotated_overhead(
            pair,
            robot_name,
            fig(
                f"{base}/annotated.png",
                (
                    f"{cam_name}: LEDs-on frame with the ground-truth LED positions through the true lens "
                    "(green circles: visible, red crosses: hidden; pale green: the other robot, LEDs off) and the "
                    "image centre (+)."
                ),
            ),
        )
        readme_cam = README_CAMERA if any(c.name == README_CAMERA for c in sc.cameras) else sc.cameras[0].name
        if cam_name == readme_cam:
            cv2.imwrite(str(ctx.path(README_FIGURE)), pair.on)
            data["readme_figure"] = README_FIGURE
        data["cameras"][cam_name] = {"robot_pose": found[1][0], "leds": [t.to_dict() for t in pair.leds]}

    def onboard() -> None:
        for lm in sc.landmarks:
            n = np.array([np.cos(lm.normal), np.sin(lm.normal)])
            for dist in LANDMARK_DISTANCES_M:
                pos = np.asarray(lm.position[:2]) + dist * n
                pose = np.array([*pos, tb.facing(robot_name, pos, np.asarray(lm.position[:2]))])
                if is_free(sc, robot, pose, CLEARANCE_M, _others(ctx, robot_name)):
                    tb.place(robot_name, pose)
                    image, truths = timed("on-board RGB frame", "on-board", lambda: tb.onboard_frame(robot_name, rng))
                    cv2.imwrite(
                        str(
                            fig(
                                "views/onboard.png",
                                f"On-board camera of {robot_name}, {dist} m in front "
                                f"of landmark {lm.id}, turned to face it (cf. Fig. 4).",
                            )
                        ),
                        cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                    )
                    _annotated_onboard(
                        image,
                        truths,
                        f"{robot_name} facing landmark {lm.id} from {dist} m",
                        fig(
                            "views/onboard_annotated.png",
                            "On-board frame with the ground-truth "
                            "sheet corners (TL, TR, BR, BL as seen from the front; green: in view).",
                        ),
                    )
                    data["onboard"] = {
                        "landmark": lm.id,
                        "distance_m": dist,
                        "robot_pose": pose,
                        "landmarks": [q.to_dict() for q in truths],
                    }
                    return
        section.paragraphs.append("No free pose in front of any landmark: on-board view skipped.")

    def layout() -> None:
        f = MplFigure(figsize=(11.5, 5.4))
        ax = f.subplots()
        draw_layout(ax, sc)
        ax.set_title(f"Scenario {sc.name}: robots at their start poses; dashed circles at LED height", fontsize=9)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
        f.tight_layout()
        _save(
            f,
            fig(
                "views/layout.png",
                "Room layout from above: walls, obstacles (with heights), overhead cameras, "
                "landmarks with their normals, robots with their LEDs (cf. Fig. 14).",
            ),
        )

    def led_table() -> None:
        cam = sc.cameras[0]
        fe = tb.fisheye(cam.name)
        h = robot.leds.height
        rows, crops = [], []
        probe = []
        for az in np.radians(np.arange(0.0, 360.0, 15.0)):
            probe.append((float(az), [_distance_at_angle(fe, float(az), np.radians(a), h)[0] for a in angles]))
        others = _others(ctx, robot_name)
        choice = next(
            (
                (az, pts)
                for az, pts in probe
                if all(is_free(sc, robot, np.array([*p, az]), CLEARANCE_M, others) for p in pts)
            ),
            None,
        )
        if choice is None:
            section.paragraphs.append(f"No free direction from {cam.name} for the LED appearance table; skipped.")
            return
        az, pts = choice
        for angle, xy in progress(list(zip(angles, pts, strict=True)), desc="LED appearance"):
            pose = np.array([*xy, az])
            tb.place(robot_name, pose)
            pair = timed(
                f"LEDs on/off pair at {angle:.0f} deg", cam.name, lambda: tb.overhead_pair(fe, robot_name, rng)
            )
            diff = _diff(pair)
            own = [t for t in pair.leds if t.robot == robot_name]
            seen = [t.pixels for t in own if t.visible]
            peaks = [_peak(diff, t) for t in own if t.visible]
            led_angles = _led_angles_deg(fe, tb.world.robots[robot_name].led_positions())
            rows.append(
                [
                    angle,
                    float(np.hypot(*(xy - fe.t_wc[:2]))),
                    float(led_angles.min()),
                    float(led_angles.max()),
                    f"{len(seen)}/{len(own)}",
                    float(np.mean(seen)) if seen else 0.0,
                    float(np.min(seen)) if seen else 0.0,
                    float(np.mean(peaks)) if peaks else float("nan"),
                    float(np.max(peaks)) if peaks else float("nan"),
                ]
            )
            crops.append((angle, _led_crops(pair, diff, robot_name), rows[-1][5]))
        columns = [
            "target off-axis (deg)",
            "robot distance from nadir (m)",
            "LED off-axis min (deg)",
            "LED off-axis max (deg)",
            "LEDs visible",
            LED_PIXELS_COLUMN,
            "seen area min (px)",
            "peak |on - off| mean (grey)",
            "peak |on - off| max (grey)",
        ]
        section.tables.append(
            Table(
                f"LED appearance in {cam.name} vs. angle off the optical axis (robot centre at "
                f"LED height, heading radial, azimuth {np.degrees(az):.0f} deg from world +x). "
                "Seen area: the LED's segmentation pixels in the supersampled render / ss^2; "
                f"peak: max of the difference image within {PEAK_RADIUS_PX} px of the true "
                "position.",
                columns,
                rows,
            )
        )
        _montage(
            crops,
            fig(
                "views/led_appearance.png",
                (
                    f"LED images in {cam.name} at increasing angles off the optical axis: the robot cropped to its "
                    "LEDs (top), LED 0 close up in the LEDs-on frame and in |on - off| (grey levels 0-255 in every "
                    "panel), "
                    "15 x 15 px, enlarged."
                ),
            ),
        )
        first, last = rows[0], rows[-1]
        section.paragraphs.append(
            f"Measured in {cam.name}: an LED covers {first[5]:.2f} px at {first[0]:.0f} deg and {last[5]:.2f} px at "
            f"{last[0]:.0f} deg off the axis. The peak of |on - off| ({first[7]:.0f} -> {last[7]:.0f} grey levels) is "
            "bounded by saturation minus the off-frame diffuser's grey level (which vignetting and illumination "
            "change across the image) while the LED covers whole pixels, and falls once its image is sub-pixel "
            "and the blur spreads it."
        )
        section.claims.append(
            Claim(
                f"{cam.name}: LED image area on the axis and at the field's edge",
                f"{first[5]:.2f} px at {first[0]:.0f} deg, {last[5]:.2f} px at {last[0]:.0f} deg; |on - off| peak "
                f"{first[7]:.0f} -> {last[7]:.0f} grey levels",
                "-",
                None,
            )
        )
        data["led_table"] = {
            "camera": cam.name,
            "azimuth_rad": az,
            "rows": [dict(zip(columns, r, strict=True)) for r in rows],
        }

    steps += [(f"overhead {c.name}", lambda c=c: overhead(c.name)) for c in sc.cameras]
    steps += [("on-board", onboard), ("layout", layout), ("LED table", led_table)]
    for _, step in progress(steps, desc="views", unit="step"):
        step()
    tb.place(robot_name, np.asarray(robot.start))

    leds, fx = robot.leds, sc.overhead_sensor
    ss = sorted({c.supersample for c in sc.cameras})
    led_ss = sorted({c.led_supersample for c in sc.cameras})
    section.paragraphs[:0] = [
        "Each overhead camera renders a cube map with TinyRenderer and resamples it through its TRUE fish-eye "
        "lens; the sensor model then adds uneven illumination, vignetting, optical blur, shot and read noise and "
        "8-bit quantisation. The LEDs-on frame corresponds to the paper's Fig. 2A; the difference of the on and "
        "off frames is what the pipeline thresholds (Fig. 2B).",
        f"LED appearance model: diffuser diameter {leds.diameter * 1000:.0f} mm (spheres at "
        f"{leds.height:.2f} m), rendered with supersampling {'/'.join(map(str, ss))}x per axis (the region of each "
        f"LED {'/'.join(map(str, led_ss))}x) and area-averaged, "
        f"then blurred by a Gaussian optical PSF of sigma {fx.blur_sigma_px} px on the linear signal; the LED "
        f"radiance is {leds.radiance} x a white surface, i.e. {leds.radiance * fx.exposure:.2f} x full scale at "
        f"exposure {fx.exposure}, so an LED saturates its pixels and its blur spills light into its neighbours. "
        "The table shows how its image shrinks away from the optical axis.",
    ]
    section.tables.append(
        Table(
            "Render timings (wall time, this machine; a pair = two renders + sensor model).",
            ["frame", "camera", "wall (s)"],
            timings,
        )
    )
    section.data = data
    return section
