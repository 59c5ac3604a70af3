"""The handlers of ``vispos bench ...`` (the arguments are declared in :mod:`vispos.cli.bench`, which names these
handlers, so that ``vispos --help`` loads none of the benchmarks): each runs one benchmark of
:mod:`vispos.studies.bench`, prints its table and writes its JSON."""

from __future__ import annotations

import argparse
import sys

from sim.scenario import load_scenario
from vispos.studies.bench.agents import bench_agents, format_agents
from vispos.studies.bench.campaign import BENCH_POSES, GOAL_SPEEDUP, bench_campaign
from vispos.studies.bench.common import check_json_target, write_result
from vispos.studies.bench.landmark import bench_landmark, format_landmark
from vispos.studies.bench.onboard import POSES as ONBOARD_POSES
from vispos.studies.bench.overhead import bench_overhead, format_overhead
from vispos.studies.bench.planning import bench_planning, format_planning, parse_sizes
from vispos.studies.bench.render import bench_render, format_table

__all__ = [
    "agents_command",
    "campaign_command",
    "landmark_command",
    "overhead_command",
    "planning_command",
    "render_command",
]


def render_command(args: argparse.Namespace) -> int:
    """Handler of ``bench render``: prints the table, writes JSON if asked; returns 0."""
    check_json_target(args.json)
    poses = ONBOARD_POSES if args.onboard_poses is None else args.onboard_poses
    result = bench_render(load_scenario(args.scenario), args.camera, args.repeats, poses)
    print(format_table(result))
    sys.stdout.flush()
    write_result(result, args.json)
    return 0


def overhead_command(args: argparse.Namespace) -> int:
    """Handler of ``bench overhead``: prints the table, writes JSON if asked; returns 0."""

    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    check_json_target(args.json)
    result = bench_overhead(load_scenario(args.scenario), args.camera, args.repeats)
    print(format_overhead(result))
    write_result(result, args.json)
    return 0


def landmark_command(args: argparse.Namespace) -> int:
    """Handler of ``bench landmark``: prints the table, writes JSON if asked; returns 0."""

    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.poses < 1:
        raise ValueError(f"--poses must be >= 1, got {args.poses}")
    check_json_target(args.json)
    result = bench_landmark(load_scenario(args.scenario), args.robot, args.repeats, args.poses)
    print(format_landmark(result))
    write_result(result, args.json)
    return 0


def campaign_command(args: argparse.Namespace) -> int:
    """Handler of ``bench campaign``: prints the table, writes JSON if asked; returns 0."""
    check_json_target(args.json)
    if args.trials is not None and args.trials < BENCH_POSES:
        raise ValueError(f"--trials must be >= {BENCH_POSES}, got {args.trials}")
    r = bench_campaign(args.scenario, args.sensor, args.trials, args.repeats, args.seed)
    print(
        f"bench campaign ({r['sensor']}, {r['trials']} trials, {r['tasks']} tasks of {r['chunk']}, "
        f"medians of {r['repeats']}): 1 worker {r['trials_per_s_1']:.2f} trials/s, 2 workers "
        f"{r['trials_per_s_2']:.2f} trials/s, speed-up {r['speedup_2']:.2f} (goal >= {GOAL_SPEEDUP:g}: "
        f"{'met' if r['goal']['met'] else 'NOT met'}); load avg {r['loadavg_before'][0]} -> {r['loadavg_after'][0]}"
    )
    write_result(r, args.json)
    return 0


def planning_command(args: argparse.Namespace) -> int:
    """Handler of ``bench planning``: prints a table, writes JSON if asked; returns 0."""
    sizes = parse_sizes(args.sizes)
    check_json_target(args.json)
    result = bench_planning(sizes, args.repeats)
    print(format_planning(result))
    write_result(result, args.json)
    return 0


def agents_command(args: argparse.Namespace) -> int:
    """Handler of ``bench agents``: prints the table, writes JSON if asked; returns 0."""

    check_json_target(args.json)
    result = bench_agents(
        load_scenario(args.scenario),
        args.rounds,
        args.requests,
        args.negotiations,
        args.loss,
        args.load_duration,
        args.seed,
    )
    print(format_agents(result))
    write_result(result, args.json)
    return 0
