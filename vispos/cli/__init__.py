"""The ``vispos`` command line (console script ``vispos = vispos.cli:main``; also ``python -m vispos``).

Each command lives in its own module with an ``add_parser(subparsers)`` function that registers its
sub-parser(s); every leaf parser sets ``func`` to a handler ``handler(args) -> int`` (the exit code).
To add a command, add it and its module to :data:`COMMANDS`.

Exit codes: 0 success; 2 a usage error or a handled failure (``error: <message>`` on stderr, one line,
no traceback) -- argparse errors, and any ``ScenarioError``, ``ValueError``, ``KeyError`` or ``OSError``
raised by a handler; 130 interrupted (Ctrl-C). ``vispos -v ...`` also prints the traceback of a handled
failure, for debugging. Any other exception is a bug and propagates with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Callable
from typing import Any

from sim.scenario import ScenarioError
from vispos import version

__all__ = ["COMMANDS", "build_parser", "main", "version"]

COMMANDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "scenario": ("work with scenario files", ("vispos.cli.scenario",)),
    "render": ("render one frame with its ground truth (PNG + JSON)", ("vispos.cli.render",)),
    "bench": ("benchmarks", ("vispos.cli.bench",)),
    "reproduce": ("build the report: figures and tables of every capability", ("vispos.cli.reproduce",)),
    "detect": (
        "run a detection pipeline on image files (JSON)",
        ("vispos.cli.detect", "vispos.cli.detect_landmark"),
    ),
    "frames": (
        "golden frame sets: record frames and the pipelines' outputs, check later what moved",
        ("vispos.cli.frames",),
    ),
    "landmarks": ("print-ready PDF pages and images of the coded A4 landmarks", ("vispos.cli.landmarks",)),
    "calibrate": ("calibrate cameras from rendered calibration patterns", ("vispos.cli.calibrate",)),
    "validate": (
        "validation campaign: predicted covariances against Monte Carlo errors",
        ("vispos.cli.validate",),
    ),
    "plan": ("plan the positioning actions along the mission path (paper 5)", ("vispos.cli.plan",)),
    "design": (
        "design the infrastructure: where to hang the cameras and put the landmarks",
        ("vispos.cli.design",),
    ),
    "agent": ("run one agent (oa, pa, ra) or ping a running one", ("vispos.cli.agent",)),
    "negotiate": ("run an agents experiment (Fig. 9, Fig. 10, load, faults)", ("vispos.cli.negotiate",)),
    "study": ("measurements of the testbed itself", ("vispos.cli.study",)),
}
"""Each top-level command, in the order ``vispos --help`` lists them: its one-line summary and the modules
that register it. A module is imported only when its command is run (or by ``build_parser(complete=True)``),
so ``vispos --help`` and each command load only the libraries they use."""

HANDLED_ERRORS = (ScenarioError, ValueError, KeyError, OSError)
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


class _TopLevel:
    """The top-level sub-parsers as a command module sees them: ``add_parser(name, ...)`` adds the command's
    summary from :data:`COMMANDS`; attributes set on it (the ``detect`` group) are shared between modules."""

    def __init__(self, subparsers: Any) -> None:
        self._subparsers = subparsers

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        parser: argparse.ArgumentParser = self._subparsers.add_parser(name, help=COMMANDS[name][0], **kwargs)
        return parser


def _command_of(argv: list[str]) -> str | None:
    """The command named on a command line: its first word that is not an option."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(command: str | None = None, complete: bool = False) -> argparse.ArgumentParser:
    """The top-level parser: ``command`` (or, with ``complete``, every command of :data:`COMMANDS`) registered
    in full by its modules, the others by their name and summary only."""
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
    top = _TopLevel(sub)
    for name, (summary, modules) in COMMANDS.items():
        if complete or name == command:
            for module in modules:
                importlib.import_module(module).add_parser(top)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def _handler(func: Callable[[argparse.Namespace], int] | str) -> Callable[[argparse.Namespace], int]:
    """A command's handler: the function itself, or a ``"module:function"`` name imported only now, so that
    parsing the command line (and ``--help``) does not load every command's libraries."""
    if not isinstance(func, str):
        return func
    module, _, name = func.partition(":")
    handler: Callable[[argparse.Namespace], int] = getattr(importlib.import_module(module), name)
    return handler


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
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors: keep main() returning
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_ERROR)
    try:
        return int(_handler(args.func)(args))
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
