"""The ``vispos`` command line (console script ``vispos = experiments.cli:main``; also ``python -m experiments``).

Each command lives in its own module with an ``add_parser(subparsers)`` function that registers its
sub-parser(s); every leaf parser sets ``func`` to a handler ``handler(args) -> int`` (the exit code).
To add a command, append its module to :data:`COMMAND_MODULES`.

Exit codes: 0 success; 2 a usage error or a handled failure (``error: <message>`` on stderr, one line,
no traceback) -- argparse errors, and any ``ScenarioError``, ``ValueError``, ``KeyError`` or ``OSError``
raised by a handler; 130 interrupted (Ctrl-C). ``vispos -v ...`` also prints the traceback of a handled
failure, for debugging. Any other exception is a bug and propagates with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys
import tomllib
import traceback
from pathlib import Path
from types import ModuleType

from sim.scenario import ScenarioError

__all__ = ["COMMAND_MODULES", "build_parser", "main", "version"]

COMMAND_MODULES: tuple[str, ...] = (
    "experiments.scenario_cmd",
    "experiments.render_cmd",
    "experiments.bench_cmd",
    "experiments.reproduce_cmd",
    "experiments.detect_cmd",
    "experiments.detect_landmark_cmd",
    "experiments.landmarks_cmd",
    "experiments.calibrate_cmd",
    "experiments.validate_cmd",
    "experiments.plan_cmd",
    "experiments.agent_cmd",
    "experiments.negotiate_cmd",
    "experiments.renderer_study",
)
"""Command modules, in the order their commands are listed by ``vispos --help``."""

HANDLED_ERRORS = (ScenarioError, ValueError, KeyError, OSError)
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


def version() -> str:
    """The installed distribution's version, or the one in the source tree's pyproject.toml."""
    try:
        return importlib.metadata.version("vispos")
    except importlib.metadata.PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        return str(tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "unknown"


def _modules() -> list[ModuleType]:
    return [importlib.import_module(name) for name in COMMAND_MODULES]


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every command of :data:`COMMAND_MODULES` registered."""
    parser = argparse.ArgumentParser(
        prog="vispos",
        description="Testbed for vision-based mobile-robot positioning (Skrzypczyński, 'Uncertainty models "
        "of vision sensors in mobile robot positioning'): rendered fish-eye and on-board cameras, "
        "image pipelines and their uncertainty models.",
        epilog="Units: metres and radians unless an option says otherwise. Exit codes: 0 ok, 2 error, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="show the traceback of an error (give it before the command: vispos -v render ...)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _modules():
        module.add_parser(sub)
    return parser


def _message(exc: BaseException) -> str:
    """One line describing a handled error."""
    if isinstance(exc, KeyError) and exc.args:
        text = str(exc.args[0])  # str(KeyError) would add quotes
    elif isinstance(exc, OSError) and exc.strerror:
        name = exc.filename if exc.filename is not None else ""
        text = f"{name}: {exc.strerror}" if name != "" else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())  # keep it on one line


def main(argv: list[str] | None = None) -> int:
    """Run the ``vispos`` command line on ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors: keep main() returning
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_ERROR)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except HANDLED_ERRORS as exc:
        if args.verbose:
            traceback.print_exc(file=sys.stderr)
        print(f"error: {_message(exc)}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
