"""Registration, the versioned directory and heartbeats (vispos.agents.directory,
vispos.agents.operator) on real loopback
sockets: agents register, the OA sends the directory to all, agents that leave or fail disappear, a restarted
agent (newer epoch) is accepted and replays of its old process are not.

The socket test runs on a virtual clock (:func:`vispos.agents.clock.run_virtual`), so the heartbeat period, the TTL and
the sweep are the protocol's times, not the machine's: an agent expires because it fell silent, never because
the test process was descheduled."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest

from sim.scenario import load_scenario
from vision.overhead.calibration import default_calibration
from vispos.agents import clock
from vispos.agents.directory import UNSPECIFIED_HOSTS, AgentInfo, Directory, DirectoryView, MembershipConfig, reachable
from vispos.agents.operator import OperatorAgent, OperatorConfig
from vispos.agents.perception import ModelLocator, PerceptionAgent
from vispos.agents.transport import new_epoch
from vispos.agents.wire import DEV_KEY, Envelope, encode

FAST = MembershipConfig(heartbeat_s=0.1, request_timeout_s=0.3, register_timeout_s=5.0)


def info(name: str, epoch: int = 1, tasks: tuple[str, ...] = ("ovr_loc_active",), port: int = 5000) -> AgentInfo:
    return AgentInfo(name, "pa", "127.0.0.1", port, tasks, epoch)


def test_versions_grow_only_on_changes() -> None:
    d = Directory(ttl_s=1.0)
    assert d.register(info("a"), 0.0) and d.version == 1
    assert not d.register(info("a"), 0.5) and d.version == 1  # refresh only
    assert d.register(info("b"), 0.5) and d.version == 2
    assert not d.register(info("a", epoch=0), 0.6) and d.get("a").epoch == 1  # an older process: ignored
    assert d.register(info("a", epoch=2), 0.7) and d.version == 3  # a restart replaces the entry ...
    assert [a.name for a in d.agents()] == ["b", "a"]  # ... and it re-entered at the end
    assert d.snapshot() == {"version": 3, "agents": [info("b").to_body(), info("a", 2).to_body()]}


def test_heartbeats_and_expiry() -> None:
    d = Directory(ttl_s=1.0)
    d.register(info("a"), 0.0)
    d.register(info("b"), 0.0)
    assert d.heartbeat("a", 1, 0.9)
    assert not d.heartbeat("a", 7, 0.9)  # another epoch is not this process
    assert not d.heartbeat("nobody", 1, 0.9)
    assert d.expire(1.5) == ["b"] and "b" not in d and "a" in d
    assert d.version == 3
    assert d.expire(1.85) == [] and d.expire(2.0) == ["a"] and len(d) == 0
    assert not d.remove("a")


def test_view_moves_only_forward_and_filters_tasks() -> None:
    d = Directory(ttl_s=1.0)
    d.register(info("pa1"), 0.0)
    d.register(AgentInfo("ra1", "ra", "127.0.0.1", 5001, ("ovr_loc_passive", "cam_loc_active")), 0.0)
    new = d.snapshot()
    d.remove("ra1")
    newer = d.snapshot()
    view = DirectoryView()
    assert view.update(newer) and view.version == 3
    assert not view.update(new)  # a reordered, older broadcast
    assert [a.name for a in view.able("ovr_loc_active")] == ["pa1"] and view.able("cam_loc_active") == []


def test_agent_info_validates() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        AgentInfo("x", "pa", "127.0.0.1", 5000, ("fly",))
    with pytest.raises(ValueError, match="type"):
        AgentInfo("x", "robot", "127.0.0.1", 5000, ())
    with pytest.raises(ValueError, match="port"):
        AgentInfo("x", "pa", "127.0.0.1", 0, ())


def _pa(scenario, name: str, camera: str) -> PerceptionAgent:
    calib = default_calibration(scenario.name, camera)
    return PerceptionAgent(name, scenario, camera, calib, ModelLocator(scenario, calib, np.random.default_rng(0)))


async def _until(predicate, timeout: float = 5.0) -> None:
    end = asyncio.get_running_loop().time() + timeout
    while not predicate():
        assert asyncio.get_running_loop().time() < end, "condition not reached in time"
        await asyncio.sleep(0.02)


def test_registration_broadcast_leave_fail_restart_and_replay() -> None:
    scenario = load_scenario()

    async def main() -> None:
        config = OperatorConfig(ttl_s=0.5, sweep_s=0.05)
        oa = OperatorAgent(config=config)
        await oa.start(DEV_KEY)
        a, b, c = (
            _pa(scenario, n, cam) for n, cam in (("pa_a", "cam_west"), ("pa_b", "cam_east"), ("pa_c", "cam_west"))
        )
        for agent in (a, b, c):
            await agent.start(DEV_KEY, oa.address, membership=FAST)
        # everyone ends up with the same, latest directory listing all three with their tasks
        await _until(lambda: all(x.view.version == oa.directory.version for x in (a, b, c)))
        assert [x.name for x in a.view.able("ovr_loc_active")] == ["pa_a", "pa_b", "pa_c"]
        assert a.view.get("pa_b").address == b.endpoint.address
        # a clean leave: deregister -> gone at once for the others
        await c.close()
        await _until(lambda: a.view.get("pa_c") is None and b.view.get("pa_c") is None, timeout=2.0)
        # a failure: heartbeats stop without a deregister -> expired after the TTL
        b.membership._task.cancel()
        silent_at = clock.now()
        await _until(lambda: "pa_b" not in oa.directory, timeout=3.0)
        assert "pa_b" in oa.expired
        # its last heartbeat came at most one period before it fell silent, and the sweep removes an agent
        # silent for more than the TTL at its next pass (the wait polls every 0.02 s)
        took = clock.now() - silent_at
        assert config.ttl_s - FAST.heartbeat_s < took <= config.ttl_s + config.sweep_s + 0.02 + 1e-9
        await _until(lambda: a.view.get("pa_b") is None, timeout=2.0)
        # a restart of pa_a: a new process epoch is accepted and replaces the entry
        old_epoch = a.endpoint.epoch
        old_seq = a.endpoint._seq
        await b.endpoint.close()
        await a.close()
        restarted = _pa(scenario, "pa_a", "cam_west")
        await restarted.start(DEV_KEY, oa.address, membership=FAST)
        assert restarted.endpoint.epoch > old_epoch
        assert oa.directory.get("pa_a").epoch == restarted.endpoint.epoch
        # replays of the old process (older epoch) and of the new one's past datagram are dropped, not acted on
        version = oa.directory.version
        body = {"name": "pa_a", "type": "pa", "host": "127.0.0.1", "port": 1, "tasks": ["ovr_loc_active"]}
        stale = encode(Envelope("register", "pa_a", "*", "directory", old_seq + 100, old_epoch, 0.0, body), DEV_KEY)
        seq = restarted.endpoint._seq + 1000  # a seq the live process has not used yet ...
        restarted.endpoint._seq += 2000  # ... and never will
        fresh = encode(Envelope("heartbeat", "pa_a", "*", "directory", seq, restarted.endpoint.epoch, 0.0, {}), DEV_KEY)
        counters = oa.endpoint.counters
        before = dict(counters)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.sendto(stale, oa.address)
            sock.sendto(fresh, oa.address)
            await asyncio.sleep(0.1)
            sock.sendto(fresh, oa.address)  # the same datagram again: a replay
            await asyncio.sleep(0.2)
        assert counters["stale_epoch"] == before.get("stale_epoch", 0) + 1
        assert counters["duplicates"] + counters["replay"] == before.get("duplicates", 0) + before.get("replay", 0) + 1
        assert oa.directory.get("pa_a").port == restarted.endpoint.address[1] and oa.directory.version == version
        await restarted.close()
        await oa.close()

    clock.run_virtual(asyncio.wait_for(main(), timeout=30))


def test_new_epoch_is_increasing() -> None:
    assert new_epoch() < new_epoch()


def test_reachable_publishes_the_source_for_unspecified_hosts_only() -> None:
    for host in UNSPECIFIED_HOSTS:
        assert reachable(AgentInfo("pa_a", "pa", host, 5000, ()), ("192.0.2.7", 5000)).host == "192.0.2.7"
    named = AgentInfo("pa_a", "pa", "198.51.100.4", 5000, ())
    assert reachable(named, ("192.0.2.7", 5000)) == named


def test_agents_bound_to_every_interface_are_listed_where_peers_reach_them() -> None:
    """The OA and two PAs bind 0.0.0.0 (every interface); one PA advertises another address of its own (as
    behind a NAT: here 127.0.0.2, which Linux routes to loopback). The directory lists the first at the address
    its registration came from (loopback here), never at 0.0.0.0, and the second at the address it advertised;
    a peer can reach the first there."""
    scenario = load_scenario()

    async def main() -> None:
        oa = OperatorAgent(config=OperatorConfig(ttl_s=5.0, sweep_s=0.05))
        await oa.start(DEV_KEY, host="0.0.0.0")
        assert oa.address[0] == "0.0.0.0"
        reach_oa = ("127.0.0.1", oa.address[1])
        a, b = _pa(scenario, "pa_a", "cam_west"), _pa(scenario, "pa_b", "cam_east")
        await a.start(DEV_KEY, reach_oa, host="0.0.0.0", membership=FAST)
        await b.start(DEV_KEY, reach_oa, host="0.0.0.0", membership=FAST, advertise="127.0.0.2")
        await _until(lambda: a.view.version == oa.directory.version and len(a.view.able("ovr_loc_active")) == 2)
        assert a.endpoint.address[0] == "0.0.0.0"
        listed_a = oa.directory.get("pa_a")
        assert listed_a.address == ("127.0.0.1", a.endpoint.address[1])
        assert oa.directory.get("pa_b").address == ("127.0.0.2", b.endpoint.address[1])
        assert a.view.get("pa_a").address == listed_a.address  # the members' copies agree
        # the published address reaches the agent: the directory update of a leave arrives there
        version = a.view.version
        await b.close()
        await _until(lambda: a.view.version > version and a.view.get("pa_b") is None, timeout=3.0)
        await a.close()
        await oa.close()

    clock.run_virtual(asyncio.wait_for(main(), timeout=30))
