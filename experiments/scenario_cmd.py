"""``vispos scenario check FILE [--json]``: validate a scenario file and describe it.

Exit codes: 0 valid (summary or JSON on stdout); 2 invalid or unreadable (``error: ...`` on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from sim.scenario import Scenario, ScenarioError, load_scenario, scenario_summary_text, scenario_to_dict

__all__ = ["add_parser", "check_command"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``scenario check FILE [--json]`` on an argparse ``subparsers`` object.

    The leaf parser sets ``func``: ``args.func(args)`` runs the check and returns the exit code.
    """
    scenario = subparsers.add_parser("scenario", help="work with scenario files",
                                     description="Work with scenario files (TOML).")
    actions = scenario.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    check = actions.add_parser("check", help="validate a scenario file and print a summary",
                               description="Validate a scenario TOML file; print a summary (or JSON).")
    check.add_argument("file", metavar="FILE", help="scenario TOML file")
    check.add_argument("--json", action="store_true",
                       help="print the scenario as JSON (SI units, angles in rad)")
    check.set_defaults(func=check_command)
    return scenario


def read_scenario(path: str | None) -> Scenario | None:
    """Load a scenario for a command; on a bad or unreadable file print ``error: ...`` to stderr and
    return None (the command then exits 2)."""
    try:
        return load_scenario(path)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
    except OSError as exc:
        print(f"error: {path}: cannot read file: {exc.strerror or exc}", file=sys.stderr)
    return None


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
