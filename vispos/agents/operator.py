"""The operator agent (OA): the directory service of the system (paper 4.1-4.2; :mod:`vispos.agents.directory`).

"A specific agent in the system is the operator agent (OA), which initializes, configures and monitors robots
and PAs." Its address is known to all. It answers:

* ``register`` (name, type, host, port, tasks; the epoch is the envelope's): adds or refreshes the agent (an
  agent bound to every interface listed at the address its datagram came from,
  :func:`vispos.agents.directory.reachable`) and answers with the whole directory; when the directory changed it
  sends the new version to every agent, point to point (fire-and-forget: a member that missed it is healed by
  its next heartbeat);
* ``heartbeat``: ``{"known": false}`` when the sender is not listed with that epoch (it registers again),
  else ``{"known": true}`` plus the whole directory when the member's version is stale;
* ``deregister``: removes the agent and sends the new directory.

A periodic sweep removes agents silent for more than :attr:`OperatorConfig.ttl_s` (agents that fail
disappear) and sends the new directory.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass
from typing import Any

from vispos.agents import clock
from vispos.agents.directory import DIRECTORY_CONV, AgentInfo, Directory, reachable

__all__ = ["OperatorAgent", "OperatorConfig"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OperatorConfig:
    """``ttl_s``: an agent silent this long is removed (a few member heartbeats); ``sweep_s``: how often."""

    ttl_s: float = 1.6
    sweep_s: float = 0.2


class OperatorAgent:
    """The OA (module docstring)."""

    kind = "oa"

    def __init__(self, name: str = "oa", config: OperatorConfig | None = None) -> None:
        self.name = name
        self.config = config or OperatorConfig()
        self.directory = Directory(self.config.ttl_s)
        self.endpoint: Any = None
        self.expired: list[str] = []
        self._sweeper: asyncio.Task | None = None

    async def start(
        self,
        key: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        faults: Any = None,
        retry: Any = None,
        replay_state: Any = None,
    ) -> None:
        """Open the endpoint (its replay windows kept in the file ``replay_state``, if given) and start the
        expiry sweep."""
        from vispos.agents.transport import Endpoint

        self.endpoint = await Endpoint.open(
            self.name,
            key,
            host,
            port,
            handler=self._handle,
            faults=faults,
            retry=retry,
            agent_type=self.kind,
            replay_state=replay_state,
        )
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep())

    @property
    def address(self) -> tuple[str, int]:
        """The OA's ``(host, port)``."""
        return self.endpoint.address

    async def close(self) -> None:
        """Stop the sweep and close the endpoint."""
        if self._sweeper is not None:
            self._sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sweeper
        if self.endpoint is not None:
            await self.endpoint.close()

    def broadcast(self) -> None:
        """Send the current directory to every listed agent."""
        body = self.directory.snapshot()
        for agent in self.directory.agents():
            self.endpoint.send(agent.address, "directory", agent.name, DIRECTORY_CONV, body)

    async def _handle(self, env: Any, addr: tuple[str, int]) -> dict[str, Any] | None:
        now = clock.now()
        if env.type == "register":
            try:
                info = reachable(AgentInfo.from_body(env.body, epoch=env.epoch), addr)
            except ValueError as exc:
                return {"ok": False, "detail": str(exc)}
            if self.directory.register(info, now):
                log.info(
                    "%s: registered %s (%s) at %s:%d, tasks %s",
                    self.name,
                    info.name,
                    info.type,
                    info.host,
                    info.port,
                    list(info.tasks),
                )
                self.broadcast()
            return {"ok": True, **self.directory.snapshot()}
        if env.type == "heartbeat":
            if not self.directory.heartbeat(env.sender, env.epoch, now):
                return {"known": False}
            if int(env.body.get("directory_version", -1)) < self.directory.version:
                return {"known": True, **self.directory.snapshot()}
            return {"known": True}
        if env.type == "deregister":
            if self.directory.remove(env.sender, env.epoch):
                log.info("%s: %s left", self.name, env.sender)
                self.broadcast()
            return {"ok": True}
        return None

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(self.config.sweep_s)
            gone = self.directory.expire(clock.now())
            if gone:
                log.info("%s: %s silent for more than %.2f s: removed", self.name, gone, self.config.ttl_s)
                self.expired.extend(gone)
                self.broadcast()
