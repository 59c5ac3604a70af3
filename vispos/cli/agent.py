"""``vispos agent oa|pa|ra ...``: run one agent in the foreground; ``vispos agent ping HOST:PORT``: probe one.

Each agent is an asyncio UDP endpoint (:mod:`vispos.agents.transport`) that runs until SIGINT or SIGTERM, then
deregisters and closes its socket (exit 0). It prints one JSON line per event on stdout (``started`` with its
address and epoch; a PA ``awarded`` / ``served``; an RA ``positioned``), flushed at once, so scripts and tests
can follow it. Bad arguments (address, key file, scenario, camera, robot) give ``error: ...`` and exit 2.

* ``oa --port P``: the operator agent (directory service);
* every agent binds ``--bind ADDR`` (default 127.0.0.1; 0.0.0.0 for every interface: the OA then lists a member
  at the address its registration came from, or at ``--advertise ADDR`` when the member gives one);
* ``pa --port P --camera C --oa HOST:PORT``: the perception agent of overhead camera C; it renders the LED
  pair in its own testbed of the scenario and runs the real pipeline, or with ``--model-only`` draws the
  result from the uncertainty model (no rendering; for load tests). ``--calibration FILE`` (default: the
  shipped calibration of the camera);
* ``ra --port P --robot R --oa HOST:PORT --pose X,Y,THETA``: a robot standing at its true pose (the
  simulation's) with a prior of ``--sigma`` around it, asking for positioning every ``--period`` seconds
  (``--count`` times, 0 = until stopped; the estimate's covariance grows by ``sigma^2`` between requests,
  so it keeps asking); with ``--camera`` it also offers on-board localisation
  (``cam_loc_active``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import load_scenario
from uncertainty.gaussian import PoseEstimate
from vision.jsonable import jsonable
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.agents.contract_net import STRATEGIES, CnpConfig
from vispos.agents.operator import OperatorAgent, OperatorConfig
from vispos.agents.perception import ModelLocator, PerceptionAgent, PerceptionConfig, RenderedLocator
from vispos.agents.ping import parse_address, ping
from vispos.agents.robot import RobotAgent
from vispos.agents.wire import load_keys
from vispos.agents.world import SceneRenderer

__all__ = ["add_parser", "parse_pose"]


def parse_pose(text: str, what: str = "--pose") -> np.ndarray:
    """``"X,Y,THETA"`` (m, m, rad) -> array; ValueError naming the option otherwise."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(np.isfinite(values)):
        raise ValueError(f"{what} {text!r}: expected three numbers X,Y,THETA")
    return np.array(values)


def emit(event: str, **fields: Any) -> None:
    """Print one JSON event line on stdout (flushed)."""
    print(json.dumps(jsonable({"event": event, "t": time.time(), **fields}), separators=(",", ":")), flush=True)


def default_state_dir() -> Path:
    """Where agents keep what must outlive a restart: ``$XDG_STATE_HOME/vispos`` (default
    ``~/.local/state/vispos``)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "vispos"


def replay_state(args: argparse.Namespace, name: str) -> Path:
    """The file of agent ``name``'s replay windows under ``--state-dir``."""
    return Path(args.state_dir) / f"replay-{name}.json"


