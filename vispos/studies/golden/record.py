"""``vispos frames record``: render a golden set -- frames, ground truth, the pipelines' outputs -- into a folder.

The set (``docs/golden-frames.md``), for a scenario's first robot, all from one seed:

* overhead: for every overhead camera and off-axis band (:data:`~vispos.studies.golden.frames.OVERHEAD_BANDS_DEG`),
  ``poses`` free poses in the band (uniform position and heading, clear of the other robots at their start
  poses), each with a noisy prior (:data:`vispos.studies.overhead_eval.PRIOR_SIGMA`) and the region of interest the
  LED pipeline asks for around it (:func:`vision.overhead.leds.pipeline_roi`); the sensed LEDs-on / LEDs-off
  pair of that region;
* on-board: ``poses`` views per band of camera distance x angle off the landmark's normal
  (:data:`~vispos.studies.golden.frames.ONBOARD_DISTANCE_BANDS_M` x ``ONBOARD_ANGLE_BANDS_DEG``), the robot facing
  a landmark (:func:`vispos.studies.landmark_eval.sample_poses`, free and with a clear line of sight);
* adversarial, derived from the first frames: the first overhead pair with ON and OFF swapped and a pair of
  uniform noise of its size, the first on-board view with its landmark turned by 90 deg.

Then the paper's pipelines run on every frame (:class:`~vispos.studies.golden.pipelines.OurPipelines`) and the
folder is written: the PNGs, ``scenario.toml`` and, last, ``manifest.json`` (:mod:`~vispos.studies.golden.manifest`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import default_scenario_path, loads_scenario
from vision.atomic import write_files_atomically
from vispos.files import encode_png, json_bytes
from vispos.progress import progress
from vispos.studies.golden import frames as gf
from vispos.studies.golden.manifest import FORMAT, FORMAT_VERSION, MANIFEST, SCENARIO_FILE, package_versions, sha256
from vispos.studies.golden.pipelines import LED_CONFIG, Contexts, OurPipelines, run_detector

__all__ = ["record_set"]

MAX_DRAWS = 20_000


def _check_out(out: Path, force: bool) -> None:
    """``out`` must be missing, empty, or (with ``force``) a golden set, whose PNGs are then removed."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: a file of that name exists; give a folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not (out / MANIFEST).is_file():
        raise ValueError(f"--out {out}: the folder is not empty and holds no golden set; give a new folder")
    if not force:
        raise ValueError(f"--out {out} holds a golden set already; give --force to record it again")
    for png in out.glob("*.png"):
        png.unlink()


def _band_pose(testbed: Any, camera: Any, robot: Any, band: tuple[float, float], rng: np.random.Generator) -> Any:
    """A free pose of ``robot`` whose centre is in the off-axis ``band`` (deg) of ``camera``."""
    from sim.placement import off_axis_angle
    from vispos.studies.overhead_eval import random_poses

    lo, hi = band
    for _ in range(MAX_DRAWS):
        pose = random_poses(testbed, camera.name, 1, rng, robot.name, max_off_axis_deg=hi)[0]
        if math.degrees(float(off_axis_angle(camera, pose[:2], robot.leds.height))) >= lo:
            return pose
    raise ValueError(f"no free pose {lo:g}-{hi:g} deg off the axis of camera {camera.name!r} in {MAX_DRAWS} draws")


def _rounded(values: Any, digits: int = 9) -> list[float]:
    return [round(float(v), digits) for v in values]


