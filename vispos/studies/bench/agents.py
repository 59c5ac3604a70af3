"""``vispos bench agents``: the agents' wall-clock figures, medians over repeated rounds.

The agents' tests run on a virtual clock (:mod:`vispos.agents.clock`) and assert the protocol's rules; what depends on
how fast and how loaded the machine is is measured here, on the real clock, all agents in this process over
real UDP sockets on loopback. Each round runs every part once, in this order, and every figure is the median
over the rounds (the rounds' values beside it):

- ``transport``: ``--requests`` request/answer exchanges, 32 at a time, at ``--loss`` datagram loss each way
  (17 transmissions at most, backoff 1.5, waits capped at 0.5 s): retransmissions against the datagrams lost
  (each loss costs one retransmission; more are the spurious ones of answers that came late), latency p50 /
  p99 / max (ms), wall time (s);
- ``faults``: :func:`vispos.agents.experiments.run_faults`, ``--negotiations`` negotiations by 20 robots with two
  MODEL-ONLY PAs at ``--loss`` on every endpoint: the completion rate (ended with a result or a reported
  fallback, the Contract Net invariants kept), the results merged, fallbacks, re-runs, datagrams sent and
  retransmitted, latency p50 / p99 (ms), wall time (s);
- ``load``: :func:`vispos.agents.experiments.run_load`, 8 robots and two MODEL-ONLY PAs for ``--load-duration`` s:
  negotiations, completed, latency p50 / p99 (ms), promised T_loc and time taken (s), their correlation;
- ``recovery``: one robot, two MODEL-ONLY PAs (0.3 s a job, bid window 0.3 s, result grace 0.2 s); the first
  PA that gets an award (the robot asks again until one does) is crashed as soon as it has it
  (:meth:`vispos.agents.directory.MemberAgent.crash`: no deregister): how its conversation ended, seconds from the
  crash to the re-run's award and to its result.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from typing import Any

import numpy as np

from sim.scenario import Scenario
from uncertainty.gaussian import PoseEstimate
from vispos.agents import clock
from vispos.agents.contract_net import CnpConfig
from vispos.agents.experiments import (
    RELIABLE_RETRY,
    FaultRun,
    System,
    calibrations,
    percentile_ms,
    run_faults,
    run_load,
)
from vispos.agents.faults import FaultConfig
from vispos.agents.perception import ModelLocator, PerceptionAgent, PerceptionConfig
from vispos.agents.robot import RobotAgent
from vispos.agents.transport import Endpoint, RetryPolicy
from vispos.agents.wire import DEV_KEY
from vispos.studies.bench.common import machine_info

__all__ = ["bench_agents", "format_agents"]

PATIENT = RetryPolicy(max_retransmit=16, backoff=1.5, max_wait_s=0.5)
"""The transport part's schedule: an exchange fails all its transmissions with p = 0.36^17 at 20 % loss."""

BOTH_VIEWS = (4.7, 3.0, 0.2)
"""The recovery part's robot pose, seen by both overhead cameras of the lab scenario."""


async def bench_transport(requests: int, loss: float, seed: int) -> dict[str, Any]:
    """``requests`` exchanges at ``loss`` each way (module docstring)."""

    async def echo(env: Any, addr: Any) -> dict[str, Any]:
        return {"echo": env.conv}

    async def ignore(env: Any, addr: Any) -> None:
        return None

    server = await Endpoint.open("pa1", DEV_KEY, handler=echo, faults=FaultConfig(loss=loss, seed=seed))
    client = await Endpoint.open(
        "ra1", DEV_KEY, handler=ignore, faults=FaultConfig(loss=loss, seed=seed + 1), retry=PATIENT
    )
    latencies: list[float] = []
    slots = asyncio.Semaphore(32)

    async def one(i: int) -> None:
        async with slots:
            start = time.perf_counter()
            await client.request(server.address, "heartbeat", "pa1", f"c{i}", {}, timeout=20.0)
            latencies.append(time.perf_counter() - start)

    async with server, client:
        start = time.perf_counter()
        await asyncio.gather(*(one(i) for i in range(requests)))
        wall = time.perf_counter() - start
        lost = client.faults.stats["lost"] + server.faults.stats["lost"]
        retransmitted = client.counters["retransmitted"]
    return {
        "requests": requests,
        "loss": loss,
        "retransmitted": retransmitted,
        "lost": lost,
        "spurious_retransmissions": retransmitted - lost,
        "expected_retransmissions": round(requests * (1 - (1 - loss) ** 2) / (1 - loss) ** 2, 1),
        "latency_p50_ms": percentile_ms(latencies, 50),
        "latency_p99_ms": percentile_ms(latencies, 99),
        "latency_max_ms": round(1e3 * max(latencies), 3),
        "wall_s": round(wall, 3),
    }


