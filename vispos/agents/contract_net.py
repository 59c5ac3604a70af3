"""FIPA Contract Net for positioning (paper section 4.2): manager and contractor state.

One negotiation is one conversation (a unique ``conv`` id):

1. the manager sends ``cfp`` (a request, retransmitted) to each candidate, point to point, with its current pose
   estimate and a reply-by ``deadline`` (the end of the bid window);
2. a contractor answers ``propose`` (the predicted covariance ``C_RA(PA)`` and ``T_loc``) or ``refuse``; the
   answer is the cfp's answer, so a retransmitted cfp gets the cached answer again;
3. the bid window (:attr:`CnpConfig.bid_window_s`) closes when every candidate has answered, or at its end; a
   proposal that comes later is not considered (its bidder is rejected);
4. bids with ``T_loc`` above :attr:`CnpConfig.max_t_loc_s` are dropped (too busy); the award goes to the
   smallest 95 % ellipse (eq. 15-17) among the others (strategy ``"smallest_area"``), or, for the paper's
   naive comparison, to the first proposer in directory order (``"first_available"``). The winner gets
   ``accept``; every other candidate that did not refuse gets ``reject`` (so every bidder gets exactly one
   accept or reject; at most one accept per conversation);
5. the contractor answers the accept with an ack at once, does the work and sends ``inform`` (pose and
   covariance) or ``failure`` peer to peer (a request: the manager acks it). The manager waits until the
   result deadline ``T_loc * result_slack + result_grace_s`` after the award.

Failures have their own paths: no proposal at all ("no_bids"), no acceptable proposal ("declined"), the
award not acknowledged ("accept_unanswered"), no result by the deadline ("result_timeout") or a ``failure``
from the contractor: the manager re-runs the negotiation (a new conversation) without that bidder, up to
:attr:`CnpConfig.reruns` times, then falls back (the robot keeps its odometry estimate). A manager does not
accept calls on the topic it is negotiating (the paper's loop prevention): :meth:`Manager.negotiating`.

Every timeout is a :class:`CnpConfig` field; elapsed times use :func:`vispos.agents.clock.now`; deadlines on the wire
are
UNIX times (the envelope's ``deadline``).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
from collections import Counter
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from uncertainty.ellipse import area95
from uncertainty.gaussian import PoseEstimate
from vispos.agents import clock
from vispos.agents.directory import AgentInfo

__all__ = [
    "STRATEGIES",
    "TOPIC_POSITIONING",
    "Attempt",
    "Bid",
    "Call",
    "CnpConfig",
    "Contractor",
    "Deal",
    "Manager",
    "Outcome",
    "choose",
]

log = logging.getLogger(__name__)

TOPIC_POSITIONING = "positioning"
"""The topic of every positioning call (the paper's "type of information/action")."""

STRATEGIES = ("smallest_area", "first_available")
"""Award rules: the smallest predicted 95 % ellipse (the paper's negotiation), or the first proposer in
directory order (the naive "first available" PA of Fig. 9)."""

_CM2_PER_M2 = 1e4


@dataclass(frozen=True)
class CnpConfig:
    """Timing and award parameters of the Contract Net (s unless stated).

    ``bid_window_s``: how long the manager collects bids (closed early when all answered). ``max_t_loc_s``:
    bids promising a longer T_loc are too busy. ``max_bid_area95_cm2``: with ``smallest_area`` the manager
    declines every bid when even the best one predicts a larger ellipse (it asks again later).
    ``result_slack`` and ``result_grace_s``: the result deadline after the award is ``T_loc * result_slack +
    result_grace_s``. ``message_timeout_s``: one accept / reject / inform exchange (retransmitted inside).
    ``reruns``: negotiations without a failed bidder before the fallback. ``proposal_ttl_s``: a contractor
    forgets a proposal neither accepted nor rejected by then.
    """

    bid_window_s: float = 0.3
    max_t_loc_s: float = 5.0
    max_bid_area95_cm2: float = math.inf
    result_slack: float = 1.5
    result_grace_s: float = 0.5
    message_timeout_s: float = 1.5
    reruns: int = 1
    proposal_ttl_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("bid_window_s", "max_t_loc_s", "result_slack", "message_timeout_s", "proposal_ttl_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CnpConfig.{name} must be positive, got {getattr(self, name)}")
        if self.result_grace_s < 0 or self.reruns < 0 or not self.max_bid_area95_cm2 > 0:
            raise ValueError(f"CnpConfig: need result_grace_s >= 0, reruns >= 0, max_bid_area95_cm2 > 0; got {self}")


@dataclass(frozen=True)
class Bid:
    """A proposal as the manager sees it: bidder, its address, the task, the predicted covariance, T_loc (s),
    the 95 % area (cm²), the whole body and when it arrived (s after the cfp)."""

    bidder: str
    address: tuple[str, int]
    task: str
    cov: np.ndarray
    t_loc_s: float
    area95_cm2: float
    body: dict[str, Any]
    arrived_s: float

    @classmethod
    def from_body(cls, bidder: AgentInfo, body: dict[str, Any], arrived_s: float) -> Bid:
        """From a ``propose`` body; the area is recomputed from the covariance (the bidder's own figure is
        informative only)."""
        cov = np.asarray(body["cov"], dtype=float)
        return cls(
            bidder.name,
            bidder.address,
            str(body["task"]),
            cov,
            float(body["t_loc_s"]),
            float(area95(cov)) * _CM2_PER_M2,
            body,
            arrived_s,
        )


def choose(
    bids: Sequence[Bid], config: CnpConfig, strategy: str = "smallest_area"
) -> tuple[Bid | None, list[Bid], str | None]:
    """Pick the award among ``bids`` (in candidate order): ``(winner, too_busy, reason)``; the winner is None
    with reason ``"no_bids"``, ``"too_busy"`` (every bid over ``max_t_loc_s``) or ``"declined"`` (the best
    predicted area over ``max_bid_area95_cm2``; ``smallest_area`` only)."""
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown award strategy {strategy!r}; known: {STRATEGIES}")
    if not bids:
        return None, [], "no_bids"
    busy = [b for b in bids if not b.t_loc_s <= config.max_t_loc_s]
    eligible = [b for b in bids if b.t_loc_s <= config.max_t_loc_s and math.isfinite(b.area95_cm2)]
    if not eligible:
        return None, busy, "too_busy" if busy else "no_bids"
    if strategy == "first_available":
        return eligible[0], busy, None
    best = min(eligible, key=lambda b: (b.area95_cm2, b.t_loc_s, b.bidder))
    if best.area95_cm2 > config.max_bid_area95_cm2:
        return None, busy, "declined"
    return best, busy, None


@dataclass
class Attempt:
    """One conversation as the manager saw it (JSON-ready via :meth:`to_dict`): ``started_at`` the UNIX time of
    the cfp, ``bids_closed_s`` / ``result_s`` seconds after it (monotonic)."""

    conv: str
    candidates: list[str]
    started_at: float = 0.0
    proposals: dict[str, dict[str, float]] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    silent: list[str] = field(default_factory=list)
    too_busy: list[str] = field(default_factory=list)
    awarded: str | None = None
    rejected: list[str] = field(default_factory=list)
    outcome: str | None = None
    reason: str | None = None
    bids_closed_s: float | None = None
    result_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class Outcome:
    """The end of a positioning negotiation, re-runs included: ``ok`` with the contractor's ``estimate``
    (a :class:`PoseEstimate`) and ``result`` body, or not ok with ``reason`` (the fallback); every
    conversation in ``attempts``; ``latency_s`` from the first cfp to the end (monotonic)."""

    ok: bool
    estimate: PoseEstimate | None
    contractor: str | None
    result: dict[str, Any] | None
    reason: str | None
    attempts: list[Attempt]
    latency_s: float

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the estimate as ``{"pose", "cov"}``)."""
        return {
            "ok": self.ok,
            "estimate": None if self.estimate is None else self.estimate.to_dict(),
            "contractor": self.contractor,
            "reason": self.reason,
            "latency_s": self.latency_s,
            "attempts": [a.to_dict() for a in self.attempts],
        }


class Call:
    """The bid phase of one conversation, open until :meth:`award` or :meth:`cancel` (made by
    :meth:`Manager.announce`). ``bids`` in candidate order; ``attempt`` the record."""

    def __init__(
        self,
        manager: Manager,
        conv: str,
        topic: str,
        bids: list[Bid],
        attempt: Attempt,
        t0: float,
        open_: list[AgentInfo],
    ) -> None:
        self.manager = manager
        self.conv = conv
        self.topic = topic
        self.bids = bids
        self.attempt = attempt
        self._t0 = t0
        self._open = open_  # every candidate owed a reject unless awarded (proposers and silent)
        self._closed = False

    def choose(self, strategy: str = "smallest_area") -> tuple[Bid | None, str | None]:
        """The award :func:`choose` would make (records the too-busy bidders)."""
        winner, busy, reason = choose(self.bids, self.manager.config, strategy)
        self.attempt.too_busy = [b.bidder for b in busy]
        return winner, reason

    async def award(self, bid: Bid, body: dict[str, Any] | None = None) -> tuple[dict[str, Any] | None, str]:
        """Accept ``bid`` (with ``body`` added to the accept), reject every other open candidate and wait for
        the result: ``(inform body, "inform")`` or ``(None | failure body, outcome)`` with outcome
        ``"failure"``, ``"result_timeout"`` or ``"accept_unanswered"``."""
        if self._closed:
            raise RuntimeError(f"conversation {self.conv} is already closed")
        self._closed = True
        m = self.manager
        cfg = m.config
        self.attempt.awarded = bid.bidder
        future: asyncio.Future = asyncio.get_running_loop().create_future()
        m._results[self.conv] = (bid.bidder, future)
        others = [a for a in self._open if a.name != bid.bidder]
        rejects = asyncio.gather(*(self._reject(a, "not awarded") for a in others))
        t_award = clock.now()
        try:
            try:
                answer = await m.endpoint.request(
                    bid.address,
                    "accept",
                    bid.bidder,
                    self.conv,
                    {"task": bid.task, **(body or {})},
                    timeout=cfg.message_timeout_s,
                )
            except TimeoutError:
                return None, self._done("accept_unanswered", "the award was not acknowledged")
            if answer.body.get("ok") is False:
                return None, self._done("failure", str(answer.body.get("detail", "award refused")))
            deadline = bid.t_loc_s * cfg.result_slack + cfg.result_grace_s
            try:
                kind, result = await asyncio.wait_for(future, timeout=max(deadline - (clock.now() - t_award), 0))
            except TimeoutError:
                return None, self._done("result_timeout", f"no result within {deadline:.3f} s of the award")
            if kind == "inform":
                return result, self._done("inform", None)
            return result, self._done("failure", str(result.get("reason", "failure")))
        finally:
            m._results.pop(self.conv, None)
            await rejects
            m._release(self.topic)

    async def cancel(self, reason: str) -> None:
        """Reject every open candidate (no award)."""
        if self._closed:
            return
        self._closed = True
        try:
            await asyncio.gather(*(self._reject(a, reason) for a in self._open))
            self._done(reason, reason)
        finally:
            self.manager._release(self.topic)

    def _done(self, outcome: str, reason: str | None) -> str:
        self.attempt.outcome = outcome
        self.attempt.reason = reason
        self.attempt.result_s = round(clock.now() - self._t0, 6)
        return outcome

    async def _reject(self, agent: AgentInfo, reason: str) -> None:
        self.attempt.rejected.append(agent.name)
        with contextlib.suppress(TimeoutError):
            await self.manager.endpoint.request(
                agent.address,
                "reject",
                agent.name,
                self.conv,
                {"reason": reason},
                timeout=self.manager.config.message_timeout_s,
            )


class Manager:
    """The manager side of the Contract Net on an ``vispos.agents.transport.Endpoint`` (module docstring). The
    owner's handler passes ``inform`` and ``failure`` messages to :meth:`handle`."""

    def __init__(self, endpoint: Any, config: CnpConfig | None = None) -> None:
        self.endpoint = endpoint
        self.config = config or CnpConfig()
        self._results: dict[str, tuple[str, asyncio.Future]] = {}
        self._topics: Counter[str] = Counter()
        self._ids = itertools.count(1)

    def negotiating(self, topic: str) -> bool:
        """Whether a negotiation on ``topic`` is open (calls on it are refused)."""
        return self._topics[topic] > 0

    def _release(self, topic: str) -> None:
        self._topics[topic] -= 1

    def handle(self, env: Any) -> dict[str, Any] | None:
        """An ``inform`` / ``failure`` from the awarded contractor resolves the conversation; anything else for
        an unknown conversation (a late result) is acknowledged and ignored."""
        if env.type not in ("inform", "failure"):
            return None
        pending = self._results.get(env.conv)
        if pending is None or pending[0] != env.sender:
            return {"ok": False, "detail": "no open award in this conversation"}
        if not pending[1].done():
            pending[1].set_result((env.type, env.body))
        return {"ok": True}

    async def announce(
        self,
        topic: str,
        candidates: Sequence[tuple[AgentInfo, str]],
        body: dict[str, Any],
        window_s: float | None = None,
    ) -> Call:
        """Send the cfp ``body`` (plus ``task`` and ``topic``) to each ``(agent, task)`` and collect the bids
        for ``window_s`` (default the config's bid window), closing early when all have answered."""
        window = self.config.bid_window_s if window_s is None else float(window_s)
        conv = f"{self.endpoint.name}/{self.endpoint.epoch}/{next(self._ids)}"
        attempt = Attempt(conv, [a.name for a, _ in candidates], clock.wall())
        self._topics[topic] += 1
        t0 = clock.now()
        deadline = clock.wall() + window
        loop = asyncio.get_running_loop()
        tasks = {
            loop.create_task(
                self.endpoint.request(
                    a.address,
                    "cfp",
                    a.name,
                    conv,
                    {**body, "task": task, "topic": topic},
                    timeout=window,
                    deadline=deadline,
                )
            ): a
            for a, task in candidates
        }
        if tasks:
            await asyncio.wait(tasks, timeout=window)
        attempt.bids_closed_s = round(clock.now() - t0, 6)
        bids: list[Bid] = []
        open_: list[AgentInfo] = []
        for task, agent in tasks.items():
            if not task.done() or task.cancelled() or task.exception() is not None:
                task.cancel()
                attempt.silent.append(agent.name)
                open_.append(agent)
                continue
            env = task.result()
            if env.type == "propose":
                bid = Bid.from_body(agent, env.body, round(clock.now() - t0, 6))
                bids.append(bid)
                attempt.proposals[agent.name] = {
                    "area95_cm2": bid.area95_cm2,
                    "t_loc_s": bid.t_loc_s,
                    **({"steps": env.body["steps"]} if "steps" in env.body else {}),
                }
                open_.append(agent)
            else:
                attempt.refused[agent.name] = str(env.body.get("reason", env.type))
        await asyncio.gather(*tasks, return_exceptions=True)
        bids.sort(key=lambda b: attempt.candidates.index(b.bidder))
        return Call(self, conv, topic, bids, attempt, t0, open_)

    async def negotiate(
        self,
        topic: str,
        candidates: Callable[[set[str]], Sequence[tuple[AgentInfo, str]]],
        body: dict[str, Any],
        *,
        strategy: str = "smallest_area",
        award_body: dict[str, Any] | None = None,
        result: Callable[[dict[str, Any]], PoseEstimate] = PoseEstimate.from_dict,
    ) -> Outcome:
        """The whole negotiation with re-runs (module docstring). ``candidates(excluded)`` gives the
        ``(agent, task)`` pairs to call, without the names in ``excluded`` (the bidders that failed);
        ``result`` turns an inform body into the estimate."""
        t0 = clock.now()
        excluded: set[str] = set()
        attempts: list[Attempt] = []
        reason = "no_bids"
        for _ in range(self.config.reruns + 1):
            call = await self.announce(topic, candidates(excluded), body)
            attempts.append(call.attempt)
            winner, reason = call.choose(strategy)
            if winner is None:
                await call.cancel(reason)
                break  # no bidder failed: nothing to re-run without
            answer, outcome = await call.award(winner, award_body)
            if outcome == "inform" and answer is not None:
                try:
                    estimate = result(answer)
                except (KeyError, ValueError) as exc:
                    reason = f"bad result from {winner.bidder}: {exc}"
                else:
                    return Outcome(True, estimate, winner.bidder, answer, None, attempts, round(clock.now() - t0, 6))
            else:
                reason = f"{outcome} ({winner.bidder}): {call.attempt.reason}"
            excluded.add(winner.bidder)
        return Outcome(False, None, None, None, f"fallback after {reason}", attempts, round(clock.now() - t0, 6))


