"""What a design run writes besides its figures (:mod:`vispos.report.design`): the designed scenario as TOML, the
layouts' records, the comparison table and the run's one-line notes.

The TOML is the input scenario's own text with its ``[[cameras]]`` and ``[[landmarks]]`` entries replaced by the
layout's (everything else -- comments, the room, the robots, the tolerances -- kept as written), so that
``vispos scenario check`` judges it like any other scenario; :func:`designed_toml` reads it back to be sure.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from sim.scenario import Scenario, loads_scenario
from sim.scenario.faces import face_of
from sim.scenario.model import Landmark, OverheadCamera
from vispos.studies.design.space import Layout

__all__ = ["designed_toml", "layout_records", "note_lines", "table_lines"]

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]\s]+)\s*\]\]?\s*(#.*)?$")


def _num(v: float) -> str:
    return repr(round(float(v), 6) + 0.0)


def _vec(values: Sequence[float]) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _camera_block(cam: OverheadCamera) -> str:
    lens = cam.lens
    k = f", k = {_vec(lens.k)}" if lens.model == "kannala_brandt" else ""
    return "\n".join(
        [
            "[[cameras]]",
            f'name = "{cam.name}"',
            f"position = {_vec(cam.position)}",
            f"yaw_deg = {_num(math.degrees(cam.yaw))}",
            f"tilt_deg = {_num(math.degrees(cam.tilt))}",
            f"tilt_azimuth_deg = {_num(math.degrees(cam.tilt_azimuth))}",
            f"resolution = [{cam.resolution[0]}, {cam.resolution[1]}]",
            f"ccd_size_mm = {_vec([1e3 * v for v in cam.ccd_size])}",
            f"supersample = {cam.supersample}",
            f"led_supersample = {cam.led_supersample}",
            f"principal_offset_px = {_vec(cam.principal_offset_px)}",
            f'lens = {{ model = "{lens.model}", focal_mm = {_num(1e3 * lens.focal)}, '
            f"fov_deg = {_num(math.degrees(lens.fov))}{k} }}",
        ]
    )


def _landmark_block(lm: Landmark) -> str:
    return "\n".join(
        [
            "[[landmarks]]",
            f"id = {lm.id}",
            f"position = {_vec(lm.position[:2])}",
            f"height = {_num(lm.position[2])}",
            f"normal_deg = {_num(math.degrees(lm.normal))}",
            f"size = {_vec(lm.size)}",
        ]
    )


def designed_toml(text: str, source: str, layout: Layout, note: str) -> tuple[str, Scenario]:
    """The input scenario ``text`` with ``layout``'s cameras and landmarks (module docstring), headed by the comment
    ``note``, and the scenario it loads as. ValueError when the input gives tolerances per camera or landmark (they
    would name items the design replaces) or the result does not load (with the loader's reason)."""
    lines = text.splitlines()
    kept: list[str] = []
    slots: dict[str, int] = {}
    section = ""
    for line in lines:
        m = _HEADER.match(line)
        if m:
            section = m.group(1)
            root = section.split(".")[0]
            parts = section.split(".")
            if len(parts) == 3 and parts[0] == "tolerances" and parts[1] in ("cameras", "lens", "landmarks"):
                raise ValueError(
                    f"{source}: [{section}]: tolerances given per camera or landmark name items the design replaces; "
                    "give them for the whole table"
                )
            if root in ("cameras", "landmarks"):
                slots.setdefault(root, len(kept))
                continue
        if section.split(".")[0] in ("cameras", "landmarks"):
            continue
        kept.append(line)
    blocks = {
        "cameras": "\n\n".join(_camera_block(c) for c in layout.cameras),
        "landmarks": "\n\n".join(_landmark_block(lm) for lm in layout.landmarks),
    }
    order = sorted(blocks, key=lambda k: slots.get(k, len(kept) + (k == "landmarks")))
    for key in reversed(order):
        at = slots.get(key, len(kept))
        if blocks[key]:
            kept[at:at] = [*blocks[key].splitlines(), ""]
    out = "\n".join([f"# {note}", *kept]).rstrip() + "\n"
    return out, loads_scenario(out, source)


def _landmark_record(scenario: Scenario, lm: Landmark) -> dict[str, Any]:
    """A landmark's id, ``position_m``, ``normal_rad``, the name of the face it hangs on in ``scenario`` and
    ``on_obstacle``, whether that face is an obstacle's."""
    face = face_of(scenario.room, scenario.obstacles, lm.position, lm.normal)
    return {
        "id": lm.id,
        "position_m": list(lm.position),
        "normal_rad": lm.normal,
        "face": None if face is None else face.name,
        "on_obstacle": face is not None and face.obstacle is not None,
    }


def layout_records(layout: Layout, scenario: Scenario) -> dict[str, Any]:
    """JSON-ready cameras (name, position_m, yaw_rad, lens model) and landmarks (:func:`_landmark_record`: where
    each hangs among ``scenario``'s faces)."""
    return {
        "cameras": [
            {"name": c.name, "position_m": list(c.position), "yaw_rad": c.yaw, "lens": c.lens.model, "catalogue": k}
            for c, k in zip(layout.cameras, layout.lenses, strict=True)
        ],
        "landmarks": [_landmark_record(scenario, lm) for lm in layout.landmarks],
    }


def table_lines(
    coverage: Mapping[str, float | None], mission: Mapping[str, float | None], mean: Mapping[str, float | None]
) -> list[str]:
    """The comparison table as text lines: layout, coverage (%), the scenario's mission cost (s) and the mean cost
    (s) over all the missions (:func:`vispos.studies.design.mission.mission_objective`)."""
    rows = [f"{'layout':<12} {'coverage':>9} {'mission cost':>13} {'mean of missions':>17}"]
    for key in ("scenario", "grid", "random_best", "designed"):
        cov, cost, avg = coverage.get(key), mission.get(key), mean.get(key)
        c = "-" if cov is None else f"{100 * cov:8.2f}%"
        m = "-" if cost is None else f"{cost:11.2f} s"
        a = "-" if avg is None else f"{avg:15.2f} s"
        rows.append(f"{key:<12} {c:>9} {m:>13} {a:>17}")
    return rows


def note_lines(record: dict[str, Any]) -> list[str]:
    """One line each for the search, the validation's rendered fixes and the execution of ``design.json``'s
    ``record`` (the last two when they ran)."""
    main, validation = record["search"], record["validation"]
    lines = [
        f"search: {main['evaluations']} layouts in {main['wall_s']:.1f} s ({main['layouts_per_min']:.0f}/min, "
        f"stopped: {main['stopped']}); designed scenario {record['scenario_file']}"
    ]
    if validation.get("inside95"):
        v = validation["inside95"]
        lines.append(
            f"validation: truth inside the predicted 95 % ellipse at {100 * v['fraction']:.1f} % of {v['n']} fixes "
            f"(Clopper-Pearson [{v['cp95'][0]:.3f}, {v['cp95'][1]:.3f}]), area ratio {validation['area_ratio']:.2f}"
        )
    ex = validation.get("execution")
    if ex and ex["runs"]:
        lines.append(
            f"execution: the designed mission's plan ({ex['plan']['cost_s']:.2f} s) under C_max in "
            f"{ex['runs_under_cmax']} of {ex['runs']} closed-loop runs, largest executed area "
            f"{ex['max_area95_cm2']:.1f} cm^2, truth inside 95 % at {100 * ex['inside95']['fraction']:.1f} % of "
            f"{ex['inside95']['n']} path samples"
        )
    elif ex:
        lines.append(f"execution: no plan of the designed mission ({ex['plan']['reason']})")
    return lines
