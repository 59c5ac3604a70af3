"""vispos.agents.transport / vispos.agents.faults / vispos.agents.ping on real loopback UDP sockets: request and answer,
retransmission under loss, duplicate suppression with the cached answer, reordering and delay, bit flips,
timeouts, restarts and the authenticated ping.

The in-process tests run on a virtual clock (:func:`vispos.agents.clock.run_virtual`): datagrams on loopback arrive at
once and computation takes no time, so a retransmission happens because a datagram was lost, never because the
machine was busy, and a timeout is measured on the protocol's own clock. Wall-clock latencies and retransmission
counts are printed by ``vispos bench agents``."""

from __future__ import annotations

import asyncio
import random
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from scipy.stats import nbinom

from vispos.agents import clock
from vispos.agents.faults import FaultConfig
from vispos.agents.ping import parse_address, ping, ping_async
from vispos.agents.transport import Endpoint, NoAnswer, RetryPolicy
from vispos.agents.wire import DROP_KINDS, Envelope, decode, encode

KEY = b"transport-test-key-0123456789abcdef"
PATIENT = RetryPolicy(max_retransmit=16, backoff=1.5, max_wait_s=0.5)
"""For tests that must not lose an exchange: 17 transmissions, so at 20 % loss each way 0.36^17 = 3e-8 of the
exchanges fail (with the default 5 transmissions, 0.36^5 = 0.6 % would)."""


def run(coro, timeout: float = 40.0):
    """Run one test coroutine on a fresh virtual-time loop, never longer than ``timeout`` virtual seconds."""
    return clock.run_virtual(asyncio.wait_for(coro, timeout))


class Recorder:
    """A handler that records what it was called with and answers with ``answer(env)``."""

    def __init__(self, answer=lambda env: {"echo": env.conv}) -> None:
        self.calls: list[Envelope] = []
        self._answer = answer

    async def __call__(self, env: Envelope, addr) -> dict | tuple | None:
        self.calls.append(env)
        return self._answer(env)


def _balanced(counters: Counter) -> bool:
    """Every datagram received is accounted for exactly once."""
    return counters["received"] == counters["accepted"] + counters["duplicates"] + sum(counters[k] for k in DROP_KINDS)


async def _pair(server_handler, *, server_faults=None, client_faults=None, retry=None, client_handler=None):
    server = await Endpoint.open("pa1", KEY, handler=server_handler, faults=server_faults, agent_type="pa")
    client = await Endpoint.open(
        "ra1", KEY, handler=client_handler or Recorder(lambda env: None), faults=client_faults, retry=retry
    )
    return server, client


