"""``vispos scenario check FILE [--json]``: validate a scenario file and describe it (tolerances included);
``vispos scenario draw [--scenario F] --seed S --index K [--json]``: the build errors of one installation
drawn from its tolerances (``docs/tolerances.md``).

Exit codes: 0 valid (summary or JSON on stdout); 2 invalid or unreadable (``error: ...`` on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from sim.scenario import (
    Installation,
    draw_installation,
    scenario_summary_text,
    scenario_to_dict,
)
from vispos.files import read_scenario

__all__ = ["add_parser", "check_command", "draw_command", "installation_text"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``scenario check FILE [--json]`` on an argparse ``subparsers`` object.

    The leaf parser sets ``func``: ``args.func(args)`` runs the check and returns the exit code.
    """
    scenario = subparsers.add_parser("scenario", description="Work with scenario files (TOML).")
    actions = scenario.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    check = actions.add_parser(
        "check",
        help="validate a scenario file and print a summary",
        description="Validate a scenario TOML file; print a summary (or JSON).",
    )
    check.add_argument("file", metavar="FILE", help="scenario TOML file")
    check.add_argument("--json", action="store_true", help="print the scenario as JSON (SI units, angles in rad)")
    check.set_defaults(func=check_command)
    draw = actions.add_parser(
        "draw",
        help="draw one installation from a scenario's tolerances",
        description="Draw installation K of seed S from a scenario's [tolerances] and "
        "print its build errors (deviations from the design).",
    )
    draw.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML (default: the embedded lab)")
    draw.add_argument("--seed", type=int, required=True, metavar="S", help="installation seed (>= 0)")
    draw.add_argument("--index", type=int, required=True, metavar="K", help="installation index (>= 0)")
    draw.add_argument(
        "--json", action="store_true", help="print the installation as JSON (SI units named in the keys, angles in rad)"
    )
    draw.set_defaults(func=draw_command)
    return scenario


def check_command(args: argparse.Namespace) -> int:
    """Handler of ``scenario check``: 0 when the file is valid, 2 (message on stderr) otherwise."""
    scenario = read_scenario(args.file)
    if scenario is None:
        return 2
    if args.json:
        print(json.dumps(scenario_to_dict(scenario), indent=2))
    else:
        print(scenario_summary_text(scenario))
    return 0


def _signed(values: list[float], scale: float, unit: str) -> str:
    return ", ".join(f"{v * scale:+.3g}" for v in values) + f" {unit}"


def installation_text(inst: Installation) -> str:
    """The deviations of an installation in human units (cm, deg, %, px), one line per item."""
    deg = 180.0 / math.pi
    dev = inst.deviations
    lines = [
        f"installation {inst.index} of seed {inst.seed} of scenario {inst.nominal.name!r} "
        f"({inst.nominal.source}): build errors (truncated at {inst.nominal.tolerances.truncation_sigma:g} "
        f"sigma)"
    ]
    for name, d in dev["cameras"].items():
        lines.append(
            f"  camera {name}: position {_signed(d['position_m'], 100.0, 'cm')}; yaw "
            f"{_signed([d['yaw_rad']], deg, 'deg')}; tilt {_signed(d['tilt_rad'], deg, 'deg')} "
            f"(towards x, y); focal {_signed([d['focal_rel']], 100.0, '%')}; principal point "
            f"{_signed(d['principal_px'], 1.0, 'px')}"
        )
    for lid, d in dev["landmarks"].items():
        lines.append(
            f"  landmark {lid}: along its wall {_signed([d['along_wall_m']], 100.0, 'cm')}; vertical "
            f"{_signed([d['vertical_m']], 100.0, 'cm')}; yaw {_signed([d['yaw_rad']], deg, 'deg')}"
        )
    for name, d in dev["robots"].items():
        leds = "; ".join(_signed(o, 100.0, "cm") for o in d["led_offsets_m"])
        lines.append(
            f"  robot {name}: camera pitch {_signed([d['camera_pitch_rad']], deg, 'deg')}, yaw "
            f"{_signed([d['camera_yaw_rad']], deg, 'deg')}; LEDs (x, y) {leds}"
        )
    return "\n".join(lines)


def draw_command(args: argparse.Namespace) -> int:
    """Handler of ``scenario draw``: print installation ``--index`` of ``--seed`` (text or JSON)."""
    scenario = read_scenario(args.scenario)
    if scenario is None:
        return 2
    inst = draw_installation(scenario, args.seed, args.index)
    print(json.dumps(inst.to_dict(), indent=2) if args.json else installation_text(inst))
    return 0
