"""The renderer's own systematic errors on landmark corners and LED centroids (``vispos study renderer``).

The pipelines' errors on rendered frames are compared with predicted covariances; a systematic error that
comes from the renderer (TinyRenderer: no anti-aliasing, nearest texels) is an artefact of the testbed, not of
a camera. This study measures it, seeded, and writes ``renderer_errors.json`` and ``renderer_errors.png``
(docs/renderer.md reads them).

Landmarks (on-board camera). Poses: :func:`vispos.studies.campaign.landmark_trials.design_poses` (the camera 1-5 m
from a wall landmark in 4 distance bands x 3 bands of 0-60 deg off its normal, facing it turned by up to
8 deg). At each pose the frame is rendered at every :data:`LANDMARK_SETTINGS` entry: ``ss1`` ... ``ss8`` the
whole frame on the regular k x k grid; ``roiN`` the frame at supersample 1 with the landmark sheets' regions on
the lattice of N x N samples per pixel turned by :data:`sim.regions.LATTICE_TURN` (``roi4_turn26.6``: turned by
atan(1/2) instead, a rational turn); ``roi16`` is the reference. What is measured at every setting:

* ``edges``: the image-level offsets of the 8 frame edges (inner and outer; :func:`vispos.studies.render_fidelity.
  edge_offsets`) on the clean reflectance layer, and the corners of lines fitted to them (``ideal``: the
  renderer's corner error seen by an exact estimator);
* ``pipeline``: the inner corners of :func:`vision.landmark.detect.detect_landmarks` and the outer corners of
  the pipeline's edge machinery (:func:`vispos.studies.render_fidelity.outer_frame_corners`) on the CLEAN frame
  (the sensor model with its optical blur and exposure only: no illumination field, vignetting or noise), as
  the mean over :data:`DITHERS` 8-bit roundings of the clean signal with a uniform dither of one grey level
  (the same dithers at every setting, so that their noise partly cancels in the differences). An
  undithered noise-free frame rounds the same way on every row along an edge, a bias of its own (reported as
  ``quantisation``) that a real frame's noise removes. Against the analytic corners this is the total bias;
  minus the reference's, the renderer's bias; the reference's own is the pipeline's bias; ``roi12`` minus
  ``roi16`` is the measurement floor.

The per-frame noise: :data:`NOISE_FRAMES` frames at the scenario's render settings through the full sensor
model (fresh illumination and noise): the standard deviation of each corner coordinate. The aim: the
renderer's bias below a third of it.

LEDs (overhead fish-eye). Poses: :func:`vispos.studies.campaign.overhead_trials.design_poses` (stratified by the
angle off the optical axis up to each camera's calibrated edge, both lab cameras). Per LED of the robot:

* (i) the projection of its centre through the TRUE lens (:meth:`sim.testbed.Testbed.led_truth`) and (ii) the
  analytic area centroid of its image: :func:`~vispos.studies.render_fidelity.disc_image` (a horizontal disc, the
  diffuser the calibration's model assumes) and :func:`~vispos.studies.render_fidelity.sphere_image` (the sphere
  :mod:`sim.world` builds); (ii) - (i) is an optical effect a real camera has too;
* the rendered centroid (:func:`~vispos.studies.render_fidelity.emission_centroid` of the LED's region rendered at
  each factor of :data:`LED_FACTORS` and at :data:`LED_REFERENCE`): rendered minus the reference is the
  renderer's sampling error (what supersampling removes); the reference minus the analytic sphere is what is
  left, the shape of the mesh sphere (counted only for LEDs the reference shows whole, :data:`WHOLE_LED`);
* the pipeline's cluster centre (:func:`vision.overhead.leds.locate_robot` with the shipped calibration, prior
  = the truth) on the clean pair of the pipeline's region of interest, dithered as above, at each of
  :data:`PIPELINE_FACTORS` and at the scenario's settings (with the LED regions);
* the per-frame noise: the std of the pipeline's centres over :data:`NOISE_FRAMES` sensed pairs at the
  scenario's settings.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_px
from sim.regions import LATTICE_TURN, render_with_regions
from sim.render import GREY_WEIGHTS, Layers
from sim.scenario import Scenario
from sim.sensor import CleanFrame, Window, apply_sensor, sense_pair
from sim.testbed import LED_MARGIN_PX, Testbed, onboard_intrinsics
from vision.overhead.calibration import default_calibration
from vision.overhead.leds import LedPipelineConfig, locate_robot, pipeline_roi
from vispos.progress import progress
from vispos.studies.campaign import landmark_trials, overhead_trials
from vispos.studies.landmark_eval import onboard_detector
from vispos.studies.render_fidelity import (
    EDGES,
    clean_effects,
    clean_signal,
    disc_image,
    dither_codes,
    edge_offsets,
    emission_centroid,
    fitted_corners,
    pipeline_corners,
    quantised,
    sheet_outline,
    sphere_image,
)

__all__ = [
    "DITHERS",
    "LANDMARK_SETTINGS",
    "LED_FACTORS",
    "NOISE_FRAMES",
    "LandmarkSetting",
    "renderer_study",
]

DISTANCE_BANDS_M = (1.0, 2.0, 3.0, 4.0, 5.0)
LED_BANDS_DEG = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
DITHERS = 96
NOISE_FRAMES = 20
LED_FACTORS = (1, 2, 4, 6, 8)  # the rendered LED centroid (regions around each LED)
LED_REFERENCE = 16
PIPELINE_FACTORS = (1, 2, 4)  # the pipeline on clean pairs of the whole region of interest
WHOLE_LED = 0.9  # an LED counts as whole when the reference shows this much of its analytic area
LANDMARK_POSES = 36
LED_POSES = 28
QUICK = {"landmark_poses": 12, "led_poses": 14, "dithers": 16, "noise_frames": 10}
MATCH_PX = 3.0  # a pipeline cluster centre within this of an LED's projection is that LED's
MIN_FOUND = 0.5  # a corner needs detections in at least this fraction of the frames of a pose


@dataclass(frozen=True)
class LandmarkSetting:
    """How an on-board frame is rendered: the whole frame at ``supersample`` (regular grid) and, with
    ``region_supersample``, the landmark sheets' regions on that lattice turned by ``turn`` (rad)."""

    name: str
    supersample: int
    region_supersample: int | None = None
    turn: float = LATTICE_TURN

    def describe(self) -> str:
        """One line for the JSON."""
        if self.region_supersample is None:
            return f"whole frame, {self.supersample}x{self.supersample} regular grid"
        return (
            f"frame {self.supersample}x{self.supersample}, sheet regions {self.region_supersample}x"
            f"{self.region_supersample} turned {np.degrees(self.turn):.1f} deg"
        )