def test_request_and_answer():
    async def main():
        def answer(env):
            if env.type == "cfp":
                return "propose", {"task": env.body["task"], "cov": env.body["cov"], "t_loc_s": 0.25}
            return {"ok": True} if env.type == "heartbeat" else None

        handler, client_handler = Recorder(answer), Recorder(lambda env: None)
        server, client = await _pair(handler, client_handler=client_handler)
        async with server, client:
            cfp = {"task": "ovr_loc_active", "pose": [1.0, 2.0, 0.5], "cov": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
            answer = await client.request(server.address, "cfp", "pa1", "conv-1", cfp)
            assert (answer.type, answer.sender, answer.receiver, answer.conv) == ("propose", "pa1", "ra1", "conv-1")
            assert answer.body["t_loc_s"] == 0.25 and answer.reply_to == handler.calls[0].seq
            ack = await client.request(server.address, "heartbeat", "pa1", "conv-2", {"queue": 3})
            assert ack.type == "ack" and ack.body == {"ok": True}
            sent = client.send(server.address, "deregister", "pa1", "conv-3", {"reason": "test"})
            await asyncio.sleep(0.05)
            assert [c.type for c in handler.calls] == ["cfp", "heartbeat", "deregister"]
            assert handler.calls[2] == sent  # fire-and-forget: delivered as sent, nothing comes back
            assert client.counters["received"] == 2 and client.counters["retransmitted"] == 0
            assert server.counters["accepted"] == 3 and _balanced(server.counters)
            assert [c.seq for c in handler.calls] == [1, 2, 3]  # per-sender seqs, strictly increasing
            assert client.counters["accepted"] == 2 and not client_handler.calls  # answers resolve requests

    run(main())


def test_slow_handler_late_answer_goes_to_the_handler():
    async def main():
        async def slow(env, addr):
            await asyncio.sleep(0.3)
            return {"late": True}

        client_handler = Recorder(lambda env: None)
        server = await Endpoint.open("pa1", KEY, handler=slow)
        client = await Endpoint.open("ra1", KEY, handler=client_handler)
        async with server, client:
            with pytest.raises(NoAnswer):
                await client.request(server.address, "heartbeat", "pa1", "slow", {}, timeout=0.2)
            retransmitted = client.counters["retransmitted"]
            assert retransmitted >= 1 and server.counters["duplicates"] == retransmitted  # in flight: no resend
            assert server.counters["answers_resent"] == 0
            await asyncio.sleep(0.2)
            # the answer came after the requester gave up: not matched, so it goes to the handler
            assert [(e.type, e.conv, e.body, e.reply_to) for e in client_handler.calls] == [
                ("ack", "slow", {"late": True}, 1)
            ]
            assert server.counters["accepted"] == 1  # one handler run for all the transmissions

    run(main())


def test_retransmission_under_loss():
    async def main():
        handler = Recorder()
        server, client = await _pair(handler, client_faults=FaultConfig(loss=0.5, seed=1), retry=PATIENT)
        async with server, client:
            for i in range(30):
                answer = await client.request(server.address, "heartbeat", "pa1", f"c{i}", {}, timeout=10.0)
                assert answer.body == {"echo": f"c{i}"}
            assert len(handler.calls) == 30  # every request reached the handler exactly once
            lost = client.faults.stats["lost"]
            assert lost > 10 and client.counters["retransmitted"] == lost  # each lost request retransmitted

    run(main())


def test_duplicate_request_runs_the_handler_once_and_gets_the_cached_answer():
    async def main():
        handler = Recorder(lambda env: {"n": len(handler.calls)})
        server = await Endpoint.open("pa1", KEY, handler=handler)
        request = encode(Envelope("heartbeat", "ra1", "pa1", "c", 1, 42, 0.0, {}), KEY)
        loop = asyncio.get_running_loop()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            answers = []
            for _ in range(3):  # a requester retransmitting because the answer was lost
                await loop.sock_sendto(sock, request, server.address)
                answers.append(await asyncio.wait_for(loop.sock_recv(sock, 9000), 2.0))
        await server.close()
        assert len(handler.calls) == 1
        assert answers[0] == answers[1] == answers[2]  # the cached datagram, byte for byte
        assert decode(answers[0], KEY).body == {"n": 1}
        assert server.counters["duplicates"] == 2 and server.counters["answers_resent"] == 2
        assert _balanced(server.counters)

    run(main())


def test_duplication_both_ways_is_suppressed():
    async def main():
        handler = Recorder()
        dup = FaultConfig(duplicate=1.0, seed=3)
        server, client = await _pair(handler, server_faults=dup, client_faults=dup)
        async with server, client:
            for i in range(20):
                assert (await client.request(server.address, "heartbeat", "pa1", f"c{i}", {})).body["echo"] == f"c{i}"
            await asyncio.sleep(0.05)
            assert len(handler.calls) == 20
            assert server.counters["duplicates"] == 20  # each request's twin, answered from the cache
            assert client.counters["replay"] >= 19  # each answer's twin (the last may still be in flight)
            assert _balanced(server.counters) and _balanced(client.counters)

    run(main())


def test_reordering_and_delay_are_tolerated():
    async def main():
        handler = Recorder()
        faults = FaultConfig(reorder=0.3, delay_s=(0.0, 0.01), duplicate=0.1, seed=5)
        server, client = await _pair(handler, server_faults=faults, client_faults=faults)
        async with server, client:
            convs = [f"c{i}" for i in range(60)]
            answers = await asyncio.gather(
                *(client.request(server.address, "heartbeat", "pa1", c, {}, timeout=5.0) for c in convs)
            )
            assert [a.body["echo"] for a in answers] == convs  # each answer matched to its own request
            assert sorted(c.conv for c in handler.calls) == sorted(convs)
            assert server.faults.stats["reordered"] > 5 and server.faults.stats["delayed"] > 5

    run(main())


def test_bit_flips_are_dropped_and_counted():
    async def main():
        handler = Recorder()
        server, client = await _pair(handler, client_faults=FaultConfig(bitflip=1.0, seed=9))
        async with server, client:
            for i in range(200):
                client.send(server.address, "heartbeat", "pa1", f"c{i}", {})
            deadline = clock.now() + 5.0
            while server.counters["received"] < 200 and clock.now() < deadline:
                await asyncio.sleep(0.01)
            counts = server.counters
            assert counts["received"] == 200 and counts["accepted"] == 0 and not handler.calls
            assert counts["forged"] >= 0.9 * 200  # the header is 5 of ~120 bytes; the rest is under the tag
            assert sum(counts[k] for k in DROP_KINDS) == 200

    run(main())


def test_timeouts_raise():
    async def main():
        server = await Endpoint.open("pa1", b"another-key-entirely-0123456789abcdef", handler=Recorder())
        client = await Endpoint.open("ra1", KEY, handler=Recorder(), retry=RetryPolicy(random_factor=1.0))
        async with server, client:
            start = clock.now()
            with pytest.raises(NoAnswer, match="another key"):
                await client.request(server.address, "heartbeat", "pa1", "c", {}, timeout=0.3)
            assert clock.now() - start == pytest.approx(0.3, abs=1e-9)  # gives up at its timeout, not later
            await asyncio.sleep(0.02)  # let the server read the last retransmission
            # CoAP's doubling from 0.04 s without jitter: transmissions at 0, 0.04, 0.12 and 0.28 s (next 0.6 s)
            assert server.counters["forged"] == client.counters["retransmitted"] + 1 == 4
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
                free.bind(("127.0.0.1", 0))
                nobody = free.getsockname()
            with pytest.raises(asyncio.TimeoutError):  # NoAnswer is an asyncio.TimeoutError
                await client.request(nobody, "heartbeat", "pa1", "c", {}, timeout=0.2)
            with pytest.raises(NoAnswer):  # a deadline already past: not even sent
                await client.request(server.address, "heartbeat", "pa1", "c", {}, deadline=clock.wall() - 1)

    run(main())


def test_expired_misaddressed_and_failing_handler_are_not_acted_on():
    async def main():
        def answer(env):
            if env.conv == "boom":
                raise RuntimeError("handler bug")
            return {}

        handler = Recorder(answer)
        server, client = await _pair(handler)
        async with server, client:
            client.send(server.address, "heartbeat", "pa1", "late", {}, deadline=clock.wall() - 0.01)
            client.send(server.address, "heartbeat", "pa2", "wrong", {})
            with pytest.raises(NoAnswer):
                await client.request(server.address, "heartbeat", "pa1", "boom", {}, timeout=0.2)
            assert (await client.request(server.address, "heartbeat", "pa1", "fine", {})).type == "ack"
            assert [c.conv for c in handler.calls] == ["boom", "fine"]  # still serving after the bug
            counts = server.counters
            assert counts["expired"] == 1 and counts["misaddressed"] == 1 and counts["handler_errors"] == 1
            assert counts["replay"] >= 1  # the failed request's retransmissions: no cached answer
            assert _balanced(counts)

    run(main())


def test_restarted_sender_is_accepted_and_its_old_epoch_refused():
    async def main():
        handler = Recorder(lambda env: None)
        server = await Endpoint.open("oa", KEY, handler=handler)
        old = await Endpoint.open("pa1", KEY, handler=Recorder())
        captured = encode(Envelope("heartbeat", "pa1", "oa", "hb", 99, old.epoch, 0.0, {}), KEY)
        old.send(server.address, "heartbeat", "oa", "hb", {})
        await old.close()
        new = await Endpoint.open("pa1", KEY, handler=Recorder())  # restarted: a larger epoch, seq from 1 again
        assert new.epoch > old.epoch
        new.send(server.address, "heartbeat", "oa", "hb", {})
        loop = asyncio.get_running_loop()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            await loop.sock_sendto(sock, captured, server.address)  # a replay from the old process
        await asyncio.sleep(0.1)
        await new.close()
        await server.close()
        assert [(c.epoch, c.seq) for c in handler.calls] == [(old.epoch, 1), (new.epoch, 1)]
        assert server.counters["stale_epoch"] == 1

    run(main())


def test_thousand_requests_at_twenty_percent_loss_each_way():
    async def main():
        handler = Recorder()
        server, client = await _pair(
            handler,
            server_faults=FaultConfig(loss=0.2, seed=21),
            client_faults=FaultConfig(loss=0.2, seed=22),
            retry=PATIENT,
        )
        slots = asyncio.Semaphore(32)

        async def one(i: int) -> str:
            async with slots:
                answer = await client.request(server.address, "heartbeat", "pa1", f"c{i}", {}, timeout=20.0)
                return answer.body["echo"]

        async with server, client:
            echoes = await asyncio.gather(*(one(i) for i in range(1000)))
            assert echoes == [f"c{i}" for i in range(1000)]
            assert len(handler.calls) == 1000  # duplicates never reach the handler
            retransmitted = client.counters["retransmitted"]
            # a transmission fails when its request (client side) or its answer (server side) is lost, and each
            # failure costs exactly one retransmission: no spurious ones, none missing
            assert retransmitted == client.faults.stats["lost"] + server.faults.stats["lost"]
            assert server.counters["duplicates"] == server.faults.stats["lost"]  # a lost answer's request again
            # each transmission gets through both ways with p = 0.8^2 = 0.64, so the retransmissions of 1000
            # exchanges are negative-binomial (1000 successes at p): mean 562, sd 30; bounds at 1e-6 each side
            assert nbinom.ppf(1e-6, 1000, 0.64) <= retransmitted <= nbinom.isf(1e-6, 1000, 0.64)
            print(
                f"\n1000 requests at 20 % loss each way: {retransmitted} retransmissions, "
                f"{server.counters['duplicates']} duplicates answered from the cache"
            )

    run(main())


def test_ping_answers_and_errors():
    async def main():
        server = await Endpoint.open("pa1", KEY, handler=Recorder(), agent_type="pa")
        async with server:
            pong = await ping_async(*server.address, KEY, 1.0)
            assert {k: pong[k] for k in ("name", "type", "epoch")} == {
                "name": "pa1",
                "type": "pa",
                "epoch": server.epoch,
            }
            assert pong["uptime_s"] >= 0 and pong["rtt_ms"] > 0
            host, port = server.address
            blocking = await asyncio.to_thread(ping, host, port, KEY, 1.0)  # the blocking client, own loop
            assert blocking["name"] == "pa1"
            with pytest.raises(NoAnswer, match=r"within 0\.2 s: no agent is running there, or it uses another key"):
                await ping_async(host, port, b"a-wrong-key-of-enough-bytes-0123456", 0.2)
            assert server.counters["forged"] >= 1
            with pytest.raises(ValueError, match="cannot resolve"):
                await ping_async("no-such-host.invalid", 9000, KEY, 0.2)

    run(main())
    assert parse_address("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("localhost", "host:", ":9000", "host:0", "host:70000", "host:9x"):
        with pytest.raises(ValueError, match="expected HOST:PORT"):
            parse_address(bad)


AGENT_PROCESS = """
import asyncio, sys
from vispos.agents.transport import Endpoint

async def main():
    async def ignore(env, addr):
        return None
    endpoint = await Endpoint.open("pa7", bytes.fromhex(sys.argv[1]), handler=ignore, agent_type="pa")
    print(endpoint.address[1], endpoint.epoch, flush=True)
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)  # serve until stdin closes
    await endpoint.close()

asyncio.run(main())
"""


def test_ping_across_processes_and_restart_epochs():
    epochs = []
    for _ in range(2):  # the second run is a restart of the same agent
        with subprocess.Popen(
            [sys.executable, "-c", AGENT_PROCESS, KEY.hex()],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=Path(__file__).resolve().parent.parent,
        ) as agent:
            port, epoch = map(int, agent.stdout.readline().split())
            pong = ping("127.0.0.1", port, KEY, 2.0)
            assert (pong["name"], pong["type"], pong["epoch"]) == ("pa7", "pa", epoch)
            with pytest.raises(NoAnswer, match="another key"):
                ping("127.0.0.1", port, b"not-the-agent's-key-at-all-0123456789", 0.2)
            agent.stdin.close()
            assert agent.wait(timeout=10) == 0
        epochs.append(epoch)
    assert epochs[1] > epochs[0]  # a restarted process has a larger epoch


def test_open_refuses_bad_names_keys_and_busy_ports():
    async def main():
        async with await Endpoint.open("pa1", KEY, handler=Recorder()) as first:
            with pytest.raises(OSError, match=r"endpoint pa2: cannot bind UDP 127\.0\.0\.1:"):
                await Endpoint.open("pa2", KEY, port=first.address[1], handler=Recorder())
        with pytest.raises(OSError, match=r"endpoint pa3: cannot bind UDP no-such-host\.invalid:0"):
            await Endpoint.open("pa3", KEY, host="no-such-host.invalid", handler=Recorder())
        with pytest.raises(ValueError, match="other than"):
            await Endpoint.open("*", KEY, handler=Recorder())
        with pytest.raises(ValueError, match=">= 32 bytes"):
            await Endpoint.open("pa1", b"short", handler=Recorder())
        closed = await Endpoint.open("pa1", KEY, handler=Recorder())
        await closed.close()
        with pytest.raises(RuntimeError, match="closed"):
            closed.send(("127.0.0.1", 9), "ping", "*", "c", {})

    run(main())


def test_fault_config_is_validated_and_seeded():
    with pytest.raises(ValueError, match="loss"):
        FaultConfig(loss=1.5)
    with pytest.raises(ValueError, match="delay_s"):
        FaultConfig(delay_s=(0.2, 0.1))
    with pytest.raises(ValueError, match="RetryPolicy"):
        RetryPolicy(max_retransmit=-1)
    waits = PATIENT.waits(random.Random(0))
    assert len(waits) == 17 and 0.04 <= waits[0] <= 0.06 and waits[1] == 1.5 * waits[0] and max(waits) == 0.5
    default = RetryPolicy().waits(random.Random(0))  # CoAP: doubling, 4 retransmissions
    assert [w / default[0] for w in default] == [1, 2, 4, 8, 16]

    async def fates(seed: int) -> Counter:
        server = await Endpoint.open("pa1", KEY, handler=Recorder(lambda env: None))
        client = await Endpoint.open(
            "ra1", KEY, handler=Recorder(), faults=FaultConfig(loss=0.3, duplicate=0.3, bitflip=0.3, seed=seed)
        )
        async with server, client:
            for i in range(100):
                client.send(server.address, "heartbeat", "pa1", f"c{i}", {})
            await asyncio.sleep(0.1)
            return client.faults.stats

    first, again, other = run(fates(1)), run(fates(1)), run(fates(2))
    assert first == again != other
    assert 15 < first["lost"] < 45


def test_a_restarted_receiver_refuses_replays_of_traffic_to_its_previous_process(tmp_path):
    """100 authenticated datagrams a PA accepted, captured on the way, replayed to it after a restart: with its
    replay state kept (``replay_state``) none is accepted, all 100 counted as replays; a PA restarted without
    it accepts all 100 again (what the state is for)."""
    state = tmp_path / "replay-pa1.json"

    async def main():
        client = await Endpoint.open("ra1", KEY, handler=Recorder(lambda env: None))
        captured = []
        transmit = client._transmit

        def capture(data, addr):
            captured.append(data)
            transmit(data, addr)

        client._transmit = capture
        async with client:
            server = await Endpoint.open("pa1", KEY, handler=Recorder(lambda env: {"ok": True}), replay_state=state)
            async with server:
                for i in range(100):
                    client.send(server.address, "heartbeat", "pa1", f"conv-{i}", {"queue": i})
                    await asyncio.sleep(0.001)
                await asyncio.sleep(0.2)
                assert server.counters["accepted"] == 100 and len(captured) == 100
            counts = []
            for kept in (state, None):
                restarted = await Endpoint.open(
                    "pa1", KEY, handler=Recorder(lambda env: {"ok": True}), replay_state=kept
                )
                async with restarted:
                    for data in captured:
                        transmit(data, restarted.address)
                        await asyncio.sleep(0.001)
                    await asyncio.sleep(0.2)
                    assert _balanced(restarted.counters)
                    counts.append((restarted.counters["accepted"], restarted.counters["replay"]))
        return counts

    (kept_accepted, kept_replays), (fresh_accepted, _) = run(main())
    assert kept_accepted == 0 and kept_replays == 100
    assert fresh_accepted == 100


def test_an_unreadable_replay_state_stops_the_endpoint(tmp_path):
    bad = tmp_path / "replay-pa1.json"
    bad.write_text("{not json")

    async def main():
        await Endpoint.open("pa1", KEY, handler=Recorder(), replay_state=bad)

    with pytest.raises(ValueError, match=r"replay-pa1\.json: cannot read it"):
        run(main())
