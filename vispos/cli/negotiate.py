"""``vispos negotiate --experiment fig9|fig10|load|faults --out DIR``: the agents' experiments (paper 4.3).

Runs one experiment of :mod:`vispos.agents.experiments` (all agents in this process, every message over real UDP
sockets on loopback) and writes its JSON atomically under ``--out``:

* ``fig9.json`` (and the figure ``fig9.png``): ``negotiation`` and ``first_available``, each with ``requests``,
  ``failed``, ``peak_area95_cm2``, ``profile`` (list of ``{"d_m", "area95_cm2", "error_cm"}``) and the request log;
* ``fig10.json`` (and ``fig10.png``): the cooperative positioning of robot A by robot B: the bids, the steps
  with their covariances, areas and true errors;
* ``load.json``: ``--robots`` robots negotiating at once with the two PAs (MODEL-ONLY: no rendering) for
  ``--duration`` seconds: contracts, lost contracts, p50/p99 latency, T_loc against the queue time;
* ``faults.json``: ``--negotiations`` negotiations at ``--loss`` datagram loss on every endpoint (MODEL-ONLY
  PAs): the completion rate (ended with a result or a reported fallback, invariants kept), the results merged
  and the Contract Net invariants;
* ``netns.json``: ``--negotiations`` negotiations (default 200) between agent PROCESSES in separate network
  namespaces joined by veth pairs, with the kernel's ``tc netem`` faults on every interface (``--loss``,
  ``--delay-ms`` +- ``--jitter-ms``, ``--duplicate``, ``--reorder``; all 0: none): needs root and, for faults,
  ``sch_netem``; refused with the reason where the machine does not allow it (:mod:`vispos.studies.netns_run`).

By default the agents run on the real clock: the times, and whatever depends on them (a result that misses its
deadline on a busy machine, then the re-run), are this machine's. ``--virtual-clock`` runs them on the virtual
clock of :mod:`vispos.agents.clock` instead: computation (rendering, the pipelines, the models) takes no protocol time,
so the outcome is the protocol's decision whatever the load, and the times in the output are virtual.
"""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path
from typing import Any

from sim.scenario import Scenario, load_scenario
from vision.atomic import write_files_atomically
from vispos.agents import clock
from vispos.agents.experiments import FaultRun, Fig9Config, Fig10Config, run_faults, run_fig9, run_fig10, run_load
from vispos.agents.faults import FaultConfig
from vispos.agents.world import SceneRenderer
from vispos.files import json_bytes
from vispos.studies.netns_run import Netem, run_netns, scenario_path

__all__ = ["EXPERIMENTS", "add_parser", "run"]

EXPERIMENTS = ("fig9", "fig10", "load", "faults", "netns")
FIGURES = ("fig9", "fig10")
"""The experiments that also write their figure (``<experiment>.png``, as in the report)."""