REFERENCE = LandmarkSetting("roi16", 1, 16)
FLOOR = LandmarkSetting("roi12", 1, 12)
LANDMARK_SETTINGS: tuple[LandmarkSetting, ...] = (
    *(LandmarkSetting(f"ss{k}", k) for k in (1, 2, 4, 8)),
    *(LandmarkSetting(f"roi{k}", 1, k) for k in (3, 4, 5, 6)),
    LandmarkSetting("roi4_turn26.6", 1, 4, float(np.arctan(0.5))),
    FLOOR,
    REFERENCE,
)


def _stats(values: Any) -> dict[str, float | int]:
    """RMS and max |value| of the finite entries, and how many there are."""
    v = np.abs(np.asarray(values, dtype=float)).ravel()
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"rms_px": float("nan"), "max_px": float("nan"), "n": 0}
    return {"rms_px": round(float(np.sqrt(np.mean(v * v))), 5), "max_px": round(float(v.max()), 5), "n": len(v)}


def _band(value: float, edges: Sequence[float]) -> str:
    k = int(np.clip(np.searchsorted(edges, value, side="right") - 1, 0, len(edges) - 2))
    return f"{edges[k]:g}-{edges[k + 1]:g}"


# ==================================================================================== landmarks
def _render_onboard(tb: Testbed, robot: str, setting: LandmarkSetting) -> Layers:
    rb = tb.world.robots[robot]
    R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
    regions = tb.sheet_regions(robot) if setting.region_supersample is not None else []
    return render_with_regions(
        tb.world.client,
        onboard_intrinsics(tb.scenario, robot),
        R_wc,
        t_wc,
        tb.world.emitters(),
        supersample=setting.supersample,
        regions=regions,
        region_supersample=setting.region_supersample,
        turn=setting.turn,
    )


