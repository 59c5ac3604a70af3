"""An agent's UDP endpoint: authenticated datagrams, replay window, retransmission, duplicate suppression
(the agents' communication of paper section 4.2 over UDP).

:class:`Endpoint` owns one UDP socket (SO_RCVBUF raised: loopback drops bursts otherwise). Every datagram
received goes through, in order:

1. :func:`vispos.agents.wire.decode` (size, header, HMAC tag before any parsing, envelope and body schema);
2. the receiver check (``"*"`` or this endpoint's name, else ``misaddressed``);
3. the answer cache: a request already answered (same sender, epoch, seq) gets the cached answer re-sent and
   counts as ``duplicates``; the handler does not run again (CoAP-style deduplication);
4. :class:`vispos.agents.wire.ReplayGuard` check, then the deadline (:func:`vispos.agents.wire.check_deadline`);
5. commit to the replay window, count ``accepted``, then dispatch: an answer (``reply_to`` set) to a pending
   :meth:`Endpoint.request` resolves it; a ``"ping"`` is answered by the endpoint itself with a ``"pong"``
   ``{"name", "type" (if the endpoint has an agent type), "epoch", "uptime_s"}``; anything else goes to the
   handler (in its own task), whose non-None return is sent back as the answer and cached.

A datagram failing 1-4 is dropped, counted under its :data:`vispos.agents.wire.DROP_KINDS` kind and logged at debug
level; nothing is raised out of the datagram callback. So ``counters["received"]`` always equals
``counters["accepted"] + counters["duplicates"] + sum(counters[k] for k in DROP_KINDS)``.

Counters (``endpoint.counters``): ``received``, ``accepted``, ``duplicates``, each drop kind, ``sent`` (new
messages: send, request, answers), ``retransmitted`` (request retransmissions), ``answers_resent`` (cached
answers re-sent), ``handler_errors`` (the handler raised or returned something unsendable).
"""

from __future__ import annotations

import asyncio
import logging
import random
import socket
import time
from collections import Counter, OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vispos.agents import clock
from vispos.agents.faults import FaultConfig, FaultyTransport
from vispos.agents.wire import (
    MAX_NAME,
    Envelope,
    Keys,
    ReplayGuard,
    WireError,
    check_deadline,
    decode,
    encode,
    key_list,
)

__all__ = ["Address", "Answer", "Endpoint", "Handler", "NoAnswer", "RetryPolicy", "new_epoch"]

log = logging.getLogger(__name__)

Address = tuple[str, int]
Answer = dict | tuple[str, dict] | None
Handler = Callable[[Envelope, Address], Awaitable[Answer]]
"""``async def handler(env, addr) -> dict | (type, body) | None``: a dict is answered as an ``"ack"``."""

_PENDING = object()
"""Answer-cache marker: the handler of this request is still running."""

_last_epoch = 0


def new_epoch() -> int:
    """A process epoch: ``time.time_ns()``, strictly larger than any earlier one of this process (so an endpoint
    reopened under the same name is seen as restarted, and a restarted process has a larger epoch)."""
    global _last_epoch
    _last_epoch = max(time.time_ns(), _last_epoch + 1)
    return _last_epoch


class NoAnswer(asyncio.TimeoutError):
    """A request got no answer within its timeout (the peer is down, unreachable, or uses another key)."""