BidFn = Callable[["Deal"], Awaitable[tuple[str, dict[str, Any]]]]
WorkFn = Callable[["Deal", Any], Awaitable[tuple[str, dict[str, Any]]]]


@dataclass
class Deal:
    """A contractor's state of one conversation: ``state`` one of ``bidding``, ``proposed``, ``refused``,
    ``accepted``, ``rejected``, ``done``, ``expired``; the cfp, the answer given, the manager's name and
    address, and ``decisions``: every accept / reject received (the invariant: at most one, exactly one once
    the conversation is over, for a proposal)."""

    conv: str
    manager: str
    address: tuple[str, int]
    cfp: Any
    state: str = "bidding"
    answer: tuple[str, dict[str, Any]] | None = None
    decisions: list[str] = field(default_factory=list)
    context: dict[str, Any] = field(default_factory=dict)
    bid_task: asyncio.Task | None = None


class Contractor:
    """The bidder side (module docstring) on an ``vispos.agents.transport.Endpoint``: ``bid(deal)`` (the cfp is
    ``deal.cfp``) returns ``("propose", body)`` or ``("refuse", body)`` and may keep what the work needs in
    ``deal.context``; ``work(deal, accept_env)`` returns ``("inform", body)`` or ``("failure", body)``;
    ``busy(topic)`` returns a refusal reason or None (a manager negotiating the topic refuses).
    ``on_close(deal)`` is called when a proposal ends without work (rejected or expired)."""

    def __init__(
        self,
        endpoint: Any,
        bid: BidFn,
        work: WorkFn,
        config: CnpConfig | None = None,
        *,
        busy: Callable[[str], str | None] | None = None,
        on_close: Callable[[Deal], Awaitable[None]] | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.config = config or CnpConfig()
        self._bid = bid
        self._work = work
        self._busy = busy
        self._on_close = on_close
        self.deals: dict[str, Deal] = {}
        self._tasks: set[asyncio.Task] = set()

    async def handle(self, env: Any, addr: tuple[str, int]) -> Any:
        """cfp / accept / reject of a conversation; None for other types."""
        if env.type == "cfp":
            return await self._on_cfp(env, addr)
        if env.type in ("accept", "reject"):
            return await self._on_decision(env)
        return None

    async def _on_cfp(self, env: Any, addr: tuple[str, int]) -> tuple[str, dict[str, Any]]:
        deal = self.deals.get(env.conv)
        if deal is not None:  # the same call again (a new message): same answer
            if deal.bid_task is not None:
                await asyncio.shield(deal.bid_task)
            return deal.answer or ("refuse", {"reason": "conversation closed"})
        deal = Deal(env.conv, env.sender, addr, env)
        self.deals[env.conv] = deal
        reason = self._busy(str(env.body.get("topic", TOPIC_POSITIONING))) if self._busy else None
        if reason is not None:
            deal.state, deal.answer = "refused", ("refuse", {"task": env.body["task"], "reason": reason})
            return deal.answer
        deal.bid_task = asyncio.get_running_loop().create_task(self._bid_for(deal))
        return await asyncio.shield(deal.bid_task)

    async def _bid_for(self, deal: Deal) -> tuple[str, dict[str, Any]]:
        try:
            answer = await self._bid(deal)
        except Exception as exc:  # a failing model refuses rather than crash the agent
            log.warning("%s: bid failed in %s: %r", self.endpoint.name, deal.conv, exc, exc_info=True)
            answer = ("refuse", {"task": deal.cfp.body["task"], "reason": f"bid failed: {exc}"})
        deal.answer = answer
        deal.state = "proposed" if answer[0] == "propose" else "refused"
        if deal.state == "proposed":
            asyncio.get_running_loop().call_later(self.config.proposal_ttl_s, self._expire, deal)
        elif self._on_close is not None:
            await self._on_close(deal)
        return answer

    def _expire(self, deal: Deal) -> None:
        if deal.state == "proposed":
            deal.state = "expired"
            if self._on_close is not None:
                self._spawn(self._on_close(deal))

    async def _on_decision(self, env: Any) -> dict[str, Any]:
        deal = self.deals.get(env.conv)
        if deal is None or deal.manager != env.sender:
            return {"ok": False, "detail": "no proposal in this conversation"}
        if deal.bid_task is not None and not deal.bid_task.done():
            await asyncio.shield(deal.bid_task)
        if deal.state == "refused":
            return {"ok": False, "detail": "refused"}
        deal.decisions.append(env.type)
        if deal.state != "proposed":
            return {"ok": False, "detail": f"proposal is {deal.state}"}
        if env.type == "reject":
            deal.state = "rejected"
            if self._on_close is not None:
                await self._on_close(deal)
            return {"ok": True}
        deal.state = "accepted"
        self._spawn(self._perform(deal, env))
        return {"ok": True}

    def _spawn(self, coro: Awaitable[Any]) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _perform(self, deal: Deal, accept: Any) -> None:
        try:
            kind, body = await self._work(deal, accept)
        except Exception as exc:  # the failure path, never a crash
            log.warning("%s: work failed in %s: %r", self.endpoint.name, deal.conv, exc, exc_info=True)
            kind, body = "failure", {"reason": f"{type(exc).__name__}: {exc}"}
        deal.state = "done"
        body = {**body, "task": deal.cfp.body["task"]}
        with contextlib.suppress(TimeoutError):
            await self.endpoint.request(
                deal.address, kind, deal.manager, deal.conv, body, timeout=self.config.message_timeout_s
            )

    async def close(self) -> None:
        """Cancel running work."""
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