def _overhead_frames(testbed: Any, state: gf.StartState, poses: int, rng: np.random.Generator) -> list[dict]:
    from sim.placement import off_axis_angle
    from vision.overhead.leds import pipeline_roi
    from vispos.files import load_calibration
    from vispos.studies.overhead_eval import PRIOR_SIGMA, sample_prior

    scenario = testbed.scenario
    robot = scenario.robots[0]
    entries = []
    for cam in scenario.cameras:
        calib = load_calibration(scenario, cam.name, None)
        for lo, hi in gf.OVERHEAD_BANDS_DEG:
            for k in range(poses):
                roi = None
                while roi is None:  # a prior whose LED rectangle leaves the image has no region of interest
                    gf.restore(testbed, state)
                    pose = _band_pose(testbed, cam, robot, (lo, hi), rng)
                    prior = sample_prior(pose, rng, PRIOR_SIGMA)
                    roi = pipeline_roi(calib, prior, robot.leds, LED_CONFIG)
                entries.append(
                    {
                        "id": f"overhead-{cam.name}-{lo:02.0f}-{hi:02.0f}deg-{k}",
                        "kind": "overhead",
                        "case": "nominal",
                        "band": {"off_axis_deg": [lo, hi]},
                        "recipe": {
                            "render": {
                                "camera": cam.name,
                                "robot": robot.name,
                                "pose": _rounded(pose),
                                "seed": int(rng.integers(2**63)),
                                "roi": list(roi),
                            }
                        },
                        "inputs": {"camera": cam.name, "robot": robot.name, "prior": _rounded(prior), "roi": list(roi)},
                        "truth": {
                            "off_axis_deg": round(
                                math.degrees(float(off_axis_angle(cam, pose[:2], robot.leds.height))), 3
                            )
                        },
                    }
                )
    return entries


