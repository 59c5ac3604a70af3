"""Fuzzing the wire decoder and a live Endpoint with 10 000 random and mutated datagrams:
no crash, the handler never called, no state change (replay windows and answer cache), each one counted
under the kind an independent oracle (vispos.agents.wire alone) predicts. Seeded."""

from __future__ import annotations

import asyncio
import json
import random
import socket
import time
from collections import Counter

from vispos.agents.transport import Endpoint
from vispos.agents.wire import (
    DROP_KINDS,
    HEADER_SIZE,
    MAX_DATAGRAM,
    TAG_SIZE,
    Envelope,
    ReplayGuard,
    WireError,
    check_deadline,
    decode,
    encode,
    frame,
)

KEY = b"fuzz-test-key-0123456789abcdefghij"
N = 10_000
SEED = 20261214
NAME = "pa1"
EPOCH = 1_800_000_000_000_000_000
COV = [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-3]]
BODIES = [
    ("cfp", {"task": "ovr_loc_active", "pose": [1.0, 2.0, 0.5], "cov": COV}),
    ("heartbeat", {"queue": 2}),
    ("register", {"name": "ra9", "type": "ra", "host": "127.0.0.1", "port": 9009, "tasks": ["cam_loc_passive"]}),
    ("inform", {"pose": [0.5, -1.0, 3.0], "cov": COV, "t_s": 0.4}),
    ("failure", {"reason": "pipeline"}),
    ("ping", {}),
]


def _env(type_: str, body: dict, sender: str, seq: int, epoch: int = EPOCH, **fields) -> Envelope:
    return Envelope(
        **{
            "type": type_,
            "sender": sender,
            "receiver": NAME,
            "conv": f"{sender}-{seq}",
            "seq": seq,
            "epoch": epoch,
            "deadline": 0.0,
            "body": body,
            **fields,
        }
    )


# The state the endpoint is primed with: fire-and-forget heartbeats (no answer: their replays are "replay"), one
# answered request (its replays are "duplicates", answered from the cache) and a sender far along its seqs (so
# a seq older than the replay window exists).
PRIMED = (
    [_env("heartbeat", {}, "ra1", seq) for seq in range(1, 21)]
    + [_env(*BODIES[0], "ra2", 5)]
    + [_env("heartbeat", {}, "ra3", 5000)]
)