async def bench_faults(scenario: Scenario, negotiations: int, loss: float, seed: int) -> dict[str, Any]:
    """:func:`vispos.agents.experiments.run_faults` on the real clock, timed."""
    start = time.perf_counter()
    result = await run_faults(
        scenario,
        run=FaultRun(negotiations=negotiations, robots=min(20, negotiations), faults=FaultConfig(loss=loss, seed=seed)),
    )
    keys = (
        "negotiations",
        "completion_rate",
        "results",
        "result_rate",
        "fallbacks",
        "reruns",
        "latency_p50_ms",
        "latency_p99_ms",
    )
    return {
        **{k: result[k] for k in keys},
        **result["datagrams"],
        "multiple_awards": result["invariants"]["multiple_awards"],
        "proposals_undecided": result["invariants"]["proposals_undecided"],
        "failure_reasons": result["failure_reasons"],
        "wall_s": round(time.perf_counter() - start, 3),
    }


async def bench_load(scenario: Scenario, duration_s: float, seed: int) -> dict[str, Any]:
    """:func:`vispos.agents.experiments.run_load` (8 robots) on the real clock."""
    result = await run_load(scenario, robots=8, duration_s=duration_s, seed=seed)
    keys = (
        "negotiations",
        "completed",
        "lost_contracts",
        "latency_p50_ms",
        "latency_p99_ms",
        "t_loc_mean_s",
        "took_mean_s",
        "t_loc_vs_took_corr",
        "duration_s",
    )
    return {k: result[k] for k in keys}


async def bench_recovery(scenario: Scenario, seed: int) -> dict[str, Any]:
    """Crash the awarded PA at its award; the seconds to the re-run's award and result (module docstring)."""
    cnp = CnpConfig(bid_window_s=0.3, result_slack=1.0, result_grace_s=0.2, reruns=1)
    service_s = 0.3
    calibs = calibrations(scenario)
    async with System(cnp=cnp, retry=RELIABLE_RETRY) as system:
        pas = []
        for i, cam in enumerate(scenario.cameras):
            locator = ModelLocator(scenario, calibs[cam.name], np.random.default_rng([seed, i]), service_s)
            pas.append(
                await system.add(
                    PerceptionAgent(
                        f"pa_{cam.name}",
                        scenario,
                        cam.name,
                        calibs[cam.name],
                        locator,
                        cnp=cnp,
                        config=PerceptionConfig(service_s=service_s, frame_interval_s=0.0),
                    )
                )
            )
        truth = np.asarray(BOTH_VIEWS)
        ra = await system.add(
            RobotAgent(scenario, scenario.robot().name, PoseEstimate(truth, np.eye(3) * 4e-3), truth, cnp=cnp)
        )
        await ra.wait_for("ovr_loc_active", len(pas))
        crashed: dict[str, Any] = {}
        loop = asyncio.get_running_loop()

        def on_award(pa: PerceptionAgent) -> Any:
            def notify(event: dict[str, Any]) -> None:
                if event["event"] == "awarded" and not crashed:
                    crashed.update(name=pa.name, conv=event["conv"], at=clock.wall(), task=loop.create_task(pa.crash()))

            return notify

        for pa in pas:
            pa.notify = on_award(pa)
        for _ in range(20):  # on a busy machine a call can end without an award (no bids in time)
            outcome = await ra.position()
            if crashed:
                break
        else:
            raise RuntimeError("bench agents: no PA got an award in 20 positioning calls")
        await crashed["task"]
    k = next(i for i, a in enumerate(outcome.attempts) if a.conv == crashed["conv"])
    lost, rerun = outcome.attempts[k], outcome.attempts[k + 1] if k + 1 < len(outcome.attempts) else None
    return {
        "crashed": crashed["name"],
        "crashed_outcome": lost.outcome,
        "ok": outcome.ok,
        "contractor": outcome.contractor,
        "award_after_crash_s": None
        if rerun is None or rerun.bids_closed_s is None
        else round(rerun.started_at + rerun.bids_closed_s - crashed["at"], 4),
        "result_after_crash_s": None
        if rerun is None or rerun.result_s is None
        else round(rerun.started_at + rerun.result_s - crashed["at"], 4),
        "result_deadline_s": round(
            lost.proposals[crashed["name"]]["t_loc_s"] * cnp.result_slack + cnp.result_grace_s, 4
        ),
    }


