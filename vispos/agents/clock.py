"""The agents' clock: every timer of :mod:`agents` reads the time of the running event loop, so a loop with a
virtual clock makes the protocol's timing independent of how fast (or how loaded) the machine is.

* :func:`now` is the loop's monotonic time (``loop.time()``; ``time.monotonic()`` outside a loop), the one
  every timeout, retransmission, bid window, result deadline, heartbeat and directory TTL of the agents is
  measured on; :func:`wall` the matching UNIX time (the envelope's ``deadline`` crosses processes, so it is a
  wall-clock time). ``asyncio.sleep``, ``asyncio.wait_for`` and ``loop.call_later`` already follow the loop.
* With an ordinary asyncio loop these are the real clocks (the default: agents in separate processes, the
  ``vispos negotiate`` and ``vispos bench agents`` figures).
* :class:`VirtualTimeLoop` is an asyncio loop whose clock only moves when the loop has nothing to do: when no
  callback is ready, no socket is readable and no executor job is running, it jumps to the next timer instead
  of waiting for it. Computation (the models, HMAC, JSON) then takes no time at all, datagrams on loopback
  arrive at once, and only the protocol's own timers (retransmission waits, bid windows, deadlines, seeded
  fault delays, simulated service times) make time pass. A test run on it asserts what the protocol does, not
  how fast the machine is: a retransmission fires because its datagram was lost, never because the process
  was descheduled. :func:`run_virtual` runs a coroutine on one.

Real sockets stay real: a datagram sent on loopback is in the receiver's queue when ``sendto`` returns, and
the loop polls its sockets before every jump, so no message is overtaken by a timer that should not fire.
"""

from __future__ import annotations

import asyncio
import selectors
import time
from collections.abc import Coroutine
from typing import Any, TypeVar

__all__ = ["VirtualTimeLoop", "now", "run_virtual", "wall"]

T = TypeVar("T")


def now() -> float:
    """Monotonic seconds on the running loop's clock (``time.monotonic()`` when no loop runs)."""
    try:
        return asyncio.get_running_loop().time()
    except RuntimeError:
        return time.monotonic()


def wall() -> float:
    """UNIX seconds on the running loop's clock: ``time.time()``, or the virtual wall time of a
    :class:`VirtualTimeLoop`."""
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        return time.time()
    return loop.wall() if isinstance(loop, VirtualTimeLoop) else time.time()


class _JumpingSelector(selectors.BaseSelector):
    """The loop's selector: polls the real one, and instead of blocking moves the loop's virtual clock on."""

    def __init__(self, loop: VirtualTimeLoop, inner: selectors.BaseSelector) -> None:
        self._loop = loop
        self._inner = inner

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.modify(fileobj, events, data)

    def get_key(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.get_key(fileobj)

    def get_map(self) -> Any:
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        events = self._inner.select(0)
        if events or timeout == 0:
            return events
        if self._loop.executor_jobs or timeout is None:
            # a thread is working (its result wakes the loop) or no timer is due: wait in real time, the
            # virtual clock stands still (work costs no virtual time)
            return self._inner.select(None if timeout is None else self._loop.real_wait_s)
        self._loop.advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on a virtual clock (module docstring). ``start`` is its initial monotonic time
    (default: the real one now); its wall time starts at the real UNIX time."""

    real_wait_s = 0.05
    """How long one real wait for an executor job lasts before the loop looks again (s)."""

    def __init__(self, start: float | None = None) -> None:
        self._virtual = time.monotonic() if start is None else float(start)
        self._wall_offset = time.time() - self._virtual
        self.executor_jobs = 0
        super().__init__(_JumpingSelector(self, selectors.DefaultSelector()))

    def time(self) -> float:
        """The virtual monotonic time (s)."""
        return self._virtual

    def wall(self) -> float:
        """The virtual UNIX time (s)."""
        return self._virtual + self._wall_offset

    def advance(self, seconds: float) -> None:
        """Move the clock ``seconds`` on (the loop does it itself when idle)."""
        if seconds < 0:
            raise ValueError(f"time only moves forward, got {seconds}")
        self._virtual += seconds

    def run_in_executor(self, executor: Any, func: Any, *args: Any) -> asyncio.Future:
        """As the base loop's, counting running jobs (the clock stands still while one runs)."""
        future = super().run_in_executor(executor, func, *args)
        self.executor_jobs += 1

        def finished(_future: asyncio.Future) -> None:
            self.executor_jobs -= 1

        future.add_done_callback(finished)
        return future


def run_virtual(coro: Coroutine[Any, Any, T]) -> T:
    """Run ``coro`` to completion on a fresh :class:`VirtualTimeLoop` (like ``asyncio.run``)."""
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(coro)