@dataclass(frozen=True)
class RetryPolicy:
    """CoAP's confirmable-message schedule (RFC 7252 section 4.8) scaled to loopback: the first wait is
    ``ack_timeout_s`` times a uniform factor in [1, ``random_factor``], each next one ``backoff`` times longer
    (but at most ``max_wait_s``, if given: not in CoAP, for policies with many retransmissions), at most
    ``max_retransmit`` retransmissions; the request's own timeout bounds the whole exchange.

    With the defaults (5 transmissions) an exchange whose datagrams are each lost with probability p fails with
    probability (1 - (1 - p)^2)^5: 0.6 % at p = 0.2; ``max_retransmit=16, max_wait_s=0.5`` makes it 3e-8."""

    ack_timeout_s: float = 0.04
    random_factor: float = 1.5
    backoff: float = 2.0
    max_retransmit: int = 4
    max_wait_s: float | None = None

    def __post_init__(self) -> None:
        if (
            self.ack_timeout_s <= 0
            or self.random_factor < 1
            or self.backoff < 1
            or self.max_retransmit < 0
            or (self.max_wait_s is not None and self.max_wait_s < self.ack_timeout_s)
        ):
            raise ValueError(
                f"RetryPolicy: need ack_timeout_s > 0, random_factor >= 1, backoff >= 1, "
                f"max_retransmit >= 0, max_wait_s >= ack_timeout_s; got {self}"
            )

    def waits(self, rng: random.Random) -> list[float]:
        """The waits (s) after the first transmission and after each retransmission."""
        first = self.ack_timeout_s * rng.uniform(1.0, self.random_factor)
        cap = float("inf") if self.max_wait_s is None else self.max_wait_s
        return [min(first * self.backoff**i, cap) for i in range(self.max_retransmit + 1)]


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: Endpoint) -> None:
        self._endpoint = endpoint
        self.closed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        try:
            self._endpoint._on_datagram(data, addr)
        except Exception:  # never raise into the event loop: count and log the bug
            self._endpoint.counters["internal_errors"] += 1
            log.exception("%s: unexpected error on a datagram from %s", self._endpoint.name, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("%s: socket error %s (ignored: UDP gives no reliable error reports)", self._endpoint.name, exc)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


class Endpoint:
    """One agent's authenticated UDP endpoint (see the module docstring). Create with :meth:`open`."""

    def __init__(
        self,
        name: str,
        key: Keys,
        handler: Handler,
        *,
        epoch: int,
        agent_type: str | None,
        retry: RetryPolicy,
        answer_cache: int,
        replay_state: str | Path | None = None,
    ) -> None:
        self.name = name
        self.agent_type = agent_type
        self.epoch = epoch
        self.retry = retry
        self.counters: Counter[str] = Counter()
        self.faults: FaultyTransport | None = None
        self._key = key
        self._handler = handler
        self._guard = ReplayGuard(path=replay_state)
        self._answers: OrderedDict[tuple[str, int, int], Any] = OrderedDict()
        self._answer_cache = answer_cache
        self._pending: dict[int, tuple[asyncio.Future[Envelope], str, str]] = {}
        self._tasks: set[asyncio.Task] = set()
        self._seq = 0
        self._rng = random.Random(epoch)
        self._started = clock.now()
        self._closed = False
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _Protocol | None = None
        self._address: Address = ("", 0)

    @classmethod
    async def open(
        cls,
        name: str,
        key: Keys,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        handler: Handler,
        faults: FaultConfig | None = None,
        rcvbuf: int = 4 << 20,
        retry: RetryPolicy | None = None,
        agent_type: str | None = None,
        epoch: int | None = None,
        answer_cache: int = 4096,
        replay_state: str | Path | None = None,
    ) -> Endpoint:
        """Bind a UDP socket on ``host:port`` (0: any free port) for agent ``name`` with the shared ``key`` (or the
        keys of a rotation: it signs with the first and accepts each).

        ``faults`` injects seeded faults on send; ``rcvbuf`` is the requested SO_RCVBUF (bytes, capped by the
        kernel's rmem_max); ``agent_type`` goes into the pong; ``epoch`` defaults to :func:`new_epoch`;
        ``answer_cache`` bounds the number of cached answers; ``replay_state`` a file that keeps the replay
        windows across restarts (:class:`vispos.agents.wire.ReplayGuard`). Raises ValueError for a bad name, key or
        replay state, OSError if the address cannot be bound."""
        if not isinstance(name, str) or not 0 < len(name) <= MAX_NAME or name == "*":
            raise ValueError(f"endpoint name: a string of 1..{MAX_NAME} characters other than '*', got {name!r}")
        try:
            key_list(key)
        except ValueError as exc:
            raise ValueError(f"endpoint {name}: {exc}") from None
        loop = asyncio.get_running_loop()
        self = cls(
            name,
            key,
            handler,
            epoch=new_epoch() if epoch is None else epoch,
            agent_type=agent_type,
            retry=retry or RetryPolicy(),
            answer_cache=answer_cache,
            replay_state=replay_state,
        )
        sock = None
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            sock.bind(sockaddr)
            sock.setblocking(False)
            self._transport, self._protocol = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        except OSError as exc:
            if sock is not None:
                sock.close()
            message = f"endpoint {name}: cannot bind UDP {host}:{port}: {exc.strerror or exc}"
            raise (OSError(exc.errno, message) if exc.errno else OSError(message)) from exc
        if faults is not None:
            self.faults = FaultyTransport(self._transport, faults, loop)
        self._address = tuple(sock.getsockname()[:2])
        log.debug("%s: listening on %s:%d (epoch %d)", name, *self._address, self.epoch)
        return self

    @property
    def address(self) -> Address:
        """The bound ``(host, port)``."""
        return self._address

    @property
    def uptime_s(self) -> float:
        """Seconds since :meth:`open`."""
        return clock.now() - self._started

    async def __aenter__(self) -> Endpoint:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop: cancel running handlers, fail pending requests with :class:`NoAnswer`, close the socket."""
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for future, _conv, _receiver in self._pending.values():
            if not future.done():
                future.set_exception(NoAnswer(f"endpoint {self.name} closed before the answer came"))
        if self.faults is not None:
            self.faults.close()
        if self._transport is not None:
            self._transport.close()
            await self._protocol.closed

    def snapshot(self) -> dict[str, Any]:
        """A copy of the state received datagrams can change: the replay windows and the answer cache
        ((sender, epoch, seq) -> the answer datagram, or a marker while the handler runs)."""
        return {"replay": self._guard.snapshot(), "answers": dict(self._answers)}

    # -- sending -------------------------------------------------------------------------------------------------

    def _seal(
        self, type: str, receiver: str, conv: str, body: dict, deadline: float, reply_to: int | None
    ) -> tuple[Envelope, bytes]:
        if self._closed:
            raise RuntimeError(f"endpoint {self.name} is closed")
        self._seq += 1
        env = Envelope(
            type=type,
            sender=self.name,
            receiver=receiver,
            conv=conv,
            seq=self._seq,
            epoch=self.epoch,
            deadline=deadline,
            body=body,
            reply_to=reply_to,
        )
        data = encode(env, self._key)
        self.counters["sent"] += 1
        return env, data

    def _transmit(self, data: bytes, addr: tuple) -> None:
        if self._closed:
            return
        (self.faults or self._transport).sendto(data, addr)

    def send(
        self,
        addr: Address,
        type: str,
        receiver: str,
        conv: str,
        body: dict,
        deadline: float = 0.0,
        *,
        reply_to: int | None = None,
    ) -> Envelope:
        """Send one message to ``addr``, fire-and-forget (no answer awaited, no retransmission); returns the
        envelope sent. Raises :class:`vispos.agents.wire.WireError` for a body the schema refuses or an oversized
        datagram."""
        env, data = self._seal(type, receiver, conv, body, deadline, reply_to)
        self._transmit(data, addr)
        return env

    async def request(
        self,
        addr: Address,
        type: str,
        receiver: str,
        conv: str,
        body: dict,
        *,
        timeout: float = 1.0,
        deadline: float = 0.0,
    ) -> Envelope:
        """Send a message that needs an answer and return the answer (the first message from ``receiver``, or
        from anyone if it is ``"*"``, with ``reply_to`` = this message's seq and the same ``conv``).
        Retransmits the same datagram on the :class:`RetryPolicy` schedule; raises :class:`NoAnswer` (an
        ``asyncio.TimeoutError``) after ``timeout`` seconds (monotonic clock) or at ``deadline`` (UNIX time) if
        that comes first."""
        env, data = self._seal(type, receiver, conv, body, deadline, None)
        budget = timeout if not deadline else min(timeout, deadline - clock.wall())
        end = clock.now() + budget
        future: asyncio.Future[Envelope] = asyncio.get_running_loop().create_future()
        self._pending[env.seq] = (future, conv, receiver)
        transmissions = 0
        try:
            for i, wait in enumerate(self.retry.waits(self._rng)):
                remaining = end - clock.now()
                if remaining <= 0:
                    break
                if i:
                    self.counters["retransmitted"] += 1
                self._transmit(data, addr)
                transmissions += 1
                last = i == self.retry.max_retransmit
                done, _ = await asyncio.wait({future}, timeout=remaining if last else min(wait, remaining))
                if done:
                    return future.result()
        finally:
            self._pending.pop(env.seq, None)
        raise NoAnswer(
            f"{self.name}: no answer from {receiver} at {addr[0]}:{addr[1]} to {type!r} within "
            f"{timeout:g} s ({transmissions} transmission(s); a peer with another key looks the same)"
        )

    # -- receiving -----------------------------------------------------------------------------------------------

    def _on_datagram(self, data: bytes, addr: tuple) -> None:
        self.counters["received"] += 1
        try:
            env = decode(data, self._key)
            if env.receiver not in ("*", self.name):
                raise WireError("misaddressed", f"{env.type} from {env.sender} for {env.receiver!r}")
            key = (env.sender, env.epoch, env.seq)
            cached = self._answers.get(key)
            if cached is not None:
                self.counters["duplicates"] += 1
                if cached is not _PENDING:
                    self.counters["answers_resent"] += 1
                    self._transmit(cached, addr)
                return
            self._guard.check(env.sender, env.epoch, env.seq)
            check_deadline(env)
        except WireError as exc:
            self.counters[exc.kind] += 1
            log.debug("%s: dropped a datagram from %s: %s", self.name, addr, exc)
            return
        self._guard.commit(env.sender, env.epoch, env.seq)
        self.counters["accepted"] += 1
        self._dispatch(env, addr)

    def _dispatch(self, env: Envelope, addr: tuple) -> None:
        if env.reply_to is not None:
            future, conv, receiver = self._pending.get(env.reply_to, (None, "", ""))
            if future is not None and not future.done() and conv == env.conv and receiver in ("*", env.sender):
                future.set_result(env)
                return
        if env.type == "ping":
            body = {"name": self.name, "epoch": self.epoch, "uptime_s": self.uptime_s}
            if self.agent_type is not None:
                body["type"] = self.agent_type
            self._answer(env, addr, ("pong", body))
            return
        self._answers[(env.sender, env.epoch, env.seq)] = _PENDING
        task = asyncio.get_running_loop().create_task(self._run_handler(env, addr))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _run_handler(self, env: Envelope, addr: tuple) -> None:
        key = (env.sender, env.epoch, env.seq)
        try:
            result = await self._handler(env, addr)
            if result is not None:
                self._answer(env, addr, result)
                return
        except asyncio.CancelledError:
            self._answers.pop(key, None)
            raise
        except Exception as exc:  # a bug in the handler must not stop the agent
            self.counters["handler_errors"] += 1
            log.warning("%s: handler failed on %s from %s: %r", self.name, env.type, env.sender, exc, exc_info=True)
        self._answers.pop(key, None)

    def _answer(self, env: Envelope, addr: tuple, result: Answer) -> None:
        """Send ``result`` (a body for an ``"ack"``, or ``(type, body)``) as the answer to ``env`` and cache it."""
        if isinstance(result, dict):
            type_, body = "ack", result
        elif isinstance(result, tuple) and len(result) == 2:
            type_, body = result
        else:
            raise TypeError(f"a handler returns a dict, a (type, body) pair or None, not {type(result).__name__}")
        _, data = self._seal(type_, env.sender, env.conv, body, 0.0, env.seq)
        key = (env.sender, env.epoch, env.seq)
        self._answers[key] = data
        self._answers.move_to_end(key)
        while len(self._answers) > self._answer_cache:
            self._answers.popitem(last=False)
        self._transmit(data, addr)
