"""Registration, the versioned directory and heartbeats (paper section 4.2).

"At the start of the system, the address of the operator agent is known to all agents. An agent entering
the system contacts the OA, sending its symbolic name, type (RA or PA), IP address, and port number. This
message also includes a list of specific tasks the agent can perform ... The OA sends this information to
all agents in the system", so that they address the subset able to do a task point to point.

* :class:`Directory` is the OA's table: one :class:`AgentInfo` per name, a ``version`` that grows by one on
  every change (an agent added, replaced by a restart with a newer epoch, removed), and the monotonic time
  each agent was last heard of. :meth:`Directory.expire` drops agents silent for longer than the TTL:
  agents that leave or fail disappear.
* :class:`DirectoryView` is a member's copy: it only ever moves to a newer version (a reordered, older
  broadcast is ignored) and answers "who can do task T" in directory order.
* :class:`Membership` is a member's side of the protocol over an ``vispos.agents.transport.Endpoint``: ``register``
  (a request, retransmitted until the OA answers), periodic ``heartbeat`` requests carrying the member's
  directory version (the OA answers a stale member with the whole directory, so a lost broadcast heals
  within one heartbeat; an OA that does not know the member any more makes it register again), and
  ``deregister`` on a clean shutdown. Every period and timeout is a field of :class:`MembershipConfig`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from vispos.agents import clock
from vispos.agents.schema import TASKS

__all__ = [
    "AGENT_TYPES",
    "TASKS",
    "UNSPECIFIED_HOSTS",
    "AgentInfo",
    "Directory",
    "DirectoryView",
    "MemberAgent",
    "Membership",
    "MembershipConfig",
    "reachable",
]

log = logging.getLogger(__name__)

AGENT_TYPES = ("oa", "pa", "ra")
"""Operator, perception and robot agents (paper 4.1)."""

DIRECTORY_CONV = "directory"
"""The conversation id of the directory protocol's messages."""


