"""``vispos bench ...``: the benchmarks' command group (render, overhead, landmark, campaign, planning, agents).

Only the arguments are declared here; the handlers (:mod:`vispos.cli.benchmarks`) are imported when a benchmark
runs (they are ``module:function`` names, resolved by :func:`vispos.cli.main`), so ``vispos --help`` does not load
the renderer, the agents or the campaign runner.
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_parser"]

_JSON_HELP = "also write the results as JSON to F (parent folders are created)"
_SCENARIO_HELP = "scenario TOML (default: the embedded assets/scenarios/lab.toml)"


def _scenario_and_json(p: argparse.ArgumentParser, json_required: bool = False) -> None:
    """The options every benchmark takes: the scenario and where its JSON goes."""
    p.add_argument("--scenario", metavar="FILE", default=None, help=_SCENARIO_HELP)
    if json_required:
        p.add_argument("--json", metavar="F", required=True, help="write the results as JSON to F")
    else:
        p.add_argument("--json", metavar="F", default=None, help=_JSON_HELP)


def _render(actions: Any) -> None:
    p = actions.add_parser(
        "render",
        help="fish-eye vs raw TinyRenderer frame cost (full frame and 128x128 ROI)",
        description="Time a raw pinhole frame, a full fish-eye frame and 128x128 fish-eye ROIs at supersample 1 "
        "and at the camera's scenario factor, interleaved round-robin in one run; report medians "
        "and ratios against the goals.",
    )
    p.add_argument("--camera", metavar="NAME", default=None, help="overhead camera (default: the scenario's first)")
    p.add_argument("--repeats", type=int, default=15, metavar="N", help="frames per case; medians (default: 15)")
    p.add_argument(
        "--onboard-poses",
        type=int,
        default=None,
        metavar="N",
        help="landmark campaign poses of the on-board cases (default: 30)",
    )
    _scenario_and_json(p)
    p.set_defaults(func="vispos.cli.benchmarks:render_command")


def _overhead(actions: Any) -> None:
    p = actions.add_parser(
        "overhead",
        help="LED pipeline time (whole pair, ROI) beside ArUco detectMarkers",
        description="Time of the overhead LED pipeline beside OpenCV's ArUco detector, on the same frames.",
    )
    p.add_argument("--camera", metavar="NAME", default=None, help="overhead camera (default: the first)")
    p.add_argument("--repeats", type=int, default=50, metavar="N", help="rounds; results are medians (default 50)")
    _scenario_and_json(p)
    p.set_defaults(func="vispos.cli.benchmarks:overhead_command")


def _landmark(actions: Any) -> None:
    p = actions.add_parser(
        "landmark",
        help="landmark pipeline time and corner error beside ArUco detectMarkers",
        description="Time of the coded-landmark pipeline beside OpenCV's ArUco detector, on the same frames.",
    )
    p.add_argument("--robot", metavar="NAME", default=None, help="robot whose camera is used (default: the first)")
    p.add_argument("--repeats", type=int, default=50, metavar="N", help="rounds; results are medians (default 50)")
    p.add_argument("--poses", type=int, default=6, metavar="N", help="rendered poses at 2-3 m (default 6)")
    _scenario_and_json(p)
    p.set_defaults(func="vispos.cli.benchmarks:landmark_command")


def _campaign(actions: Any) -> None:
    p = actions.add_parser(
        "campaign",
        help="campaign trials per second with 1 and 2 worker processes",
        description="Campaign throughput (trials per second) with 1 and with 2 worker processes.",
    )
    p.add_argument("--sensor", choices=("landmark", "overhead"), default="overhead", help="default: overhead")
    p.add_argument(
        "--trials",
        type=int,
        default=None,
        metavar="T",
        help="trials per timed run (default: the sensor's, in the JSON's 'trials')",
    )
    p.add_argument("--repeats", type=int, default=3, metavar="R", help="timed runs per pool (default 3)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    _scenario_and_json(p, json_required=True)
    p.set_defaults(func="vispos.cli.benchmarks:campaign_command")


def _planning(actions: Any) -> None:
    p = actions.add_parser(
        "planning",
        help="time of the four planning searches on 100 / 1000 / 10000-node graphs",
        description="The four planning searches side by side on synthetic graphs of each size.",
    )
    p.add_argument(
        "--sizes",
        default="100,1000,10000",
        metavar="N,N,...",
        help="node counts of the synthetic graphs (default: 100,1000,10000)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        metavar="R",
        help="runs per method and size, median reported (default: 3 below 5000 nodes, 1 above)",
    )
    p.add_argument("--json", metavar="F", default=None, help=_JSON_HELP)
    p.set_defaults(func="vispos.cli.benchmarks:planning_command")


def _agents(actions: Any) -> None:
    p = actions.add_parser(
        "agents",
        help="agents on the real clock: loss, load, latency, recovery (medians)",
        description="The agents' wall-clock figures, medians over repeated rounds.",
    )
    p.add_argument("--rounds", type=int, default=3, metavar="N", help="rounds; results are medians (default 3)")
    p.add_argument("--requests", type=int, default=1000, metavar="N", help="transport exchanges (default 1000)")
    p.add_argument(
        "--negotiations", type=int, default=1000, metavar="N", help="negotiations of the fault part (default 1000)"
    )
    p.add_argument("--loss", type=float, default=0.2, help="datagram loss probability (default 0.2)")
    p.add_argument("--load-duration", type=float, default=10.0, metavar="S", help="load part, s (default 10)")
    p.add_argument("--seed", type=int, default=7, help="fault seed of the first round (default 7)")
    _scenario_and_json(p)
    p.set_defaults(func="vispos.cli.benchmarks:agents_command")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bench`` and its benchmarks on an argparse ``subparsers`` object."""
    bench = subparsers.add_parser("bench", description="Benchmarks of the testbed.")
    actions = bench.add_subparsers(dest="bench_command", required=True, metavar="BENCH")
    for register in (_render, _overhead, _campaign, _landmark, _planning, _agents):
        register(actions)
    return bench