class Fuzzer:
    """Seeded datagram generator; ``expected(data)`` is the oracle: the counter the endpoint must bump."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.primed = [encode(env, KEY) for env in PRIMED]
        self.guard = ReplayGuard()
        for env in PRIMED:
            self.guard.commit(env.sender, env.epoch, env.seq)
        self.answered = {("ra2", EPOCH, 5)}
        self.fresh_seq = 10**6

    def expected(self, data: bytes) -> str:
        try:
            env = decode(data, KEY)
            if env.receiver not in ("*", NAME):
                return "misaddressed"
            if (env.sender, env.epoch, env.seq) in self.answered:
                return "duplicates"
            self.guard.check(env.sender, env.epoch, env.seq)
            check_deadline(env)
        except WireError as exc:
            return exc.kind
        return "accepted"

    def _fresh(self) -> Envelope:
        """A valid envelope never sent (not itself fuzzed: only mutated)."""
        self.fresh_seq += 1
        type_, body = self.rng.choice(BODIES)
        return _env(type_, body, self.rng.choice(["ra1", "ra2", "fz"]), self.fresh_seq)

    def random_bytes(self) -> bytes:
        rng = self.rng
        data = rng.randbytes(rng.choice([rng.randrange(64), rng.randrange(400), rng.randrange(37, 3000)]))
        return b"VP\x01" + data if rng.random() < 0.4 else data

    def truncated(self) -> bytes:
        data = encode(self._fresh(), KEY)
        return data[: self.rng.randrange(len(data))]

    def bit_flipped(self) -> bytes:
        data = bytearray(encode(self._fresh(), KEY))
        for _ in range(self.rng.randint(1, 4)):
            bit = self.rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
        return bytes(data)

    def authentic_mutation(self) -> bytes:
        """Mutated JSON signed with the right key: text edits or structural edits, until the oracle refuses it."""
        rng = self.rng
        while True:
            payload = encode(self._fresh(), KEY)[HEADER_SIZE:-TAG_SIZE]
            if rng.random() < 0.5:
                text = bytearray(payload)
                for _ in range(rng.randint(1, 3)):
                    at = rng.randrange(len(text))
                    edit = rng.randrange(3)
                    if edit == 0:
                        del text[at]
                    elif edit == 1:
                        text.insert(at, rng.choice(b'{}[]",:0123456789.-etrufalsn \\\xff'))
                    else:
                        text[at] = rng.randrange(256)
                payload = bytes(text)
            else:
                obj = json.loads(payload)
                target = obj["b"] if obj["b"] and rng.random() < 0.5 else obj
                key = rng.choice(sorted(target))
                if rng.random() < 0.3:
                    del target[key]
                else:
                    target[key] = rng.choice([None, True, -1, 2**64, 1.5, "", "x" * 200, [], {}, [1, "a"], "teleport"])
                if rng.random() < 0.1:
                    target["extra"] = 1
                payload = json.dumps(obj, separators=(",", ":")).encode()
            if rng.random() < 0.05:
                payload = rng.choice([b"[" * 3000 + b"]" * 3000, b"NaN", b"[]", b'"x"', b"1e999999"])
            data = frame(payload, KEY)
            if self.expected(data) != "accepted":
                return data

    def bad_length(self) -> bytes:
        rng = self.rng
        if rng.random() < 0.5:  # a header that claims more than there is
            body = rng.randbytes(rng.randrange(40, 300))
            return b"VP\x01" + rng.randrange(len(body) + 1, 0x10000).to_bytes(2, "big") + body
        size = MAX_DATAGRAM + 1 + rng.randrange(3000) if rng.random() < 0.97 else rng.randrange(20_000, 60_000)
        return b"VP\x01" + (size - HEADER_SIZE - TAG_SIZE).to_bytes(2, "big") + rng.randbytes(size - HEADER_SIZE)

    def replay(self) -> bytes:
        return self.rng.choice(self.primed)

    def wrong_key(self) -> bytes:
        return encode(self._fresh(), b"an attacker's guess of the key")

    def stale(self) -> bytes:
        """Authentic and well-formed, refused by the pipeline: old epoch, old seq, expired, misaddressed."""
        env = self._fresh()
        choice = self.rng.randrange(4)
        if choice == 0:
            env = _env(env.type, env.body, "ra1", env.seq, epoch=EPOCH - 1)
        elif choice == 1:
            env = _env(env.type, env.body, "ra3", self.rng.randrange(1, 3000))
        elif choice == 2:
            env = _env(env.type, env.body, env.sender, env.seq, deadline=self.rng.uniform(1.0, time.time() - 60))
        else:
            env = _env(env.type, env.body, env.sender, env.seq, receiver=self.rng.choice(["pa2", "oa", "PA1"]))
        return encode(env, KEY)


CATEGORIES = (
    "random_bytes",
    "truncated",
    "bit_flipped",
    "authentic_mutation",
    "bad_length",
    "replay",
    "wrong_key",
    "stale",
)


def test_fuzz_decoder_and_live_endpoint():
    async def main():
        calls: list[Envelope] = []

        async def handler(env, addr):
            calls.append(env)
            return None if env.type == "heartbeat" else {"ok": True}

        server = await Endpoint.open(NAME, KEY, handler=handler)
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.setblocking(False)
        answers: list[bytes] = []

        async def deliver(datagrams: list[bytes], expected_total: int) -> None:
            for data in datagrams:
                await loop.sock_sendto(sock, data, server.address)
            deadline = time.monotonic() + 10.0
            while server.counters["received"] < expected_total and time.monotonic() < deadline:
                await asyncio.sleep(0.002)
            await asyncio.sleep(0)  # let handler tasks (there must be none) start
            while True:
                try:
                    answers.append(sock.recv(MAX_DATAGRAM))
                except BlockingIOError:
                    break

        fuzzer = Fuzzer(random.Random(SEED))
        await deliver(fuzzer.primed, len(PRIMED))
        await asyncio.sleep(0.05)
        assert len(calls) == len(PRIMED) and len(answers) == 1  # the cfp's answer
        cached = answers.pop()
        state, before, primed_calls = server.snapshot(), Counter(server.counters), len(calls)
        assert state["replay"] == fuzzer.guard.snapshot()
        assert state["answers"] == {("ra2", EPOCH, 5): cached}

        generators = [getattr(fuzzer, name) for name in CATEGORIES]
        weights = [3, 2, 3, 3, 1, 1, 1, 1]
        sent_by_category, expected = Counter(), Counter()
        batch: list[bytes] = []
        start = time.monotonic()
        for i in range(N):
            category = fuzzer.rng.choices(range(len(CATEGORIES)), weights)[0]
            data = generators[category]()
            sent_by_category[CATEGORIES[category]] += 1
            expected[fuzzer.expected(data)] += 1  # decode straight: only WireError may come out
            batch.append(data)
            if len(batch) == 100 or i == N - 1:
                await deliver(batch, before["received"] + i + 1)
                batch = []
        elapsed = time.monotonic() - start
        sock.close()

        delta = Counter(server.counters)
        delta.subtract(before)
        delta = +delta
        assert delta["received"] == N
        assert "accepted" not in expected and delta["accepted"] == 0
        assert len(calls) == primed_calls  # the handler never ran for any of them
        assert server.snapshot() == state  # no state change
        assert {k: delta[k] for k in expected} == dict(expected)  # each counted, under the predicted kind
        assert sum(delta[k] for k in DROP_KINDS) + delta["duplicates"] == N
        assert delta["internal_errors"] == delta["handler_errors"] == 0
        assert all(sent_by_category[c] > 200 for c in CATEGORIES)
        assert set(DROP_KINDS) <= set(expected)  # every drop kind was exercised
        assert len(answers) == expected["duplicates"] and set(answers) == {cached}  # re-sent from the cache
        await server.close()
        print(f"\nfuzz: {N} datagrams in {elapsed:.1f} s: {dict(sorted(expected.items()))}")

    asyncio.run(asyncio.wait_for(main(), 60.0))