@dataclass(frozen=True)
class AgentInfo:
    """One agent of the directory: symbolic name, type (:data:`AGENT_TYPES`), UDP address, the tasks it can
    perform (:data:`vispos.agents.schema.TASKS`) and its process epoch (0 when unknown)."""

    name: str
    type: str
    host: str
    port: int
    tasks: tuple[str, ...]
    epoch: int = 0

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("agent name must not be empty")
        if self.type not in AGENT_TYPES:
            raise ValueError(f"agent {self.name!r}: type {self.type!r} is not one of {AGENT_TYPES}")
        unknown = [t for t in self.tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"agent {self.name!r}: unknown task(s) {unknown}; known: {list(TASKS)}")
        if not 0 < int(self.port) < 65536:
            raise ValueError(f"agent {self.name!r}: port {self.port} is not in 1..65535")
        object.__setattr__(self, "tasks", tuple(self.tasks))

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)``."""
        return (self.host, int(self.port))

    def can(self, task: str) -> bool:
        """Whether the agent offers ``task``."""
        return task in self.tasks

    def to_body(self) -> dict[str, Any]:
        """The ``register`` body / directory entry (vispos.agents.schema ``AGENT_ENTRY``)."""
        return {
            "name": self.name,
            "type": self.type,
            "host": self.host,
            "port": int(self.port),
            "tasks": list(self.tasks),
            "epoch": int(self.epoch),
        }

    @classmethod
    def from_body(cls, body: dict[str, Any], epoch: int | None = None) -> AgentInfo:
        """From a ``register`` body or directory entry; ``epoch`` overrides the body's (the envelope's)."""
        return cls(
            str(body["name"]),
            str(body["type"]),
            str(body["host"]),
            int(body["port"]),
            tuple(body["tasks"]),
            int(body.get("epoch", 0) if epoch is None else epoch),
        )


UNSPECIFIED_HOSTS = ("0.0.0.0", "::", "")
"""Addresses an agent may bind (every interface) but no peer can send to: the OA publishes such an agent at the
address its registration came from (:func:`reachable`)."""


def reachable(info: AgentInfo, source: tuple[str, int]) -> AgentInfo:
    """``info`` as the directory publishes it: an agent bound to every interface (:data:`UNSPECIFIED_HOSTS`) is
    listed at the host its ``register`` datagram came from (``source``), the address the OA, and so any peer on
    its network, reaches it at; an agent that names its host (bound to one interface, or advertising an address
    such as a NAT's) keeps it."""
    if info.host in UNSPECIFIED_HOSTS:
        return replace(info, host=str(source[0]))
    return info


class Directory:
    """The OA's versioned table of agents with heartbeat expiry (module docstring).

    ``ttl_s``: an agent not heard of (register or heartbeat) for longer than this is removed by
    :meth:`expire`. Times are monotonic values (:func:`vispos.agents.clock.now`) passed in, so tests can drive the
    clock.
    """

    def __init__(self, ttl_s: float) -> None:
        if not ttl_s > 0:
            raise ValueError(f"directory ttl_s must be positive, got {ttl_s}")
        self.ttl_s = float(ttl_s)
        self.version = 0
        self._agents: dict[str, AgentInfo] = {}
        self._seen: dict[str, float] = {}

    def __len__(self) -> int:
        return len(self._agents)

    def __contains__(self, name: object) -> bool:
        return name in self._agents

    def agents(self) -> list[AgentInfo]:
        """The agents in registration order."""
        return list(self._agents.values())

    def get(self, name: str) -> AgentInfo | None:
        """The entry of ``name`` or None."""
        return self._agents.get(name)

    def register(self, info: AgentInfo, now: float) -> bool:
        """Add or refresh ``info``; returns True when the directory changed (version bumped).

        A registration from an older epoch than the listed one is ignored (a replayed or delayed message of a
        process that has since restarted); the same entry again only refreshes the heartbeat time."""
        old = self._agents.get(info.name)
        if old is not None and info.epoch < old.epoch:
            return False
        self._seen[info.name] = now
        if old == info:
            return False
        self._agents.pop(info.name, None)  # a changed entry moves to the end (it re-entered)
        self._agents[info.name] = info
        self.version += 1
        return True

    def heartbeat(self, name: str, epoch: int, now: float) -> bool:
        """Record that ``name`` (process ``epoch``) is alive; False when it is not listed with that epoch."""
        info = self._agents.get(name)
        if info is None or info.epoch != epoch:
            return False
        self._seen[name] = now
        return True

    def remove(self, name: str, epoch: int | None = None) -> bool:
        """Remove ``name`` (only if listed with ``epoch``, when given); True when it was removed."""
        info = self._agents.get(name)
        if info is None or (epoch is not None and info.epoch != epoch):
            return False
        del self._agents[name]
        del self._seen[name]
        self.version += 1
        return True

    def expire(self, now: float) -> list[str]:
        """Remove the agents silent for more than ``ttl_s``; returns their names."""
        gone = [name for name, seen in self._seen.items() if now - seen > self.ttl_s]
        for name in gone:
            self.remove(name)
        return gone

    def snapshot(self) -> dict[str, Any]:
        """The ``directory`` body: ``{"version", "agents": [entries in registration order]}``."""
        return {"version": self.version, "agents": [a.to_body() for a in self._agents.values()]}


class DirectoryView:
    """A member's copy of the directory: moves only to newer versions (module docstring)."""

    def __init__(self) -> None:
        self.version = -1
        self._agents: dict[str, AgentInfo] = {}

    def update(self, body: dict[str, Any]) -> bool:
        """Adopt a ``directory`` body if it is newer than the current view; True when adopted."""
        version = int(body["version"])
        if version <= self.version:
            return False
        self._agents = {a.name: a for a in (AgentInfo.from_body(e) for e in body["agents"])}
        self.version = version
        return True

    def agents(self) -> list[AgentInfo]:
        """All listed agents, in directory order."""
        return list(self._agents.values())

    def get(self, name: str) -> AgentInfo | None:
        """The entry of ``name`` or None."""
        return self._agents.get(name)

    def able(self, task: str, exclude: Iterable[str] = ()) -> list[AgentInfo]:
        """The agents offering ``task``, in directory order, without the names in ``exclude``."""
        skip = set(exclude)
        return [a for a in self._agents.values() if a.can(task) and a.name not in skip]


@dataclass(frozen=True)
class MembershipConfig:
    """Timing of a member's directory protocol (s): ``heartbeat_s`` between heartbeats, ``request_timeout_s``
    for one register/heartbeat/deregister exchange (retransmitted inside), ``register_timeout_s`` overall for
    :meth:`Membership.start`. The OA's TTL should be a few heartbeats (``OperatorConfig.ttl_s``)."""

    heartbeat_s: float = 0.5
    request_timeout_s: float = 0.5
    register_timeout_s: float = 10.0


@dataclass
class Membership:
    """A member's registration and heartbeats with the OA (module docstring).

    ``endpoint`` is the member's ``vispos.agents.transport.Endpoint``; ``info`` its own entry (address and epoch
    filled from the endpoint by :meth:`for_endpoint`); ``oa`` the OA's ``(host, port)``. The owner's message
    handler must pass ``directory`` messages to :meth:`handle`.
    """

    endpoint: Any
    info: AgentInfo
    oa: tuple[str, int]
    config: MembershipConfig = field(default_factory=MembershipConfig)
    view: DirectoryView = field(default_factory=DirectoryView)
    registered: bool = False
    _task: asyncio.Task | None = None

    @classmethod
    def for_endpoint(
        cls,
        endpoint: Any,
        kind: str,
        tasks: Iterable[str],
        oa: tuple[str, int],
        config: MembershipConfig | None = None,
        advertise: str | None = None,
    ) -> Membership:
        """A membership for ``endpoint`` (its name, bound address and epoch) of agent type ``kind``, registered
        at host ``advertise`` when given (the address peers reach it at, e.g. behind a NAT) instead of the bound
        one (:func:`reachable`)."""
        host, port = endpoint.address
        info = AgentInfo(endpoint.name, kind, advertise or host, port, tuple(tasks), int(endpoint.epoch))
        return cls(endpoint, info, oa, config or MembershipConfig())

    async def start(self) -> None:
        """Register (retrying until ``register_timeout_s``; TimeoutError then) and start heartbeating."""
        deadline = clock.now() + self.config.register_timeout_s
        while not await self._register():
            if clock.now() >= deadline:
                raise TimeoutError(
                    f"{self.info.name}: the operator agent at {self.oa[0]}:{self.oa[1]} did not "
                    f"answer the registration within {self.config.register_timeout_s} s"
                )
        self._task = asyncio.get_running_loop().create_task(self._heartbeats())

    async def stop(self) -> None:
        """Stop heartbeating and deregister (best effort: one request exchange)."""
        registered = self.registered
        await self.halt()
        if registered:
            with contextlib.suppress(TimeoutError, OSError):
                await self.endpoint.request(
                    self.oa,
                    "deregister",
                    "*",
                    DIRECTORY_CONV,
                    {"reason": "shutdown"},
                    timeout=self.config.request_timeout_s,
                )

    async def halt(self) -> None:
        """Stop heartbeating without deregistering (as a killed process would: the OA expires the member)."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self.registered = False

    def handle(self, env: Any) -> dict[str, Any] | None:
        """A ``directory`` message from the OA: adopt it if newer. Returns the answer body (None: no answer)."""
        if env.type == "directory":
            self.view.update(env.body)
        return None

    async def _register(self) -> bool:
        try:
            answer = await self.endpoint.request(
                self.oa,
                "register",
                "*",
                DIRECTORY_CONV,
                {k: v for k, v in self.info.to_body().items() if k != "epoch"},
                timeout=self.config.request_timeout_s,
            )
        except TimeoutError:
            return False
        self._adopt(answer.body)
        self.registered = True
        return True

    def _adopt(self, body: dict[str, Any]) -> None:
        if "version" in body and "agents" in body:
            self.view.update(body)

    async def _heartbeats(self) -> None:
        while True:
            await asyncio.sleep(self.config.heartbeat_s)
            try:
                answer = await self.endpoint.request(
                    self.oa,
                    "heartbeat",
                    "*",
                    DIRECTORY_CONV,
                    {"directory_version": max(self.view.version, 0)},
                    timeout=self.config.request_timeout_s,
                )
            except TimeoutError:
                log.debug("%s: heartbeat unanswered", self.info.name)
                continue
            if answer.body.get("known") is False:
                log.info("%s: the operator agent does not list us: registering again", self.info.name)
                await self._register()
            else:
                self._adopt(answer.body)


class MemberAgent:
    """What a PA and an RA share: an ``vispos.agents.transport.Endpoint`` whose messages go to :meth:`on_message`,
    and a :class:`Membership` with the OA. Subclasses set ``kind`` and ``tasks`` and implement
    :meth:`on_message` (``directory`` messages are handled here)."""

    kind = "ra"

    def __init__(self, name: str, tasks: Iterable[str]) -> None:
        self.name = name
        self.tasks = tuple(tasks)
        self.endpoint: Any = None
        self.membership: Membership | None = None

    @property
    def view(self) -> DirectoryView:
        """The agent's copy of the directory."""
        if self.membership is None:
            raise RuntimeError(f"agent {self.name} is not started")
        return self.membership.view

    async def start(
        self,
        key: Any,
        oa: tuple[str, int],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        faults: Any = None,
        retry: Any = None,
        membership: MembershipConfig | None = None,
        replay_state: Any = None,
        advertise: str | None = None,
    ) -> None:
        """Open the endpoint on ``host:port`` (its replay windows kept in the file ``replay_state``, if given)
        and register with the OA at ``oa`` (at host ``advertise`` if given, :meth:`Membership.for_endpoint`)."""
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
        self.on_open()
        self.membership = Membership.for_endpoint(self.endpoint, self.kind, self.tasks, oa, membership, advertise)
        await self.membership.start()

    async def close(self) -> None:
        """Deregister and close the endpoint."""
        if self.membership is not None:
            await self.membership.stop()
        if self.endpoint is not None:
            await self.endpoint.close()

    async def crash(self) -> None:
        """Stop at once as a killed process would: heartbeats and socket gone, no deregister (the OA expires the
        agent after its TTL; its peers' requests go unanswered). :meth:`close` afterwards does nothing more."""
        if self.membership is not None:
            await self.membership.halt()
        if self.endpoint is not None:
            await self.endpoint.close()

    async def wait_for(self, task: str, count: int = 1, timeout: float = 10.0, poll_s: float = 0.02) -> list[AgentInfo]:
        """Wait until the directory lists ``count`` agents (other than this one) offering ``task``."""
        end = clock.now() + timeout
        while True:
            found = self.view.able(task, exclude=[self.name])
            if len(found) >= count:
                return found
            if clock.now() >= end:
                raise TimeoutError(
                    f"{self.name}: the directory lists {len(found)} agent(s) offering {task}, "
                    f"wanted {count}, after {timeout} s"
                )
            await asyncio.sleep(poll_s)

    def on_open(self) -> None:
        """Called once the endpoint is open, before registering (set up what handles messages)."""

    async def _handle(self, env: Any, addr: tuple[str, int]) -> Any:
        if env.type == "directory":
            return self.membership.handle(env) if self.membership is not None else None
        return await self.on_message(env, addr)

    async def on_message(self, env: Any, addr: tuple[str, int]) -> Any:
        """Handle a message other than ``directory``; the return value is the answer (None: none)."""
        raise NotImplementedError
