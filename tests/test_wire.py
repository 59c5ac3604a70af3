"""The agents' wire protocol (vispos.agents.wire, vispos.agents.schema): envelope round trip, authentication before
parsing, every drop kind, the replay window, deadlines and key files."""

from __future__ import annotations

import json
import warnings

import pytest

from vispos.agents import schema, wire
from vispos.agents.schema import BODY_SCHEMAS, TASKS, ArrayOf, Obj
from vispos.agents.wire import (
    DEV_KEY,
    HEADER_SIZE,
    MAX_DATAGRAM,
    MESSAGE_TYPES,
    REPLAY_WINDOW,
    TAG_SIZE,
    DevKeyWarning,
    Envelope,
    ReplayGuard,
    WireError,
    check_deadline,
    decode,
    encode,
    frame,
    load_key,
    load_keys,
    validate_body,
)

KEY = bytes(range(32))
COV = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-3]]


def _env(type: str = "cfp", body: dict | None = None, **fields) -> Envelope:
    body = {"task": "ovr_loc_active", "pose": [1.5, -2.0, 0.25], "cov": COV} if body is None else body
    base = {
        "sender": "ra1",
        "receiver": "*",
        "conv": "ra1-7",
        "seq": 7,
        "epoch": 1_700_000_000_000_000_000,
        "deadline": 0.0,
    }
    return Envelope(type=type, body=body, **{**base, **fields})


def _kind(data: bytes, key: bytes = KEY) -> str:
    with pytest.raises(WireError) as info:
        decode(data, key)
    return info.value.kind


def _payload(env: Envelope, **overrides) -> bytes:
    """The JSON payload of ``env`` with envelope keys replaced (``None`` deletes one): a datagram that
    ``encode`` would refuse to build, signed with the right key by ``frame``."""
    data = encode(env, KEY)
    obj = json.loads(data[HEADER_SIZE:-TAG_SIZE])
    for short, value in overrides.items():
        if value is None:
            obj.pop(short)
        else:
            obj[short] = value
    return json.dumps(obj, separators=(",", ":")).encode()


def test_round_trip_every_field_and_unicode():
    cases = [
        _env(),
        _env(
            "propose",
            {"task": "ovr_loc_active", "cov": COV, "t_loc_s": 0.35, "area95_cm2": 12.5},
            receiver="ra1",
            sender="pa2",
            reply_to=7,
            deadline=1.8e9 + 0.125,
        ),
        _env("register", {"name": "pa-ż", "type": "pa", "host": "127.0.0.1", "port": 9001, "tasks": list(TASKS)}),
        _env("ack", {"ok": True, "anything": {"nested": [1, None, "x"]}}, seq=0, epoch=0),
        _env("ping", {}, receiver="oa", conv="c" * wire.MAX_NAME),
    ]
    for env in cases:
        data = encode(env, KEY)
        assert decode(data, KEY) == env
        assert encode(env, KEY) == data  # deterministic: sorted keys, compact separators
        assert data[:2] == b"VP" and data[2] == wire.PROTOCOL_VERSION
        assert int.from_bytes(data[3:5], "big") == len(data) - HEADER_SIZE - TAG_SIZE
        assert b", " not in data[HEADER_SIZE:-TAG_SIZE] and b": " not in data[HEADER_SIZE:-TAG_SIZE]


def test_message_types_cover_the_protocol():
    needed = {
        "register",
        "directory",
        "heartbeat",
        "deregister",
        "ping",
        "pong",
        "cfp",
        "propose",
        "refuse",
        "accept",
        "reject",
        "inform",
        "failure",
        "ack",
    }
    assert needed <= MESSAGE_TYPES == set(BODY_SCHEMAS)


def test_tag_is_checked_before_parsing():
    garbage = b'{"t":"cfp", not json at all \xff\xfe'
    data = frame(garbage, KEY)
    assert _kind(data) == "malformed"  # authentic garbage is parsed and refused
    assert _kind(data[:-TAG_SIZE] + bytes(TAG_SIZE)) == "forged"  # forged garbage is never parsed
    assert _kind(frame(garbage, b"another key of 16+ bytes")) == "forged"
    assert _kind(encode(_env(), KEY), key=b"k" * 32) == "forged"


