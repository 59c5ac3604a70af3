"""Seeded fault injection on send: loss, duplication, reordering, delay and bit flips .

An :class:`vispos.agents.transport.Endpoint` opened with ``faults=FaultConfig(...)`` sends every datagram through a
:class:`FaultyTransport`, which decides its fate with one seeded :class:`random.Random`. Each ``sendto`` draws
the same number of variates whatever happens, so the sequence of fates depends only on the seed and on the
order of the sends.
"""

from __future__ import annotations

import asyncio
import random
from collections import Counter
from dataclasses import dataclass

__all__ = ["FaultConfig", "FaultyTransport"]


@dataclass(frozen=True)
class FaultConfig:
    """Per-datagram fault probabilities (each in [0, 1]) and delays (s).

    ``loss``: the datagram is not sent. ``duplicate``: it is sent twice (each copy then meets its own bit flip,
    delay and reordering). ``bitflip``: one random bit of the copy is inverted. ``delay_s=(lo, hi)``: the copy
    leaves after a uniform delay in [lo, hi]. ``reorder``: the copy is held back and leaves just after the next
    datagram (or after ``reorder_hold_s`` if none follows), so the two swap places."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: tuple[float, float] = (0.0, 0.0)
    bitflip: float = 0.0
    seed: int = 0
    reorder_hold_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "bitflip"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"FaultConfig.{name}: a probability in [0, 1], got {value}")
        lo, hi = self.delay_s
        if not 0.0 <= lo <= hi:
            raise ValueError(f"FaultConfig.delay_s: need 0 <= lo <= hi, got {self.delay_s}")
        if self.reorder_hold_s < 0.0:
            raise ValueError(f"FaultConfig.reorder_hold_s: need >= 0, got {self.reorder_hold_s}")


class FaultyTransport:
    """Wraps an asyncio datagram transport's ``sendto`` with the faults of ``config``; ``stats`` counts them
    (``lost``, ``duplicated``, ``flipped``, ``delayed``, ``reordered``, ``delivered``: copies handed to the
    socket)."""

    def __init__(
        self, transport: asyncio.DatagramTransport, config: FaultConfig, loop: asyncio.AbstractEventLoop
    ) -> None:
        self._transport = transport
        self._config = config
        self._loop = loop
        self._rng = random.Random(config.seed)
        self._held: list[tuple[bytes, tuple, asyncio.TimerHandle]] = []
        self._timers: set[asyncio.TimerHandle] = set()
        self.stats: Counter[str] = Counter()

    def sendto(self, data: bytes, addr: tuple) -> None:
        """Send ``data`` to ``addr`` with this datagram's faults."""
        rng, cfg = self._rng, self._config
        lost, duplicated = rng.random() < cfg.loss, rng.random() < cfg.duplicate
        copies = []
        for _ in range(2):  # draw for two copies always, so the stream of variates is outcome-independent
            flip, bit = rng.random() < cfg.bitflip, rng.randrange(8 * len(data)) if data else 0
            delay, reorder = rng.uniform(*cfg.delay_s), rng.random() < cfg.reorder
            copies.append((flip, bit, delay, reorder))
        if lost:
            self.stats["lost"] += 1
            return
        if duplicated:
            self.stats["duplicated"] += 1
        for flip, bit, delay, reorder in copies[: 1 + duplicated]:
            copy = data
            if flip:
                self.stats["flipped"] += 1
                mutable = bytearray(data)
                mutable[bit // 8] ^= 1 << (bit % 8)
                copy = bytes(mutable)
            if reorder:
                self.stats["reordered"] += 1
                handle = self._loop.call_later(cfg.reorder_hold_s, self._release, copy)
                self._held.append((copy, addr, handle))
            elif delay > 0.0:
                self.stats["delayed"] += 1
                self._deliver_after(delay, copy, addr)
            else:
                self._deliver(copy, addr)
                self._flush_held()

    def _deliver(self, data: bytes, addr: tuple) -> None:
        self.stats["delivered"] += 1
        self._transport.sendto(data, addr)

    def _deliver_after(self, delay: float, data: bytes, addr: tuple) -> None:
        def fire() -> None:
            self._timers.discard(handle)
            self._deliver(data, addr)

        handle = self._loop.call_later(delay, fire)
        self._timers.add(handle)

    def _flush_held(self) -> None:
        held, self._held = self._held, []
        for data, addr, handle in held:
            handle.cancel()
            self._deliver(data, addr)

    def _release(self, data: bytes) -> None:
        """A held datagram whose successor did not come within ``reorder_hold_s``: send it now."""
        for i, (held, addr, _handle) in enumerate(self._held):
            if held is data:
                del self._held[i]
                self._deliver(held, addr)
                return

    def close(self) -> None:
        """Forget held and delayed datagrams (they are lost with the endpoint)."""
        for _data, _addr, handle in self._held:
            handle.cancel()
        for handle in self._timers:
            handle.cancel()
        self._held.clear()
        self._timers.clear()