def _median(values: list[Any]) -> Any:
    numbers = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    if len(numbers) != len(values) or not numbers:
        return values[0] if values and all(v == values[0] for v in values) else values
    return round(statistics.median(numbers), 5)


def _summarise(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """Per key: the median over the rounds (numbers) and every round's value."""
    return {k: {"median": _median([r[k] for r in rounds]), "rounds": [r[k] for r in rounds]} for k in rounds[0]}


def bench_agents(
    scenario: Scenario,
    rounds: int = 3,
    requests: int = 1000,
    negotiations: int = 1000,
    loss: float = 0.2,
    load_duration_s: float = 10.0,
    seed: int = 7,
) -> dict[str, Any]:
    """Run the agents benchmark (module docstring); returns the JSON-ready results."""
    if rounds < 1 or requests < 1 or negotiations < 1 or not load_duration_s > 0 or not 0.0 <= loss < 1.0:
        raise ValueError(
            "bench agents: need --rounds, --requests, --negotiations >= 1, --load-duration > 0 and --loss in [0, 1)"
        )
    from vispos.progress import progress

    parts: dict[str, list[dict[str, Any]]] = {"transport": [], "faults": [], "load": [], "recovery": []}
    for i in progress(range(rounds), rounds, "bench agents", unit="round"):
        s = seed + 100 * i
        parts["transport"].append(asyncio.run(bench_transport(requests, loss, s)))
        parts["faults"].append(asyncio.run(bench_faults(scenario, negotiations, loss, s)))
        parts["load"].append(asyncio.run(bench_load(scenario, load_duration_s, s)))
        parts["recovery"].append(asyncio.run(bench_recovery(scenario, s)))
    return {
        "machine": machine_info(),
        "rounds": rounds,
        "loss": loss,
        **{name: _summarise(values) for name, values in parts.items()},
        "method": "every part once a round on the real clock, all agents in this process over loopback UDP; "
        "medians over the rounds",
    }


def format_agents(result: dict[str, Any]) -> str:
    """A short text summary of :func:`bench_agents`'s result (medians)."""

    def m(part: str, key: str) -> Any:
        return result[part][key]["median"]

    return "\n".join(
        [
            f"bench agents: medians of {result['rounds']} round(s), loss {result['loss']} on every endpoint",
            f"transport  {m('transport', 'requests')} requests: {m('transport', 'retransmitted')} retransmissions "
            f"({m('transport', 'lost')} datagrams lost, {m('transport', 'expected_retransmissions')} expected), "
            f"p50 {m('transport', 'latency_p50_ms')} ms, p99 {m('transport', 'latency_p99_ms')} ms, "
            f"wall {m('transport', 'wall_s')} s",
            f"faults     {m('faults', 'negotiations')} negotiations: completion {m('faults', 'completion_rate')}, "
            f"results {m('faults', 'results')} (rate {m('faults', 'result_rate')}), "
            f"fallbacks {m('faults', 'fallbacks')}, {m('faults', 'retransmitted')} retransmissions of "
            f"{m('faults', 'sent')} datagrams, p50 {m('faults', 'latency_p50_ms')} ms, "
            f"p99 {m('faults', 'latency_p99_ms')} ms, wall {m('faults', 'wall_s')} s",
            f"load       {m('load', 'negotiations')} negotiations, {m('load', 'completed')} completed, "
            f"p50 {m('load', 'latency_p50_ms')} ms, p99 {m('load', 'latency_p99_ms')} ms, T_loc "
            f"{m('load', 't_loc_mean_s')} s promised vs {m('load', 'took_mean_s')} s taken "
            f"(corr {m('load', 't_loc_vs_took_corr')})",
            f"recovery   crash -> re-run award {m('recovery', 'award_after_crash_s')} s, -> result "
            f"{m('recovery', 'result_after_crash_s')} s (result deadline {m('recovery', 'result_deadline_s')} s)",
        ]
    )