def _onboard_frames(testbed: Any, state: gf.StartState, poses: int, rng: np.random.Generator) -> list[dict]:
    from vispos.studies.landmark_eval import other_outlines, sample_poses

    scenario = testbed.scenario
    robot = scenario.robots[0]
    edges_m, edges_deg = gf.ONBOARD_DISTANCE_BANDS_M, gf.ONBOARD_ANGLE_BANDS_DEG
    strata, angle_strata = len(edges_m) - 1, len(edges_deg) - 1
    gf.restore(testbed, state)
    samples = sample_poses(
        scenario,
        robot,
        poses * strata * angle_strata,
        rng,
        dist_range=(edges_m[0], edges_m[-1]),
        max_angle_deg=edges_deg[-1],
        others=other_outlines(testbed, robot.name),
        strata=strata,
        angle_strata=angle_strata,
    )
    entries = []
    for k, s in enumerate(samples):
        d, a = k % strata, (k // strata) % angle_strata
        band = {"distance_m": [edges_m[d], edges_m[d + 1]], "angle_deg": [edges_deg[a], edges_deg[a + 1]]}
        entries.append(
            {
                "id": f"onboard-{edges_m[d]:.0f}-{edges_m[d + 1]:.0f}m-"
                f"{edges_deg[a]:02.0f}-{edges_deg[a + 1]:02.0f}deg-{k // (strata * angle_strata)}",
                "kind": "onboard",
                "case": "nominal",
                "band": band,
                "recipe": {"render": {"robot": robot.name, "pose": _rounded(s.pose), "seed": int(s.seed)}},
                "inputs": {"robot": robot.name},
                "truth": {
                    "landmark": int(s.landmark),
                    "distance_m": round(s.distance_m, 6),
                    "angle_deg": round(s.angle_deg, 6),
                },
            }
        )
    return entries


def _render(testbed: Any, state: gf.StartState, entry: dict) -> dict[str, np.ndarray]:
    """Render a nominal frame of :func:`_overhead_frames` / :func:`_onboard_frames`: its images; its ground truth
    is added to ``entry["truth"]``."""
    from sim.landmarks import inner_frame_corners_px

    r = entry["recipe"]["render"]
    if entry["kind"] == "overhead":
        pair = gf.render_pair(testbed, state, r["camera"], r["robot"], r["pose"], r["seed"], r["roi"])
        leds = [t for t in pair.leds if t.robot == r["robot"]]
        entry["truth"] = {
            "pose": r["pose"],
            "refuse": False,
            "points_px": [[round(t.u, 6), round(t.v, 6)] if t.visible else None for t in leds],
            "leds_visible": sum(t.visible for t in leds),
            **entry["truth"],
        }
        return {"on": pair.on, "off": pair.off}
    image, quads = gf.render_view(testbed, state, r["robot"], r["pose"], r["seed"])
    corners = inner_frame_corners_px(testbed, r["robot"], entry["truth"]["landmark"])
    entry["truth"] = {
        "pose": r["pose"],
        "refuse": False,
        "points_px": [[round(float(u), 6), round(float(v), 6)] for u, v in corners],
        "in_view": [int(q.id) for q in quads if q.pixels > 0],
        **entry["truth"],
    }
    return {"frame": image}


def _derived(source: dict, case: str, transform: str, seed: int) -> dict:
    truth = dict(source["truth"], refuse=True)
    return {
        "id": f"{source['kind']}-{case}",
        "kind": source["kind"],
        "case": case,
        "band": source["band"],
        "recipe": {"derive": {"from": source["id"], "transform": transform, "seed": seed}},
        "inputs": source["inputs"],
        "truth": truth,
    }


def record_set(
    scenario_path: str | None,
    out: str | Path,
    *,
    name: str = "default",
    poses: int = 1,
    seed: int = 0,
    force: bool = False,
) -> dict[str, Any]:
    """Render and write the golden set (module docstring) of the scenario at ``scenario_path`` (None: the
    embedded default) into folder ``out``; returns ``{"out", "set", "frames", "files", "bytes"}``. ValueError for a
    bad argument or an ``out`` that is not empty (with ``force``: one that holds a set is recorded again)."""
    from sim.testbed import Testbed

    if poses < 1:
        raise ValueError(f"--poses must be a positive integer, got {poses}")
    if seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed}")
    out = Path(out)
    path = default_scenario_path() if scenario_path is None else Path(scenario_path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file") from None
    scenario = loads_scenario(text, str(path))
    _check_out(out, force)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    entries: list[dict[str, Any]] = []
    images: dict[str, dict[str, np.ndarray]] = {}
    with Testbed(scenario) as testbed:
        state = gf.start_state(testbed)
        nominal = _overhead_frames(testbed, state, poses, rng) + _onboard_frames(testbed, state, poses, rng)
        for entry in progress(nominal, desc="frames record: render", unit="frame"):
            images[entry["id"]] = _render(testbed, state, entry)
            entries.append(entry)
    first = {kind: next(e for e in entries if e["kind"] == kind) for kind in ("overhead", "onboard")}
    for source, case, transform in (
        (first["overhead"], "swapped", "swap"),
        (first["overhead"], "noise", "noise"),
        (first["onboard"], "turned_90", "turn_90"),
    ):
        entry = _derived(source, case, transform, int(rng.integers(2**63)))
        images[entry["id"]] = gf.derive(
            transform, images[source["id"]], source["truth"], entry["recipe"]["derive"]["seed"]
        )
        entries.append(entry)

    contexts, ours = Contexts(scenario), OurPipelines()
    files: list[tuple[Path, bytes]] = []
    checksums: dict[str, str] = {}
    for entry in progress(entries, desc="frames record: pipelines", unit="frame"):
        imgs = images[entry["id"]]
        entry["outputs"] = run_detector(
            ours, entry["kind"], imgs, contexts(entry["id"], entry["kind"], entry["inputs"])
        )
        derive = entry["recipe"].get("derive")
        if derive is not None and derive["transform"] == "swap":  # the source's files, exchanged
            source = next(e for e in entries if e["id"] == derive["from"])
            entry["files"] = {"on": source["files"]["off"], "off": source["files"]["on"]}
            continue
        entry["files"] = {}
        for key, image in imgs.items():
            file = f"{entry['id']}.png" if key == "frame" else f"{entry['id']}_{key}.png"
            data = encode_png(image)
            entry["files"][key] = file
            checksums[file] = sha256(data)
            files.append((out / file, data))
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "set": name,
        "seed": int(seed),
        "poses_per_band": int(poses),
        "scenario": {
            "file": SCENARIO_FILE,
            "name": scenario.name,
            "source": "embedded" if scenario_path is None else str(path),
            "sha256": sha256(raw),
        },
        "packages": package_versions(),
        "checksums": checksums,
        "frames": entries,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_files_atomically([*files, (out / SCENARIO_FILE, raw), (out / MANIFEST, json_bytes(manifest))])
    return {
        "out": str(out),
        "set": name,
        "frames": len(entries),
        "files": len(files),
        "bytes": sum(len(data) for _, data in files) + len(raw),
    }