def test_every_single_bit_flip_is_refused_with_the_right_kind():
    data = encode(_env(), KEY)
    kinds = {}
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        kinds.setdefault(bit // 8, set()).add(_kind(bytes(flipped)))
    assert kinds[0] == kinds[1] == {"bad_magic"}
    assert kinds[2] == {"bad_version"}
    assert kinds[3] | kinds[4] <= {"truncated", "malformed"}  # a wrong length field: short or trailing bytes
    assert all(kinds[i] == {"forged"} for i in range(HEADER_SIZE, len(data)))


def test_every_truncation_is_refused():
    data = encode(_env(), KEY)
    assert {_kind(data[:n]) for n in range(len(data))} == {"truncated"}
    assert _kind(data + b"\0") == "malformed"  # trailing bytes after the tag


def test_oversized_refused_on_send_and_on_receive():
    def ack(n: int) -> Envelope:
        return _env("ack", {"detail": "x" * n})

    fixed = len(encode(ack(0), KEY))
    assert len(encode(ack(MAX_DATAGRAM - fixed), KEY)) == MAX_DATAGRAM  # the limit itself is allowed
    with pytest.raises(WireError) as info:
        encode(ack(MAX_DATAGRAM - fixed + 1), KEY)
    assert info.value.kind == "oversized"
    assert _kind(frame(b"{}" + b" " * MAX_DATAGRAM, KEY)) == "oversized"
    assert _kind(bytes(70_000)) == "oversized"


def test_bad_magic_and_bad_version():
    data = encode(_env(), KEY)
    assert _kind(b"XP" + data[2:]) == "bad_magic"
    assert _kind(encode(_env(version=2), KEY)) == "bad_version"
    assert _kind(frame(_payload(_env()), KEY, version=0)) == "bad_version"


@pytest.mark.parametrize(
    ("env", "where"),
    [
        (_env(body={"task": "ovr_loc_active", "cov": COV}), "missing key(s) 'pose'"),
        (_env(body={"task": "ovr_loc_active", "pose": [1.0, "2", 0.0], "cov": COV}), "cfp body.pose[1]"),
        (_env(body={"task": "ovr_loc_active", "pose": [1.0, 2.0], "cov": COV}), "array of length 2"),
        (_env(body={"task": 3, "pose": [1.0, 2.0, 0.0], "cov": COV}), "cfp body.task: expected string"),
        (_env(body={"task": "t", "pose": [1.0, 2.0, 0.0], "cov": COV, "extra": 1}), "unknown key 'extra'"),
        (
            _env("register", {"name": "a", "type": "pa", "host": "h", "port": True, "tasks": []}),
            "port: expected integer",
        ),
        (_env("inform", {"pose": [1.0, float("nan"), 0.0], "cov": COV}), "inform body.pose[1]"),
        (_env("teleport", {}), "unknown message type 'teleport'"),
        (_env("ack", []), "ack body: expected an object"),
        (_env(seq=-1), "envelope seq"),
        (_env(seq=True), "envelope seq"),
        (_env(epoch=1.5), "envelope epoch"),
        (_env(sender=""), "envelope sender"),
        (_env(receiver="r" * (wire.MAX_NAME + 1)), "envelope receiver"),
        (_env(conv=None), "envelope conv"),
        (_env(deadline=-1.0), "envelope deadline"),
        (_env(deadline=float("inf")), "envelope deadline"),
        (_env(reply_to="7"), "envelope reply_to"),
    ],
)
def test_schema_errors_refused_on_send_and_on_receive(env, where):
    with pytest.raises(WireError) as info:
        encode(env, KEY)
    assert info.value.kind == "schema" and where in str(info.value)
    # the same envelope signed with the right key by a sender that skips the checks is dropped on receive
    obj = {
        "t": env.type,
        "s": env.sender,
        "r": env.receiver,
        "c": env.conv,
        "q": env.seq,
        "e": env.epoch,
        "d": env.deadline,
        "b": env.body,
        "a": env.reply_to,
    }
    try:
        payload = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:  # NaN / inf cannot be written as strict JSON; as a literal they are "malformed"
        assert _kind(frame(json.dumps(obj).encode(), KEY)) == "malformed"
        return
    assert _kind(frame(payload, KEY)) == "schema"


def test_envelope_keys_and_payload_shape():
    env = _env()
    assert _kind(frame(_payload(env, q=None), KEY)) == "schema"  # a missing envelope key
    assert _kind(frame(_payload(env, z=1), KEY)) == "schema"  # an unknown one
    assert decode(frame(_payload(env, a=3), KEY), KEY).reply_to == 3
    for payload in (
        b"[1,2]",
        b'"cfp"',
        b"null",
        b"NaN",
        b'{"t":NaN}',
        b"\xc3\x28",
        b"[" * 4000 + b"]" * 4000,
        b'{"q":1' + b"0" * 5000 + b"}",
    ):
        assert _kind(frame(payload, KEY)) == "malformed", payload[:20]


def test_validate_body_accepts_each_minimal_body():
    minimal = {
        "register": {"name": "pa1", "type": "pa", "host": "127.0.0.1", "port": 1, "tasks": []},
        "directory": {"version": 0, "agents": []},
        "pong": {"name": "x", "epoch": 1, "uptime_s": 0.5},
        "cfp": {"task": "t", "pose": [0, 0, 0], "cov": COV},
        "propose": {"task": "t", "cov": COV, "t_loc_s": 0.2},
        "inform": {"pose": [0, 0, 0], "cov": COV},
        "failure": {"reason": "pipeline"},
    }
    for type_ in MESSAGE_TYPES:
        validate_body(type_, minimal.get(type_, {}))
    entry = {"name": "pa1", "type": "pa", "host": "h", "port": 1, "tasks": ["ovr_loc_active"], "epoch": 5}
    validate_body("directory", {"version": 3, "agents": [entry]})
    with pytest.raises(WireError, match=r"directory body.agents\[0\]: missing key\(s\) 'port'"):
        validate_body("directory", {"version": 3, "agents": [{k: v for k, v in entry.items() if k != "port"}]})


def test_schema_typos_fail_at_import():
    with pytest.raises(ValueError, match=r"vispos.agents.schema cfp\.pose\[\]: unknown JSON type 'float'"):
        schema._verify(Obj(required={"pose": ArrayOf("float")}), "cfp")
    with pytest.raises(ValueError, match="both required and optional"):
        schema._verify(Obj(required={"a": "string"}, optional={"a": "string"}), "x")
    for name, spec in BODY_SCHEMAS.items():
        schema._verify(spec, name)


def test_replay_window():
    guard = ReplayGuard()
    epoch = 100

    def accept(sender: str, ep: int, seq: int) -> None:
        guard.check(sender, ep, seq)
        guard.commit(sender, ep, seq)

    def refused(sender: str, ep: int, seq: int) -> str:
        before = guard.snapshot()
        with pytest.raises(WireError) as info:
            guard.check(sender, ep, seq)
        assert guard.snapshot() == before  # check never changes state when it raises
        return info.value.kind

    for seq in (5, 3, 4, 10):  # out of order within the window is fine
        accept("pa1", epoch, seq)
    assert refused("pa1", epoch, 4) == "replay"  # a duplicate
    accept("pa1", epoch, 10 + REPLAY_WINDOW)
    assert refused("pa1", epoch, 10) == "replay"  # now older than the window
    accept("pa1", epoch, 11)  # the oldest seq still inside it
    accept("ra1", 1, 4)  # windows are per sender
    before = guard.snapshot()
    guard.check("pa1", epoch, 12)  # check alone records nothing
    assert guard.snapshot() == before
    accept("pa1", epoch + 1, 1)  # a restarted sender: new epoch, seqs start again
    assert guard.snapshot()["pa1"] == (epoch + 1, 1, 0b1)
    assert refused("pa1", epoch, 200) == "stale_epoch"  # the old process is refused
    for seq in range(2, 3 * REPLAY_WINDOW):
        accept("pa1", epoch + 1, seq)
    assert guard.snapshot()["pa1"][2] == (1 << REPLAY_WINDOW) - 1  # the window stays bounded
    accept("pa1", epoch + 1, 2**62)  # a jump far beyond the window forgets it (and costs no memory)
    assert guard.snapshot()["pa1"] == (epoch + 1, 2**62, 0b1)
    assert refused("pa1", epoch + 1, 2**62 - REPLAY_WINDOW) == "replay"
    accept("pa1", epoch + 1, 2**62 - REPLAY_WINDOW + 1)


def test_deadline_expiry():
    env = _env(deadline=1000.0)
    check_deadline(env, now=999.9)
    with pytest.raises(WireError) as info:
        check_deadline(env, now=1000.1)
    assert info.value.kind == "expired"
    check_deadline(_env(deadline=0.0), now=1e12)  # 0: no deadline
    with pytest.raises(WireError):
        check_deadline(env)  # default now: the wall clock, long past 1970 + 1000 s


def _key_file(path, content: bytes | str, mode: int = 0o600):
    (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    path.chmod(mode)
    return path


def test_load_key_files(tmp_path):
    hex_file = _key_file(tmp_path / "key.hex", KEY.hex() + "\n")
    assert load_key(str(hex_file)) == KEY
    raw = _key_file(tmp_path / "key.raw", b"\x00\x01 a raw secret key of 32 bytes or more \xff\n")
    assert load_key(raw) == b"\x00\x01 a raw secret key of 32 bytes or more \xff"
    odd = _key_file(tmp_path / "odd", "abc" * 11)  # 33 hex digits: not hex, so the raw text is the key
    assert load_key(odd) == b"abc" * 11
    short = _key_file(tmp_path / "short.hex", "00ff" * 15)  # 30 bytes
    with pytest.raises(ValueError, match=r"short\.hex: key of 30 bytes, need >= 32"):
        load_key(short)
    _key_file(tmp_path / "empty", b"  \n")
    with pytest.raises(ValueError, match="empty: key of 0 bytes"):
        load_key(tmp_path / "empty")
    with pytest.raises(ValueError, match=r"missing\.key: cannot read"):
        load_key(tmp_path / "missing.key")
    # as ssh does with a private key: a key file others can read is refused, naming the fix
    for mode in (0o644, 0o640, 0o606):
        shared = _key_file(tmp_path / f"shared{mode:o}.hex", KEY.hex(), mode)
        with pytest.raises(
            ValueError,
            match=rf"shared{mode:o}\.hex: readable or writable by others \(mode "
            rf"{mode:o}\); chmod 600",
        ):
            load_key(shared)
    with pytest.warns(DevKeyWarning, match="development key"):
        assert load_key(None) == DEV_KEY
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_key(hex_file)  # a real key: no warning


def test_a_key_rotation_signs_with_the_new_key_and_accepts_both(tmp_path):
    """``--key-file NEW --key-file OLD``: datagrams are signed with the new key; those of agents still on the
    old key are accepted, those of a third key are not; three keys, or one key twice, are refused."""
    old, new, other = KEY, bytes(range(100, 132)), bytes(range(200, 232))
    files = [_key_file(tmp_path / name, k.hex()) for name, k in (("new", new), ("old", old), ("other", other))]
    keys = load_keys([files[0], files[1]])
    assert keys == (new, old) and load_keys([files[0]]) == new
    data = encode(_env(), keys)
    assert decode(data, new) == _env() and _kind(data, key=old) == "forged"  # signed with the new key only
    assert decode(encode(_env(), old), keys) == _env()  # an agent still on the old key
    assert _kind(encode(_env(), other), key=keys) == "forged"
    with pytest.raises(ValueError, match="at most 2"):
        load_keys(files)
    with pytest.raises(ValueError, match="the same key"):
        load_keys([files[0], _key_file(tmp_path / "copy", new.hex())])
