"""Contract Net for positioning (agents.contract_net) with robot and MODEL-ONLY perception agents on real
loopback sockets: the award rule, every bidder exactly one accept or reject, the failure paths (failure,
no result by the deadline, no bids, late proposals), loop prevention, and 1 000 negotiations at 20 % loss."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from agents.contract_net import Bid, CnpConfig, choose
from agents.experiments import RELIABLE_RETRY, FaultRun, System, calibrations, run_faults
from agents.faults import FaultConfig
from agents.perception import Localisation, ModelLocator, PerceptionAgent
from agents.robot import RobotAgent
from sim.scenario import load_scenario
from uncertainty.ellipse import area95
from uncertainty.gaussian import PoseEstimate

SCENARIO = load_scenario()
CALIBS = calibrations(SCENARIO)
BOTH_VIEWS = np.array([4.7, 3.0, 0.2])       # seen by both overhead cameras


def bid(name: str, area_scale: float, t_loc: float) -> Bid:
    cov = np.diag([area_scale * 1e-4, 1e-4, 1e-4])
    return Bid(name, ("127.0.0.1", 1), "ovr_loc_active", cov, t_loc, float(area95(cov)) * 1e4, {}, 0.0)


def test_award_rules() -> None:
    cfg = CnpConfig(max_t_loc_s=1.0, max_bid_area95_cm2=50.0)
    bids = [bid("a", 4.0, 0.2), bid("b", 2.0, 0.3), bid("busy", 0.5, 3.0)]
    winner, busy, reason = choose(bids, cfg)
    assert winner.bidder == "b" and [b.bidder for b in busy] == ["busy"] and reason is None
    assert choose(bids, cfg, "first_available")[0].bidder == "a"
    assert choose([bid("big", 100.0, 0.1)], cfg)[2] == "declined"
    assert choose([bid("busy", 1.0, 5.0)], cfg)[2] == "too_busy"
    assert choose([], cfg) == (None, [], "no_bids")
    with pytest.raises(ValueError, match="strategy"):
        choose(bids, cfg, "random")


class Failing:
    """A locator whose pipeline always fails."""

    async def __call__(self, robot, model, prior, truth) -> Localisation:
        return Localisation(None, None, "no_pattern", {})


class Hanging:
    """A locator that never returns (a PA that died after the award)."""

    async def __call__(self, robot, model, prior, truth) -> Localisation:
        await asyncio.sleep(3600)
        raise AssertionError("unreachable")


class SlowBidder(PerceptionAgent):
    """A PA whose bid takes longer than the bid window."""

    async def _bid(self, deal):
        await asyncio.sleep(0.4)
        return await super()._bid(deal)


def pa(camera: str, locator=None, cls=PerceptionAgent, cnp: CnpConfig | None = None) -> PerceptionAgent:
    calib = CALIBS[camera]
    return cls(f"pa_{camera}", SCENARIO, camera, calib,
               locator or ModelLocator(SCENARIO, calib, np.random.default_rng(1), 0.005), cnp=cnp)


def robot(pose: np.ndarray = BOTH_VIEWS, cnp: CnpConfig | None = None, name: str = "labmate", **kw) -> RobotAgent:
    prior = PoseEstimate(pose + np.array([0.02, -0.02, 0.02]), np.diag([4e-3, 4e-3, 4e-3]))
    return RobotAgent(SCENARIO, name, prior, pose, cnp=cnp, **kw)


async def system_with(cnp: CnpConfig, *agents) -> System:
    system = System(cnp=cnp, retry=RELIABLE_RETRY)
    await system.__aenter__()
    for agent in agents:
        await system.add(agent)
    for agent in system.ras:
        await agent.wait_for("ovr_loc_active", len(system.pas))
    return system


def run(coro, timeout: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


def test_negotiation_awards_the_smallest_ellipse_and_decides_every_bidder() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.3)
        system = await system_with(cnp, pa("cam_west"), pa("cam_east"), robot(cnp=cnp))
        ra = system.ras[0]
        try:
            prior = ra.estimate
            outcome = await ra.position()
            attempt = outcome.attempts[0]
            best = min(attempt.proposals, key=lambda k: attempt.proposals[k]["area95_cm2"])
            assert outcome.ok and outcome.contractor == best == attempt.awarded
            assert attempt.rejected == [n for n in attempt.candidates if n != best]
            for agent in system.pas:
                deal = agent.contractor.deals[attempt.conv]
                assert deal.decisions == (["accept"] if agent.name == best else ["reject"])
            # the merged estimate is tighter than both the prior and the measurement
            assert area95(ra.estimate.cov) < min(area95(prior.cov), area95(outcome.estimate.cov))
            err = ra.estimate.mean - BOTH_VIEWS
            assert np.hypot(*err[:2]) < 0.1
        finally:
            await system.close()

    run(main())


def test_failure_reruns_without_that_bidder() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.3, reruns=1)
        # cam_east is the better PA at this pose: make it the one that fails
        system = await system_with(cnp, pa("cam_west"), pa("cam_east", Failing()),
                                   robot(np.array([6.6, 3.2, 0.0]), cnp=cnp))
        try:
            outcome = await system.ras[0].position()
            first, second = outcome.attempts
            assert first.awarded == "pa_cam_east" and first.outcome == "failure" and first.reason == "no_pattern"
            assert second.candidates == ["pa_cam_west"] and second.awarded == "pa_cam_west"
            assert outcome.ok and outcome.contractor == "pa_cam_west"
        finally:
            await system.close()

    run(main())


def test_no_result_by_the_deadline_then_fallback() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.2, reruns=1, result_slack=1.0, result_grace_s=0.2)
        system = await system_with(cnp, pa("cam_west", Hanging()), pa("cam_east", Hanging()), robot(cnp=cnp))
        ra = system.ras[0]
        try:
            prior = ra.estimate
            t0 = time.monotonic()
            outcome = await ra.position()
            elapsed = time.monotonic() - t0
            assert not outcome.ok and outcome.reason.startswith("fallback after result_timeout")
            assert [a.outcome for a in outcome.attempts] == ["result_timeout", "result_timeout"]
            assert {a.awarded for a in outcome.attempts} == {"pa_cam_west", "pa_cam_east"}
            assert ra.estimate is prior                                  # the fallback keeps odometry
            t_loc = max(p["t_loc_s"] for a in outcome.attempts for p in a.proposals.values())
            assert elapsed < 2 * (cnp.bid_window_s + t_loc * cnp.result_slack + cnp.result_grace_s) + 0.5
        finally:
            await system.close()

    run(main())


def test_no_bids_has_its_own_path() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.3, reruns=3)
        system = await system_with(cnp, pa("cam_west"), pa("cam_east"), robot(cnp=cnp))
        ra = system.ras[0]
        try:
            ra.estimate = PoseEstimate([40.0, 40.0, 0.0], np.eye(3) * 1e-2)     # far outside every view
            outcome = await ra.position()
            assert not outcome.ok and outcome.reason == "fallback after no_bids"
            assert len(outcome.attempts) == 1                 # nothing to re-run without
            attempt = outcome.attempts[0]
            assert set(attempt.refused) == {"pa_cam_west", "pa_cam_east"} and attempt.rejected == []
            assert "outside" in attempt.refused["pa_cam_west"]
        finally:
            await system.close()

    run(main())


def test_late_proposal_is_rejected_and_the_other_wins() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.2)
        system = await system_with(cnp, pa("cam_west", cls=SlowBidder), pa("cam_east"), robot(cnp=cnp))
        try:
            outcome = await system.ras[0].position()
            attempt = outcome.attempts[0]
            assert attempt.silent == ["pa_cam_west"] and outcome.contractor == "pa_cam_east"
            await asyncio.sleep(0.5)
            deal = system.pas[0].contractor.deals[attempt.conv]
            assert deal.answer[0] == "propose" and deal.decisions == ["reject"] and deal.state == "rejected"
        finally:
            await system.close()

    run(main())


def test_a_manager_refuses_calls_on_the_topic_it_negotiates() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.3, reruns=0, result_slack=1.0, result_grace_s=1.5)
        carrier = robot(np.array([5.0, 2.0, 0.0]), cnp=cnp, name="labmate_b")        # carries landmark 99
        camera_robot = robot(cnp=cnp, renderer=object())       # offers cam_loc_active; never renders here
        system = await system_with(cnp, pa("cam_west", Hanging()), pa("cam_east", Hanging()), camera_robot, carrier)
        try:
            await carrier.wait_for("cam_loc_active", 1)
            busy = asyncio.get_running_loop().create_task(camera_robot.position())   # negotiating, hangs
            await asyncio.sleep(0.4)
            assert camera_robot.manager.negotiating("positioning")
            outcome = await carrier.position()
            assert outcome.attempts[0].refused.get("labmate") == "manager negotiating this topic"
            busy.cancel()
        finally:
            await system.close()

    run(main())


def test_1000_negotiations_at_20_percent_loss() -> None:
    result = run(run_faults(SCENARIO, CALIBS, FaultRun(negotiations=1000, robots=20,
                                                       faults=FaultConfig(loss=0.2, seed=7))), timeout=120)
    print(result)
    assert result["negotiations"] == 1000
    assert result["completion_rate"] >= 0.99
    inv = result["invariants"]
    assert inv["multiple_awards"] == 0 and inv["proposals_decided_twice"] == 0
    assert inv["proposals_undecided"] <= 10                   # counted among the incorrect ones above
    assert result["datagrams"]["retransmitted"] > 0.1 * result["datagrams"]["sent"]     # the loss was real
    assert math.isfinite(result["latency_p99_ms"])
