"""Contract Net for positioning (vispos.agents.contract_net) with robot and MODEL-ONLY perception agents on real
loopback sockets: the award rule, every bidder exactly one accept or reject, the failure paths (failure,
no result by the deadline, no bids, late proposals), loop prevention, and 1 000 negotiations at 20 % loss.

Every test runs on a virtual clock (:func:`vispos.agents.clock.run_virtual`): computation takes no time, only the
protocol's timers do, so what a test sees is what the protocol decides, whatever the machine's load. The
wall-clock figures of the same runs are printed by ``vispos bench agents``."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from scipy.stats import binom

from sim.scenario import load_scenario
from uncertainty.ellipse import area95
from uncertainty.gaussian import PoseEstimate
from vispos.agents import clock
from vispos.agents.contract_net import Bid, CnpConfig, Outcome, choose
from vispos.agents.experiments import RELIABLE_RETRY, FaultRun, System, calibrations, run_faults
from vispos.agents.faults import FaultConfig
from vispos.agents.perception import Localisation, ModelLocator, PerceptionAgent
from vispos.agents.robot import RobotAgent

SCENARIO = load_scenario()
CALIBS = calibrations(SCENARIO)
BOTH_VIEWS = np.array([4.7, 3.0, 0.2])  # seen by both overhead cameras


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
    return cls(
        f"pa_{camera}",
        SCENARIO,
        camera,
        calib,
        locator or ModelLocator(SCENARIO, calib, np.random.default_rng(1), 0.005),
        cnp=cnp,
    )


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
    """Run ``coro`` on a virtual clock, never longer than ``timeout`` virtual seconds."""
    return clock.run_virtual(asyncio.wait_for(coro, timeout))


def assert_decided(system: System, outcome: Outcome) -> None:
    """Every conversation of ``outcome``: the awarded bidder got one accept, every other proposer one reject."""
    for attempt in outcome.attempts:
        for agent in system.pas:
            deal = agent.contractor.deals.get(attempt.conv)
            if deal is None or deal.answer is None or deal.answer[0] != "propose":
                continue
            assert deal.decisions == (["accept"] if agent.name == attempt.awarded else ["reject"]), attempt.conv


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
        system = await system_with(
            cnp, pa("cam_west"), pa("cam_east", Failing()), robot(np.array([6.6, 3.2, 0.0]), cnp=cnp)
        )
        try:
            outcome = await system.ras[0].position()
            first, second = outcome.attempts
            assert first.awarded == "pa_cam_east" and first.outcome == "failure" and first.reason == "no_pattern"
            assert second.candidates == ["pa_cam_west"] and second.awarded == "pa_cam_west"
            assert outcome.ok and outcome.contractor == "pa_cam_west"
            assert_decided(system, outcome)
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
            outcome = await ra.position()
            assert not outcome.ok and outcome.reason.startswith("fallback after result_timeout")
            assert [a.outcome for a in outcome.attempts] == ["result_timeout", "result_timeout"]
            first, second = outcome.attempts
            assert second.candidates == [n for n in first.candidates if n != first.awarded]  # re-run without it
            assert {first.awarded, second.awarded} == {"pa_cam_west", "pa_cam_east"}
            assert ra.estimate is prior  # the fallback keeps odometry
            assert_decided(system, outcome)
            # the manager gives up exactly at the result deadline T_loc * slack + grace after the award (virtual
            # time: the bids and the accept's ack take none)
            for a in outcome.attempts:
                deadline = a.proposals[a.awarded]["t_loc_s"] * cnp.result_slack + cnp.result_grace_s
                assert a.result_s == pytest.approx(a.bids_closed_s + deadline, abs=1e-3)
        finally:
            await system.close()

    run(main())


def test_no_bids_has_its_own_path() -> None:
    async def main() -> None:
        cnp = CnpConfig(bid_window_s=0.3, reruns=3)
        system = await system_with(cnp, pa("cam_west"), pa("cam_east"), robot(cnp=cnp))
        ra = system.ras[0]
        try:
            ra.estimate = PoseEstimate([40.0, 40.0, 0.0], np.eye(3) * 1e-2)  # far outside every view
            outcome = await ra.position()
            assert not outcome.ok and outcome.reason == "fallback after no_bids"
            assert len(outcome.attempts) == 1  # nothing to re-run without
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
        carrier = robot(np.array([5.0, 2.0, 0.0]), cnp=cnp, name="labmate_b")  # carries landmark 99
        camera_robot = robot(cnp=cnp, renderer=object())  # offers cam_loc_active; never renders here
        system = await system_with(cnp, pa("cam_west", Hanging()), pa("cam_east", Hanging()), camera_robot, carrier)
        try:
            await carrier.wait_for("cam_loc_active", 1)
            busy = asyncio.get_running_loop().create_task(camera_robot.position())  # negotiating, hangs
            await asyncio.sleep(0.4)
            assert camera_robot.manager.negotiating("positioning")
            outcome = await carrier.position()
            assert outcome.attempts[0].refused.get("labmate") == "manager negotiating this topic"
            busy.cancel()
        finally:
            await system.close()

    run(main())


class GridModel:
    """A PA's fix model memoised on poses rounded to ``GRID`` (m, m, rad): the protocol, not the model, is under
    test, and the two-level model costs ~35 ms a pose (three per negotiation: two bids and the result)."""

    GRID = 0.01

    def __init__(self, model) -> None:
        self._model = model
        self._memo: dict = {}

    @classmethod
    def of(cls, *args, **kwargs) -> GridModel:
        from sim.fix_models import OverheadFixModel

        return cls(OverheadFixModel.of(*args, **kwargs))

    def __call__(self, poses):
        key = tuple(np.round(np.asarray(poses, dtype=float).reshape(3) / self.GRID).astype(int))
        if key not in self._memo:
            self._memo[key] = self._model(np.asarray(key, dtype=float)[None] * self.GRID)
        return self._memo[key]


@pytest.mark.slow
def test_1000_negotiations_at_20_percent_loss(monkeypatch) -> None:
    monkeypatch.setattr("vispos.agents.perception.OverheadFixModel", GridModel)
    run_cfg = FaultRun(negotiations=1000, robots=20, faults=FaultConfig(loss=0.2, seed=7))
    outcomes: list[Outcome] = []
    result = run(run_faults(SCENARIO, CALIBS, run_cfg, record=outcomes), timeout=600)
    print(result)
    # nothing lost: every negotiation ends with a merged result or a reported fallback; every conversation that
    # awarded a contract ends in a result, a reported failure or a timeout, and a re-run leaves out every
    # bidder that failed before it
    assert result["negotiations"] == len(outcomes) == 1000
    assert result["completed_correctly"] >= 1000 - result["invariants"]["proposals_undecided"]
    for o in outcomes:
        assert o.ok or o.reason.startswith("fallback after ")
        assert (o.attempts[-1].outcome == "inform") == o.ok
        failed: set[str] = set()
        for a in o.attempts:
            assert not failed & set(a.candidates)
            if a.awarded is not None:
                assert a.outcome in ("inform", "failure", "result_timeout", "accept_unanswered")
                failed.add(a.awarded)
    inv = result["invariants"]
    assert inv["conversations"] >= 1000 and inv["multiple_awards"] == 0 and inv["proposals_decided_twice"] == 0
    # Bounds derived from the retransmission schedule (RELIABLE_RETRY, first wait <= 0.06 s, x1.5 after each):
    # one transmission of an exchange gets through both ways with p = 0.8^2. A cfp has 5 transmissions in the
    # 0.5 s bid window, so a PA's bid is missing with p <= 0.36^5; the accept has 8 in its 2 s timeout
    # (unanswered with p <= 0.36^8); the result needs one of the contractor's >= 5 inform transmissions in the
    # >= 0.5 s result grace to arrive (0.2^5). So an attempt fails with q <= 0.36^5 + 0.36^8 + 0.2^5 = 0.0066,
    # and a negotiation falls back only if its first attempt fails: fallbacks <= Binomial(1000, q), here bounded
    # at its 1 - 1e-6 quantile (22). A decision (accept or reject) reaches its bidder unless its >= 8 request
    # transmissions are all lost (0.2^8): undecided proposals <= Binomial(proposals, 0.2^8) at 1 - 1e-6 (2).
    q = 0.36**5 + 0.36**8 + 0.2**5
    assert result["fallbacks"] <= binom.ppf(1 - 1e-6, 1000, q)
    assert result["results"] == sum(o.ok for o in outcomes) == 1000 - result["fallbacks"]
    proposals = sum(len(a.proposals) for o in outcomes for a in o.attempts)
    assert inv["proposals_undecided"] <= binom.ppf(1 - 1e-6, proposals, 0.2**8)
    # the loss was real: a request-answer exchange at 20 % loss each way needs 0.36 / 0.64 = 0.56 retransmissions
    # on average for its 2 new datagrams (0.28 a datagram); 0.1 leaves room for the fire-and-forget broadcasts
    assert result["datagrams"]["retransmitted"] > 0.1 * result["datagrams"]["sent"]
    assert math.isfinite(result["latency_p99_ms"])