def _mean_std(runs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation (ddof 1) over runs (r, ...) of the finite values, NaN where fewer than
    :data:`MIN_FOUND` of the runs (or fewer than 2) have one."""
    a = np.array(runs, dtype=float)
    ok = np.isfinite(a)
    n = ok.sum(axis=0)
    v = np.where(ok, a, 0.0)
    mean = v.sum(axis=0) / np.maximum(n, 1)
    var = (np.where(ok, a - mean, 0.0) ** 2).sum(axis=0) / np.maximum(n - 1, 1)
    good = (n >= MIN_FOUND * len(a)) & (n >= 2 if len(a) > 1 else n >= 1)
    return np.where(good, mean, np.nan), np.where(good & (n >= 2), np.sqrt(var), np.nan)


def landmark_pose(
    tb: Testbed,
    robot: str,
    entry: dict[str, Any],
    dithers: np.ndarray,
    noise_frames: int,
    rng: np.random.Generator,
    settings: Sequence[LandmarkSetting] = LANDMARK_SETTINGS,
) -> dict[str, Any]:
    """Everything measured at one landmark pose (module docstring): per setting the edge offsets, ideal and
    pipeline corners and the render time, and the per-frame noise."""
    sc = tb.scenario
    target = int(entry["aid"])
    tb.place(robot, np.asarray(entry["nominal"], dtype=float))
    outline = sheet_outline(tb, robot, target)
    truth = np.stack([inner_frame_corners_px(tb, robot, target), outline.outer])
    detect = onboard_detector(sc, robot)
    effects = clean_effects(sc.onboard_sensor)
    record: dict[str, Any] = {
        "pose": entry["pose"],
        "landmark": target,
        "distance_m": entry["distance_m"],
        "angle_deg": entry["angle_deg"],
        "truth_px": truth,
        "settings": {},
    }
    for setting in settings:
        t0 = time.perf_counter()
        layers = _render_onboard(tb, robot, setting)
        render_s = time.perf_counter() - t0
        grey = layers.reflectance @ GREY_WEIGHTS
        sides, ideal = {}, []
        for k, edge in enumerate(EDGES):
            points, offsets = edge_offsets(grey, outline, edge)
            sides[edge] = [float(np.mean(o)) if len(o) >= 3 else float("nan") for o in offsets]
            ideal.append(fitted_corners(points) - truth[k])
        signal = clean_signal(layers, effects)
        pipeline, _ = _mean_std([pipeline_corners(detect, quantised(signal, d), target) for d in dithers])
        entry_out = {
            "render_s": round(render_s, 4),
            "edge_offset_px": sides,
            "ideal_error_px": np.array(ideal),
            "pipeline_px": pipeline,
            "pipeline_error_px": pipeline - truth,
        }
        if setting is REFERENCE:
            entry_out["undithered_px"] = pipeline_corners(detect, quantised(signal), target)
        record["settings"][setting.name] = entry_out
    layers = tb.onboard_clean(robot)
    frame = CleanFrame(layers.reflectance, layers.emission)
    runs = [pipeline_corners(detect, apply_sensor(frame, sc.onboard_sensor, rng), target) for _ in range(noise_frames)]
    record["noise_std_px"] = _mean_std(runs)[1]
    record["region_px"] = int(sum(w * h for _, _, w, h in tb.sheet_regions(robot)))
    return record


def _landmark_bands(records: list[dict[str, Any]], settings: Sequence[LandmarkSetting]) -> dict[str, Any]:
    """Per distance band, per setting and edge: the statistics of the module docstring, and the aim (the
    renderer's RMS bias below a third of the RMS per-frame noise)."""
    ref, floor = REFERENCE.name, FLOOR.name
    out: dict[str, Any] = {}
    groups = [
        (b, [r for r in records if _band(r["distance_m"], DISTANCE_BANDS_M) == b])
        for b in (f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(DISTANCE_BANDS_M))
    ]
    for band, group in [*groups, ("all", records)]:
        if not group:
            continue
        per_edge: dict[str, Any] = {}
        for k, edge in enumerate(EDGES):
            noise = np.array([r["noise_std_px"][k] for r in group])
            noise_rms = _stats(noise)["rms_px"]
            ref_px = np.array([r["settings"][ref]["pipeline_px"][k] for r in group])
            common: dict[str, Any] = {
                "noise_std": {**_stats(noise), "median_px": round(float(np.nanmedian(noise)), 5)},
                "pipeline_own": _stats([r["settings"][ref]["pipeline_error_px"][k] for r in group]),
                "floor": _stats(np.array([r["settings"][floor]["pipeline_px"][k] for r in group]) - ref_px),
                "quantisation": _stats(np.array([r["settings"][ref]["undithered_px"][k] for r in group]) - ref_px),
                "settings": {},
            }
            for s in settings:
                rows = [r["settings"][s.name] for r in group]
                renderer = np.array([x["pipeline_px"][k] for x in rows]) - ref_px
                ideal = _stats([x["ideal_error_px"][k] for x in rows])
                rend = _stats(renderer)
                with np.errstate(invalid="ignore"):
                    below = np.abs(renderer) < noise / 3.0
                    counted = np.isfinite(renderer) & np.isfinite(noise)
                common["settings"][s.name] = {
                    "total_bias": _stats([x["pipeline_error_px"][k] for x in rows]),
                    "renderer_bias": rend,
                    "edge_offset": _stats([x["edge_offset_px"][edge] for x in rows]),
                    "ideal_corner": ideal,
                    "renderer_below_third_of_noise_pct": round(100.0 * float(below[counted].mean()), 1)
                    if counted.any()
                    else float("nan"),
                    "aim_met": bool(rend["rms_px"] <= noise_rms / 3.0 and ideal["rms_px"] <= noise_rms / 3.0),
                    "render_s_median": round(float(np.median([x["render_s"] for x in rows])), 4),
                }
            per_edge[edge] = common
        out[band] = {
            "poses": len(group),
            "region_px_median": int(np.median([r["region_px"] for r in group])),
            **per_edge,
        }
    return out


# ==================================================================================== LEDs
def _match(centres: Sequence[Sequence[float]], uv: np.ndarray) -> np.ndarray:
    """The pipeline centre nearest each projection (n, 2) within :data:`MATCH_PX` (NaN: none)."""
    out = np.full(uv.shape, np.nan)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    if len(c):
        for i, p in enumerate(uv):
            d = np.linalg.norm(c - p, axis=1)
            if np.isfinite(d).any() and np.nanmin(d) < MATCH_PX:
                out[i] = c[int(np.nanargmin(d))]
    return out


def led_pose(
    tb: Testbed, entry: dict[str, Any], dithers: int, noise_frames: int, rng: np.random.Generator
) -> dict[str, Any]:
    """Everything measured at one overhead pose (module docstring), per LED of the robot."""
    sc = tb.scenario
    robot = sc.robot()
    camera = str(entry["aid"])
    calib = default_calibration(sc.name, camera)
    pose = np.asarray(entry["nominal"], dtype=float)
    tb.place(robot.name, pose)
    roi = pipeline_roi(calib, pose, robot.leds, LedPipelineConfig())
    origin = (0, 0) if roi is None else (roi[0], roi[1])
    body = tb.world.robots[robot.name]
    diameter = robot.leds.diameter
    effects = clean_effects(sc.overhead_sensor)
    base = tb.fisheye(camera)
    project = base.projection.project
    disc = [disc_image(project, base.R_wc, base.t_wc, c, diameter) for c in body.led_positions()]
    sphere = [sphere_image(project, base.R_wc, base.t_wc, c, diameter) for c in body.led_positions()]
    record: dict[str, Any] = {
        "pose": entry["pose"],
        "camera": camera,
        "off_axis_deg": entry["off_axis_deg"],
        "roi": roi,
        "disc_px": np.array([c for _, c in disc]),
        "sphere_px": np.array([c for _, c in sphere]),
        "sphere_area_px": np.array([a for a, _ in sphere]),
        "rendered_px": {},
        "seen_px": {},
        "pipeline_px": {},
    }
    tb.leds(robot.name, True)
    for k in (*LED_FACTORS, LED_REFERENCE):
        fe = tb.fisheye(camera, supersample=k)
        centres, seen = np.full((4, 2), np.nan), np.zeros(4)
        for i, (c, sid) in enumerate(zip(body.led_positions(), body.led_seg_ids, strict=True)):
            region = fe.sphere_region(c, diameter, LED_MARGIN_PX)
            if region is None:
                continue
            layers = fe.render(tb.world.client, tb.world.emitters(), roi=region)
            seen[i] = float(np.count_nonzero(layers.seg == sid)) / k**2
            found = emission_centroid(layers.emission, layers.seg, sid, k, (region[0], region[1]))
            if found is not None:
                centres[i] = found
        record["rendered_px"][str(k)], record["seen_px"][str(k)] = centres, seen

    def pair(fe: Any, plain: bool) -> tuple[Layers, Layers, np.ndarray]:
        def clean() -> Layers:
            return fe.render(tb.world.client, tb.world.emitters(), roi=roi) if plain else tb.overhead_clean(fe, roi)

        tb.leds(robot.name, True)
        on = clean()
        truth = [t for t in tb.led_truth(fe, on) if t.robot == robot.name]
        tb.leds(robot.name, False)
        return on, clean(), np.array([[t.u, t.v] for t in truth])

    for key, fe, plain in [
        *((str(k), tb.fisheye(camera, supersample=k), True) for k in PIPELINE_FACTORS),
        ("scenario", base, False),
    ]:
        on, off, uv = pair(fe, plain)
        s_on, s_off = clean_signal(on, effects), clean_signal(off, effects)
        runs = []
        for _ in range(dithers):
            d_on, d_off = dither_codes(rng, 2, s_on.shape)
            res = locate_robot(quantised(s_on, d_on), quantised(s_off, d_off), calib, robot.leds, prior=pose, roi=roi)
            runs.append(_match(res.diagnostics.get("centres_raw") or [], uv))
        record["pipeline_px"][key] = _mean_std(runs)[0]
    record["truth_px"] = uv
    on, off, _ = pair(base, False)
    window = None if roi is None else Window(roi[0], roi[1], *base.spec.resolution)
    runs = []
    for _ in range(noise_frames):
        img_on, img_off = sense_pair(
            CleanFrame(on.reflectance, on.emission),
            CleanFrame(off.reflectance, off.emission),
            sc.overhead_sensor,
            rng,
            window,
        )
        res = locate_robot(img_on, img_off, calib, robot.leds, prior=pose, roi=roi)
        runs.append(_match(res.diagnostics.get("centres_raw") or [], uv))
    record["noise_std_px"] = _mean_std(runs)[1]
    record["origin"] = origin
    return record


def _led_bands(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Per camera and off-axis band: the optical offsets, the renderer's sampling error per factor, the shape
    residual, the pipeline's offsets per factor and the per-frame noise (module docstring). Renderer figures
    count only the LEDs the reference render shows whole (:data:`WHOLE_LED`)."""
    ref = str(LED_REFERENCE)
    out: dict[str, Any] = {}
    labels = [f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(LED_BANDS_DEG)]
    for camera in sorted({r["camera"] for r in records}):
        mine = [r for r in records if r["camera"] == camera]
        bands: dict[str, Any] = {}
        for band in [*labels, "all"]:
            group = mine if band == "all" else [r for r in mine if _band(r["off_axis_deg"], LED_BANDS_DEG) == band]
            if not group:
                continue
            whole = np.concatenate([r["seen_px"][ref] >= WHOLE_LED * r["sphere_area_px"] for r in group])

            def cat(key: str, sub: str | None = None, group: list = group) -> np.ndarray:
                return np.concatenate([r[key] if sub is None else r[key][sub] for r in group])

            noise = cat("noise_std_px")
            noise_rms = _stats(noise)["rms_px"]
            rendered_ref = cat("rendered_px", ref)
            sampling = {}
            for k in LED_FACTORS:
                err = _stats((cat("rendered_px", str(k)) - rendered_ref)[whole])
                sampling[str(k)] = {**err, "aim_met": bool(err["rms_px"] <= noise_rms / 3.0)}
            bands[band] = {
                "poses": len(group),
                "leds_whole": int(whole.sum()),
                "led_area_median_px": round(float(np.median(cat("sphere_area_px"))), 3),
                "noise_std": {**_stats(noise), "median_px": round(float(np.nanmedian(noise)), 5)},
                "disc_minus_centre": _stats(cat("disc_px") - cat("truth_px")),
                "sphere_minus_centre": _stats(cat("sphere_px") - cat("truth_px")),
                "sphere_minus_disc": _stats(cat("sphere_px") - cat("disc_px")),
                "renderer_sampling": sampling,
                "rendered_ref_minus_sphere": _stats((rendered_ref - cat("sphere_px"))[whole]),
                "rendered_ref_minus_disc": _stats((rendered_ref - cat("disc_px"))[whole]),
                "pipeline_minus_centre": {
                    key: _stats(cat("pipeline_px", key) - cat("truth_px")) for key in group[0]["pipeline_px"]
                },
                "pipeline_minus_rendered_ref": {
                    key: _stats((cat("pipeline_px", key) - rendered_ref)[whole]) for key in group[0]["pipeline_px"]
                },
            }
        out[camera] = bands
    return out


# ==================================================================================== study
def renderer_study(
    scenario: Scenario,
    *,
    seed: int = 0,
    landmark_poses: int = LANDMARK_POSES,
    led_poses: int = LED_POSES,
    dithers: int = DITHERS,
    noise_frames: int = NOISE_FRAMES,
) -> dict[str, Any]:
    """Run the study (module docstring); returns the JSON-ready result."""
    for name, value, low in (
        ("--landmark-poses", landmark_poses, 1),
        ("--led-poses", led_poses, 0),
        ("dithers", dithers, 1),
        ("noise frames", noise_frames, 3),
    ):
        if value < low:
            raise ValueError(f"{name} must be >= {low}, got {value}")
    seq = np.random.SeedSequence(seed)
    design, draw = (np.random.default_rng(s) for s in seq.spawn(2))
    robot = scenario.robot()
    K = onboard_intrinsics(scenario, robot.name)
    landmark_entries = landmark_trials.design_poses(scenario, landmark_poses, design)
    led_entries = overhead_trials.design_poses(scenario, led_poses, design) if led_poses else []
    lm_dithers = dither_codes(draw, dithers, (K.height, K.width, 3))
    with Testbed(scenario) as tb:
        home = tb.world.robots[robot.name].pose.copy()
        lm_records = [
            landmark_pose(tb, robot.name, e, lm_dithers, noise_frames, draw)
            for e in progress(landmark_entries, desc="renderer study: landmarks", unit="pose")
        ]
        led_records = [
            led_pose(tb, e, max(dithers // 2, 1), noise_frames, draw)
            for e in progress(led_entries, desc="renderer study: LEDs", unit="pose")
        ]
        tb.place(robot.name, home)
    cam = robot.camera
    return {
        "scenario": scenario.source,
        "seed": seed,
        "method": {
            "dithers": dithers,
            "noise_frames": noise_frames,
            "reference": REFERENCE.name,
            "floor": f"{FLOOR.name} - {REFERENCE.name}",
            "lattice_turn_deg": round(np.degrees(LATTICE_TURN), 4),
            "clean_sensor": "optical blur and exposure only (no illumination, vignetting, noise)",
        },
        "landmarks": {
            "robot": robot.name,
            "camera": {"supersample": cam.supersample, "landmark_supersample": cam.landmark_supersample},
            "settings": {s.name: s.describe() for s in LANDMARK_SETTINGS},
            "bands": _landmark_bands(lm_records, LANDMARK_SETTINGS),
            "poses": lm_records,
        },
        "leds": {
            "factors": list(LED_FACTORS),
            "reference": LED_REFERENCE,
            "pipeline_factors": list(PIPELINE_FACTORS),
            "led_supersample": {c.name: c.led_supersample for c in scenario.cameras},
            "bands": _led_bands(led_records) if led_records else {},
            "poses": led_records,
        },
    }