SUMMARY_KEYS = {
    "fig9": None,
    "fig10": ("awarded", "ok", "reason", "latency_s"),
    "load": (
        "robots",
        "duration_s",
        "negotiations",
        "completed",
        "contracts_awarded",
        "lost_contracts",
        "latency_p50_ms",
        "latency_p99_ms",
        "t_loc_mean_s",
        "took_mean_s",
        "t_loc_vs_took_corr",
    ),
    "faults": (
        "negotiations",
        "completed_correctly",
        "completion_rate",
        "results",
        "fallbacks",
        "reruns",
        "latency_p50_ms",
        "latency_p99_ms",
        "invariants",
    ),
    "netns": (
        "negotiations",
        "completed_correctly",
        "results",
        "fallbacks",
        "reruns",
        "multiple_awards",
        "results_not_from_the_awarded_agent",
        "latency_p50_ms",
        "latency_p99_ms",
        "netem",
    ),
}


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the leaf parser ``negotiate`` (``func`` = :func:`run`)."""
    parser = subparsers.add_parser(
        "negotiate",
        description="Operator, perception and robot agents over UDP on loopback with Contract Net negotiation; "
        "writes <experiment>.json under --out.",
    )
    parser.add_argument("--experiment", choices=EXPERIMENTS, required=True, help="which experiment")
    parser.add_argument("--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--scenario", metavar="F", default=None, help="scenario TOML (default: the embedded lab)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the experiment's)")
    parser.add_argument("--duration", type=float, default=60.0, help="load: seconds (default 60)")
    parser.add_argument(
        "--robots", type=int, default=None, help="load: robots (default 8); faults: concurrent robots (default 20)"
    )
    parser.add_argument(
        "--negotiations", type=int, default=None, help="faults: negotiations (default 1000); netns: (default 200)"
    )
    parser.add_argument(
        "--loss", type=float, default=0.2, help="faults, netns: datagram loss probability (default 0.2)"
    )
    parser.add_argument("--delay-ms", type=float, default=50.0, help="netns: netem delay, ms (default 50)")
    parser.add_argument("--jitter-ms", type=float, default=20.0, help="netns: netem delay jitter, ms (default 20)")
    parser.add_argument(
        "--duplicate", type=float, default=0.05, help="netns: netem duplication probability (default 0.05)"
    )
    parser.add_argument(
        "--reorder",
        type=float,
        default=0.25,
        help="netns: probability a datagram skips the delay and overtakes (default 0.25)",
    )
    parser.add_argument(
        "--virtual-clock",
        action="store_true",
        help="run the agents on a virtual clock: computation takes no protocol time, so the outcome "
        "does not depend on the machine's load (times in the output are virtual)",
    )
    parser.set_defaults(func=run)
    return parser


def _seeded(config: Any, seed: int | None) -> Any:
    return config if seed is None else type(config)(**{**config.__dict__, "seed": seed})


def experiment(args: argparse.Namespace, scenario: Scenario) -> dict[str, Any]:
    """Run the experiment ``args.experiment`` in ``scenario`` (on the virtual clock with ``args.virtual_clock``)
    and return its result."""
    drive = clock.run_virtual if args.virtual_clock else asyncio.run
    if args.experiment in ("fig9", "fig10"):
        from sim.testbed import Testbed

        with Testbed(scenario) as testbed:
            renderer = SceneRenderer(testbed)
            try:
                if args.experiment == "fig9":
                    return drive(run_fig9(scenario, renderer, config=_seeded(Fig9Config(), args.seed)))
                return drive(run_fig10(scenario, renderer, config=_seeded(Fig10Config(), args.seed)))
            finally:
                renderer.close()
    if args.experiment == "load":
        if not args.duration > 0 or (args.robots is not None and args.robots < 1):
            raise ValueError("--duration must be > 0 and --robots >= 1")
        return drive(
            run_load(
                scenario, robots=args.robots or 8, duration_s=args.duration, seed=11 if args.seed is None else args.seed
            )
        )
    if args.experiment == "netns":
        netem = Netem(
            loss=args.loss,
            delay_ms=args.delay_ms,
            jitter_ms=args.jitter_ms,
            duplicate=args.duplicate,
            reorder=args.reorder,
        )
        return run_netns(
            scenario,
            scenario_path(args.scenario),
            args.negotiations or 200,
            netem,
            seed=7 if args.seed is None else args.seed,
        )
    negotiations = 1000 if args.negotiations is None else args.negotiations
    if not 0.0 <= args.loss < 1.0 or negotiations < 1:
        raise ValueError("--loss must be in [0, 1) and --negotiations >= 1")
    robots = args.robots or 20
    run_cfg = FaultRun(
        negotiations=negotiations,
        robots=min(robots, negotiations),
        faults=FaultConfig(loss=args.loss, seed=7 if args.seed is None else args.seed),
    )
    return drive(run_faults(scenario, run=run_cfg))


def run(args: argparse.Namespace) -> int:
    """Handler of ``negotiate``: run, write ``<experiment>.json`` atomically, print a summary."""
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder")
    scenario = load_scenario(args.scenario)
    result = experiment(args, scenario)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.experiment}.json"
    write_files_atomically([(path, json_bytes(result))])
    keys = SUMMARY_KEYS[args.experiment]
    if keys is None:
        summary = {
            k: {f: result[k][f] for f in ("requests", "failed", "declined", "peak_area95_cm2")}
            for k in ("negotiation", "first_available")
        }
    else:
        summary = {k: result[k] for k in keys}
    print(json.dumps(summary))
    print(path)
    if args.experiment in FIGURES:
        from vispos.report import agents as figures  # matplotlib: only for the commands that draw

        draw = figures.fig9_figure if args.experiment == "fig9" else figures.fig10_figure
        draw(scenario, result, out / f"{args.experiment}.png")
        print(out / f"{args.experiment}.png")
    return 0