def _common(parser: argparse.ArgumentParser, oa: bool = True) -> None:
    parser.add_argument("--port", type=int, default=0, help="UDP port to bind (default 0: any free)")
    parser.add_argument(
        "--bind",
        "--host",
        dest="bind",
        metavar="ADDR",
        default="127.0.0.1",
        help="local address to bind: 127.0.0.1 (default, this machine only), one interface's "
        "address, or 0.0.0.0 for every interface (the OA then lists the agent at the address "
        "its registration came from)",
    )
    parser.add_argument(
        "--key-file",
        metavar="F",
        action="append",
        default=None,
        help="shared HMAC key (hex or raw, >= 32 bytes, a file only its owner can read; given twice "
        "during a rotation: the new key, which signs, then the old one, also accepted; default: "
        "the public development key)",
    )
    parser.add_argument(
        "--state-dir",
        metavar="DIR",
        default=str(default_state_dir()),
        help="where the agent keeps the replay windows of its peers across restarts, so traffic "
        "captured before a restart cannot be replayed after it (default: %(default)s)",
    )
    if oa:
        parser.add_argument("--oa", metavar="HOST:PORT", required=True, help="the operator agent's address")
        parser.add_argument(
            "--advertise",
            metavar="ADDR",
            default=None,
            help="the address peers reach this agent at, registered with the OA instead of the "
            "bound one (e.g. a NAT's public address; default: the bound address)",
        )
        parser.add_argument("--scenario", metavar="F", default=None, help="scenario TOML (default: the embedded lab)")
        parser.add_argument("--bid-window", type=float, default=0.3, help="Contract Net bid window, s (default 0.3)")
        parser.add_argument("--seed", type=int, default=0, help="random seed (sensor noise, priors)")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``agent`` with the leaf parsers ``oa``, ``pa``, ``ra`` and ``ping``."""
    parser = subparsers.add_parser(
        "agent",
        description="Run an operator, perception or robot agent over UDP until "
        "SIGINT/SIGTERM, or ping a running agent.",
    )
    sub = parser.add_subparsers(dest="agent", required=True, metavar="AGENT")
    p = sub.add_parser("oa", help="the operator agent (directory)")
    _common(p, oa=False)
    p.add_argument("--ttl", type=float, default=1.6, help="seconds of silence before an agent is removed")
    p.set_defaults(func=run_oa)
    p = sub.add_parser("pa", help="a perception agent (one overhead camera)")
    _common(p)
    p.add_argument("--camera", required=True, help="overhead camera name in the scenario")
    p.add_argument("--calibration", metavar="FILE", default=None, help="calibration JSON (default: the shipped one)")
    p.add_argument("--model-only", action="store_true", help="draw results from the model (no rendering)")
    p.add_argument("--frame-interval", type=float, default=0.04, help="camera frame period, s (default 0.04)")
    p.add_argument("--name", default=None, help="agent name (default pa_<camera>)")
    p.set_defaults(func=run_pa)
    p = sub.add_parser("ra", help="a robot agent")
    _common(p)
    p.add_argument("--robot", required=True, help="robot name in the scenario")
    p.add_argument("--pose", required=True, help="true pose X,Y,THETA (m, m, rad)")
    p.add_argument("--sigma", default="0.05,0.05,0.05", help="prior standard deviations (m, m, rad)")
    p.add_argument("--period", type=float, default=1.0, help="seconds between positioning requests (default 1)")
    p.add_argument("--count", type=int, default=0, help="requests before exiting (default 0: until stopped)")
    p.add_argument("--strategy", choices=STRATEGIES, default="smallest_area", help="award rule")
    p.add_argument("--camera", action="store_true", help="render the on-board camera (offer cam_loc_active)")
    p.add_argument(
        "--result-grace",
        type=float,
        default=0.5,
        help="result deadline after an award: T_loc * 1.5 + this, s (default 0.5)",
    )
    p.set_defaults(func=run_ra)
    p = sub.add_parser("ping", help="send an authenticated ping and print the answer")
    p.add_argument("address", metavar="HOST:PORT")
    p.add_argument(
        "--key-file", metavar="F", action="append", default=None, help="shared HMAC key file (twice during a rotation)"
    )
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait (default 2)")
    p.set_defaults(func=run_ping)
    return parser


async def _until_stopped(stop: asyncio.Event | None = None) -> asyncio.Event:
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def run_oa(args: argparse.Namespace) -> int:
    """Handler of ``agent oa``."""
    key = load_keys(args.key_file)

    async def main() -> None:
        stop = await _until_stopped()
        oa = OperatorAgent(config=OperatorConfig(ttl_s=args.ttl))
        await oa.start(key, host=args.bind, port=args.port, replay_state=replay_state(args, oa.name))
        emit("started", name=oa.name, type="oa", address=list(oa.address), epoch=oa.endpoint.epoch)
        try:
            await stop.wait()
        finally:
            await oa.close()
        emit("stopped", name=oa.name, expired=oa.expired)

    asyncio.run(main())
    return 0


def _scenario(args: argparse.Namespace) -> Any:
    return load_scenario(args.scenario)


def run_pa(args: argparse.Namespace) -> int:
    """Handler of ``agent pa``."""
    key = load_keys(args.key_file)
    oa = parse_address(args.oa)
    scenario = _scenario(args)
    camera = scenario.camera(args.camera).name
    calib = (
        OverheadCalibration.load(args.calibration) if args.calibration else default_calibration(scenario.name, camera)
    )
    rng = np.random.default_rng(args.seed)

    async def main() -> None:
        stop = await _until_stopped()
        testbed = renderer = None
        if args.model_only:
            locator: Any = ModelLocator(scenario, calib, rng)
        else:
            from sim.testbed import Testbed

            testbed = Testbed(scenario)
            renderer = SceneRenderer(testbed)
            await renderer.prepare((camera,))
            locator = RenderedLocator(scenario, camera, calib, renderer, rng)
        pa = PerceptionAgent(
            args.name or f"pa_{camera}",
            scenario,
            camera,
            calib,
            locator,
            cnp=CnpConfig(bid_window_s=args.bid_window),
            config=PerceptionConfig(frame_interval_s=args.frame_interval),
        )
        pa.notify = lambda record: emit(record.pop("event"), name=pa.name, **record)
        try:
            await pa.start(
                key,
                oa,
                host=args.bind,
                port=args.port,
                replay_state=replay_state(args, pa.name),
                advertise=args.advertise,
            )
            emit(
                "started",
                name=pa.name,
                type="pa",
                address=list(pa.endpoint.address),
                epoch=pa.endpoint.epoch,
                camera=camera,
                model_only=bool(args.model_only),
            )
            await stop.wait()
        finally:
            await pa.close()
            if renderer is not None:
                renderer.close()
            if testbed is not None:
                testbed.close()
        emit("stopped", name=pa.name)

    asyncio.run(main())
    return 0


def run_ra(args: argparse.Namespace) -> int:
    """Handler of ``agent ra``."""
    key = load_keys(args.key_file)
    oa = parse_address(args.oa)
    scenario = _scenario(args)
    robot = scenario.robot(args.robot).name
    truth = parse_pose(args.pose)
    sigma = parse_pose(args.sigma, "--sigma")
    if np.any(sigma <= 0):
        raise ValueError(f"--sigma {args.sigma!r}: standard deviations must be positive")
    rng = np.random.default_rng(args.seed)
    if args.period <= 0 or args.count < 0:
        raise ValueError("--period must be > 0 and --count >= 0")

    async def main() -> None:
        stop = await _until_stopped()
        testbed = renderer = None
        if args.camera:
            from sim.testbed import Testbed

            testbed = Testbed(scenario)
            renderer = SceneRenderer(testbed)
        prior = PoseEstimate(truth + rng.normal(0.0, sigma), np.diag(sigma**2))
        ra = RobotAgent(
            scenario,
            robot,
            prior,
            truth,
            renderer=renderer,
            rng=rng,
            cnp=CnpConfig(bid_window_s=args.bid_window, result_grace_s=args.result_grace),
        )
        try:
            await ra.start(
                key,
                oa,
                host=args.bind,
                port=args.port,
                replay_state=replay_state(args, ra.name),
                advertise=args.advertise,
            )
            emit(
                "started",
                name=ra.name,
                type="ra",
                address=list(ra.endpoint.address),
                epoch=ra.endpoint.epoch,
                tasks=list(ra.tasks),
            )
            done = 0
            while not stop.is_set() and (args.count == 0 or done < args.count):
                ra.estimate = PoseEstimate(ra.estimate.mean, ra.estimate.cov + np.diag(sigma**2))
                t0 = time.time()
                outcome = await ra.position(args.strategy)
                done += 1
                e = ra.estimate.mean - truth
                emit(
                    "positioned",
                    name=ra.name,
                    started=t0,
                    ok=outcome.ok,
                    contractor=outcome.contractor,
                    reason=outcome.reason,
                    latency_s=outcome.latency_s,
                    error_cm=100.0 * float(np.hypot(*e[:2])),
                    attempts=[a.to_dict() for a in outcome.attempts],
                )
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=args.period)
        finally:
            await ra.close()
            if renderer is not None:
                renderer.close()
            if testbed is not None:
                testbed.close()
        emit("stopped", name=ra.name)

    asyncio.run(main())
    return 0


def run_ping(args: argparse.Namespace) -> int:
    """Handler of ``agent ping``: print the pong as JSON (exit 0), or an error (exit 2, via the CLI)."""
    host, port = parse_address(args.address)
    if not args.timeout > 0:
        raise ValueError(f"--timeout must be positive, got {args.timeout}")
    answer = ping(host, port, load_keys(args.key_file), args.timeout)
    print(json.dumps(jsonable(answer)))
    sys.stdout.flush()
    return 0
