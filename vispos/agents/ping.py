"""``vispos agent ping HOST:PORT``: an authenticated liveness probe of a running agent.

The client opens a throw-away :class:`vispos.agents.transport.Endpoint`, sends a ``"ping"`` to receiver ``"*"`` (it
need not know the agent's name) and waits for the ``"pong"`` that every Endpoint answers by itself:
``{"name", "type" (if the agent has one), "epoch", "uptime_s"}``. The ping is retransmitted on the endpoint's
:class:`vispos.agents.transport.RetryPolicy` schedule. A wrong key looks exactly like a dead agent (the agent drops
the datagram as ``forged`` and says nothing), so the timeout error names both causes.
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
from typing import Any

from vispos.agents.transport import Endpoint, NoAnswer
from vispos.agents.wire import Keys

__all__ = ["parse_address", "ping", "ping_async"]


def parse_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (or ``"[IPv6]:PORT"``) -> ``(host, port)``; ValueError naming ``text`` otherwise."""
    host, sep, port_text = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"address {text!r}: expected HOST:PORT with a port in 1..65535")
    return host, int(port_text)


def _resolve(host: str, port: int) -> tuple[int, tuple[str, int]]:
    if not 0 < port < 65536:
        raise ValueError(f"address {host}:{port}: the port must be in 1..65535")
    try:
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"address {host}:{port}: cannot resolve the host ({exc})") from exc
    return family, (sockaddr[0], sockaddr[1])


async def ping_async(host: str, port: int, key: Keys, timeout: float) -> dict[str, Any]:
    """The agent's pong body plus ``address`` (``"host:port"``) and ``rtt_ms`` (first transmission to answer).

    Raises ValueError for an address that cannot be resolved, :class:`vispos.agents.transport.NoAnswer` (a
    TimeoutError) if no authenticated answer comes within ``timeout`` s."""
    family, addr = _resolve(host, port)

    async def no_requests(_env: Any, _addr: Any) -> None:
        return None

    local = "::" if family == socket.AF_INET6 else "0.0.0.0"
    async with await Endpoint.open(f"ping-{os.getpid()}", key, local, 0, handler=no_requests) as endpoint:
        start = time.monotonic()
        try:
            answer = await endpoint.request(addr, "ping", "*", f"ping-{endpoint.epoch}", {}, timeout=timeout)
        except NoAnswer:
            raise NoAnswer(
                f"no answer from {host}:{port} within {timeout:g} s: no agent is running there, or it "
                f"uses another key (check --key-file)"
            ) from None
        rtt_ms = 1e3 * (time.monotonic() - start)
    if answer.type != "pong":
        raise ValueError(f"{host}:{port} answered a ping with {answer.type!r}, not 'pong'")
    return {**answer.body, "address": f"{host}:{port}", "rtt_ms": rtt_ms}


def ping(host: str, port: int, key: Keys, timeout: float) -> dict[str, Any]:
    """Blocking :func:`ping_async` (runs its own event loop; call :func:`ping_async` from async code)."""
    return asyncio.run(ping_async(host, port, key, timeout))
