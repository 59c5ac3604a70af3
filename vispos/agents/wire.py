"""The agents' wire protocol: an authenticated, versioned, size-limited envelope.

Pure (no sockets, no asyncio): :mod:`vispos.agents.transport` sends and receives what this module encodes.

Datagram layout (big-endian)::

    b"VP" | version: u8 | n: u16 | payload: n bytes of compact JSON | tag: 32 bytes HMAC-SHA256

The tag is HMAC-SHA256 with the shared key over everything before it (header + payload). :func:`decode`
checks the size, the header and then the tag with :func:`hmac.compare_digest` *before* it parses any JSON, so
a forged datagram costs one HMAC and is never parsed. The payload is the envelope as a JSON object with short
keys (``separators=(",", ":")``, sorted keys, strict: no NaN/Infinity)::

    t type, s sender, r receiver, c conversation id, q seq, e epoch, d deadline, b body, a reply_to (absent: None)

Every failure raises :class:`WireError` whose ``kind`` is one of :data:`DROP_KINDS`; a receiver counts the
datagram under that kind and drops it. Sequence numbers and epochs are checked by :class:`ReplayGuard`, the
deadline by :func:`check_deadline` (both separate from :func:`decode`, which is stateless).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import struct
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vispos.agents import clock
from vispos.agents.schema import BODY_SCHEMAS, ArrayOf, Obj, Spec

__all__ = [
    "DEV_KEY",
    "DROP_KINDS",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_DATAGRAM",
    "MAX_KEYS",
    "MAX_NAME",
    "MAX_SENDERS",
    "MESSAGE_TYPES",
    "MIN_KEY_BYTES",
    "PROTOCOL_VERSION",
    "REPLAY_WINDOW",
    "TAG_SIZE",
    "DevKeyWarning",
    "Envelope",
    "Keys",
    "ReplayGuard",
    "WireError",
    "check_deadline",
    "decode",
    "encode",
    "frame",
    "key_list",
    "load_key",
    "load_keys",
    "validate_body",
]

PROTOCOL_VERSION = 1
MAX_DATAGRAM = 8192
"""Bytes; a bigger datagram is refused on send and dropped on receive (far below UDP's 65507)."""
MAGIC = b"VP"
_HEADER = struct.Struct(">2sBH")
HEADER_SIZE = _HEADER.size
TAG_SIZE = hashlib.sha256().digest_size
MAX_NAME = 128
"""Longest sender / receiver / conversation id, in characters."""
_MAX_INT = (1 << 63) - 1
MIN_KEY_BYTES = 32
"""Shortest HMAC key accepted (bytes): the SHA-256 block's half, the length the key's strength tops out at."""
MAX_KEYS = 2
"""Keys an agent holds at once: the current one, which signs, and during a rotation the previous one, which is
still accepted."""
Keys = bytes | tuple[bytes, ...]
"""One key, or the keys of a rotation (the first signs; every one is accepted)."""
MAX_SENDERS = 4096
"""Senders a :class:`ReplayGuard` remembers; beyond, the one with the oldest epoch is forgotten (every ``ping``
comes from a new sender, and the state must not grow without bound)."""
REPLAY_WINDOW = 1024
"""Seqs per sender remembered by :class:`ReplayGuard` (an older seq of the current epoch is a replay)."""

MESSAGE_TYPES: frozenset[str] = frozenset(BODY_SCHEMAS)
"""The protocol's message types: the keys of :data:`vispos.agents.schema.BODY_SCHEMAS`."""

DROP_KINDS = (
    "oversized",
    "truncated",
    "bad_magic",
    "bad_version",
    "forged",
    "malformed",
    "schema",
    "replay",
    "stale_epoch",
    "expired",
    "misaddressed",
)
"""Why a datagram is dropped: size > MAX_DATAGRAM; shorter than its header says; wrong magic; other protocol
version; tag mismatch (wrong key or altered bytes); payload not a JSON object; envelope or body not matching
the schema; seq already seen or older than the replay window; epoch older than the sender's current one;
deadline passed; addressed to another agent (``misaddressed``: set by the transport, not by this module)."""

DEV_KEY = b"vispos-development-key-NOT-SECRET"
"""The key used when no key file is configured. Public: anyone can forge messages. For development only."""

_ENVELOPE_KEYS = {
    "t": "type",
    "s": "sender",
    "r": "receiver",
    "c": "conv",
    "q": "seq",
    "e": "epoch",
    "d": "deadline",
    "b": "body",
}
_OPTIONAL_KEYS = {"a": "reply_to"}
_HEX = re.compile(rb"(?:[0-9a-fA-F]{2})+")


class WireError(ValueError):
    """A datagram that cannot be sent or must be dropped; ``kind`` is one of :data:`DROP_KINDS`."""

    def __init__(self, kind: str, detail: str) -> None:
        if kind not in DROP_KINDS:
            raise ValueError(f"unknown WireError kind {kind!r}")
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


class DevKeyWarning(UserWarning):
    """Raised (as a warning) when the public development key :data:`DEV_KEY` is used."""


@dataclass(frozen=True)
class Envelope:
    """One message. ``receiver`` ``"*"`` means broadcast / any; ``seq`` increases strictly per sender within an
    ``epoch`` (the sender's process epoch, ``time.time_ns()`` at start, so a restart has a larger one);
    ``deadline`` is UNIX time in s (0: none); ``reply_to`` the seq of the message this one answers."""

    type: str
    sender: str
    receiver: str
    conv: str
    seq: int
    epoch: int
    deadline: float
    body: dict = field(hash=False)
    reply_to: int | None = None
    version: int = PROTOCOL_VERSION


def _json_type(value: Any) -> str:
    """The JSON type name of a Python value (``"integer"`` for ints, ``"number"`` for floats)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, dict):
        return "object"
    if isinstance(value, list | tuple):
        return "array"
    return type(value).__name__


def _matches(value: Any, spec: str) -> bool:
    kind = _json_type(value)
    if spec == "number":
        return kind == "integer" or (kind == "number" and math.isfinite(value))
    return kind == spec


def _check(value: Any, spec: Spec, where: str) -> None:
    """Raise ``WireError("schema")`` naming ``where`` unless ``value`` matches ``spec``."""
    if isinstance(spec, Obj):
        if not isinstance(value, dict):
            raise WireError("schema", f"{where}: expected an object, got {_json_type(value)}")
        missing = [k for k in spec.required if k not in value]
        if missing:
            raise WireError("schema", f"{where}: missing key(s) {', '.join(map(repr, missing))}")
        for key, item in value.items():
            sub = spec.required.get(key, spec.optional.get(key))
            if sub is None:
                if not spec.open:
                    raise WireError("schema", f"{where}: unknown key {key!r:.40}")
                continue
            _check(item, sub, f"{where}.{key}")
        return
    if isinstance(spec, ArrayOf):
        if not isinstance(value, list | tuple):
            raise WireError("schema", f"{where}: expected an array, got {_json_type(value)}")
        if len(value) < spec.min_len or (spec.max_len is not None and len(value) > spec.max_len):
            bound = f"{spec.min_len}..{'' if spec.max_len is None else spec.max_len}"
            raise WireError("schema", f"{where}: array of length {len(value)}, expected {bound}")
        for i, item in enumerate(value):
            _check(item, spec.item, f"{where}[{i}]")
        return
    if not _matches(value, spec):
        raise WireError("schema", f"{where}: expected {spec}, got {_json_type(value)}")


def validate_body(type: str, body: Any) -> None:
    """Check ``body`` against the schema of message ``type`` (:data:`vispos.agents.schema.BODY_SCHEMAS`); raises
    ``WireError("schema", ...)`` naming the type and the offending key."""
    schema = BODY_SCHEMAS.get(type) if isinstance(type, str) else None
    if schema is None:
        raise WireError("schema", f"unknown message type {type!r}")
    _check(body, schema, f"{type} body")


def _validate(env: Envelope) -> None:
    """Check every envelope field's type and range, then the body: ``WireError("schema")`` otherwise."""
    for name in ("sender", "receiver", "conv"):
        value = getattr(env, name)
        if not isinstance(value, str) or not 0 < len(value) <= MAX_NAME:
            raise WireError(
                "schema", f"envelope {name}: expected a string of 1..{MAX_NAME} characters, got {value!r:.40}"
            )
    for name in ("seq", "epoch"):
        value = getattr(env, name)
        if _json_type(value) != "integer" or not 0 <= value <= _MAX_INT:
            raise WireError("schema", f"envelope {name}: expected an integer in [0, 2^63), got {value!r:.40}")
    if env.reply_to is not None and (_json_type(env.reply_to) != "integer" or not 0 <= env.reply_to <= _MAX_INT):
        raise WireError(
            "schema", f"envelope reply_to: expected null or an integer in [0, 2^63), got {env.reply_to!r:.40}"
        )
    if not _matches(env.deadline, "number") or env.deadline < 0:
        raise WireError("schema", f"envelope deadline: expected a number >= 0, got {env.deadline!r:.40}")
    validate_body(env.type, env.body)


def key_list(key: Keys) -> tuple[bytes, ...]:
    """``key`` as a tuple of 1..:data:`MAX_KEYS` keys of at least :data:`MIN_KEY_BYTES` bytes; ValueError."""
    keys = (key,) if isinstance(key, bytes) else tuple(key)
    if not 1 <= len(keys) <= MAX_KEYS or not all(isinstance(k, bytes) and len(k) >= MIN_KEY_BYTES for k in keys):
        raise ValueError(f"1 or {MAX_KEYS} keys of >= {MIN_KEY_BYTES} bytes each are needed")
    return keys


def encode(env: Envelope, key: Keys) -> bytes:
    """The datagram of ``env`` (see the module docstring), authenticated with ``key`` (the first of a
    rotation's keys).

    Raises ``WireError("schema")`` for an envelope or body that :func:`decode` would refuse (so a sender learns
    of its own bug at once), ``WireError("oversized")`` for a datagram over :data:`MAX_DATAGRAM` bytes."""
    if _json_type(env.version) != "integer" or not 0 <= env.version <= 0xFF:
        raise WireError("schema", f"envelope version: expected an integer in 0..255, got {env.version!r:.40}")
    _validate(env)
    obj = {short: getattr(env, name) for short, name in _ENVELOPE_KEYS.items()}
    if env.reply_to is not None:
        obj["a"] = env.reply_to
    try:
        payload = json.dumps(obj, separators=(",", ":"), sort_keys=True, allow_nan=False, ensure_ascii=False).encode(
            "utf-8"
        )
    except (TypeError, ValueError) as exc:
        raise WireError("schema", f"{env.type} body is not JSON-ready: {exc}") from exc
    size = HEADER_SIZE + len(payload) + TAG_SIZE
    if size > MAX_DATAGRAM:
        raise WireError("oversized", f"{env.type} datagram of {size} bytes > {MAX_DATAGRAM}")
    return frame(payload, key if isinstance(key, bytes) else key_list(key)[0], env.version)


def frame(payload: bytes, key: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    """Header + ``payload`` + tag: the datagram layout of the module docstring, with no check of the payload
    (:func:`encode` is the checked way to build one; this is its last step, public for tests and tools)."""
    if len(payload) > 0xFFFF:
        raise WireError("oversized", f"payload of {len(payload)} bytes does not fit the 16-bit length field")
    head = _HEADER.pack(MAGIC, version, len(payload)) + payload
    return head + hmac.digest(key, head, "sha256")


def _refuse_constant(name: str) -> None:
    raise ValueError(f"non-finite number {name}")


def decode(data: bytes, key: Keys) -> Envelope:
    """The envelope in datagram ``data``, authenticated with ``key`` (any of a rotation's keys); raises
    :class:`WireError` (one of
    :data:`DROP_KINDS` except replay / stale_epoch / expired / misaddressed) for anything else.

    Order: size, header (magic, version, length), tag (constant time) and only then JSON, envelope, body."""
    size = len(data)
    if size > MAX_DATAGRAM:
        raise WireError("oversized", f"datagram of {size} bytes > {MAX_DATAGRAM}")
    if size < HEADER_SIZE + TAG_SIZE:
        raise WireError("truncated", f"datagram of {size} bytes < {HEADER_SIZE + TAG_SIZE} (header + tag)")
    magic, version, length = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError("bad_magic", f"magic {magic!r}, expected {MAGIC!r}")
    if version != PROTOCOL_VERSION:
        raise WireError("bad_version", f"protocol version {version}, expected {PROTOCOL_VERSION}")
    expected = HEADER_SIZE + length + TAG_SIZE
    if size < expected:
        raise WireError("truncated", f"datagram of {size} bytes, its header says {expected}")
    if size > expected:
        raise WireError("malformed", f"{size - expected} trailing bytes after the tag")
    head, tag = data[:-TAG_SIZE], data[-TAG_SIZE:]
    keys = (key,) if isinstance(key, bytes) else key_list(key)
    if not any([hmac.compare_digest(hmac.digest(k, head, "sha256"), tag) for k in keys]):  # every key, always
        raise WireError("forged", "HMAC-SHA256 tag mismatch (wrong key or altered datagram)")
    try:
        obj = json.loads(head[HEADER_SIZE:].decode("utf-8"), parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise WireError("malformed", f"payload is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError("malformed", f"payload is a JSON {_json_type(obj)}, not an object")
    missing = sorted(_ENVELOPE_KEYS.keys() - obj.keys())
    unknown = sorted(obj.keys() - _ENVELOPE_KEYS.keys() - _OPTIONAL_KEYS.keys())
    if missing or unknown:
        names = [f"missing {_ENVELOPE_KEYS[k]!r}" for k in missing] + [f"unknown key {k!r:.20}" for k in unknown]
        raise WireError("schema", f"envelope: {', '.join(names)}")
    fields = {name: obj[short] for short, name in _ENVELOPE_KEYS.items()}
    env = Envelope(**fields, reply_to=obj.get("a"), version=version)
    _validate(env)
    return env


def check_deadline(env: Envelope, now: float | None = None) -> None:
    """Raise ``WireError("expired")`` if ``env`` has a deadline (UNIX time, s) that is before ``now``
    (default :func:`vispos.agents.clock.wall`: deadlines cross processes, so they are wall-clock times)."""
    if env.deadline and env.deadline < (clock.wall() if now is None else now):
        raise WireError("expired", f"{env.type} from {env.sender}: deadline {env.deadline:.3f} has passed")


@dataclass
class _SenderWindow:
    epoch: int
    top: int
    mask: int
    """Bit i set: seq ``top - i`` was seen (bit 0 is ``top`` itself), for i < window."""


class ReplayGuard:
    """Per-sender replay window (the IPsec / DTLS sliding-window bitmap): the highest epoch
    seen and which of the last ``window`` seqs of that epoch were seen. A higher epoch (a restarted sender)
    resets the window.

    The window is wide (:data:`REPLAY_WINDOW` = 1024) because a sender's seq counter is shared by all its peers
    while a cached answer is re-sent with its original seq: a busy agent must not push the answer a requester
    is still waiting for out of that requester's window.

    :meth:`check` only reads; :meth:`commit` records -- so a datagram is recorded only after it proved valid.

    With a ``path`` the windows outlive the process: they are read from that file when it exists and written
    to it (atomically: a temporary file renamed) on every commit, so a restarted receiver still refuses the
    datagrams its previous process accepted -- without it, traffic captured before a restart could be replayed
    once after it. ValueError naming the file when it cannot be read as such a state."""

    def __init__(self, window: int = REPLAY_WINDOW, path: str | Path | None = None) -> None:
        if window < 1:
            raise ValueError(f"replay window must be >= 1, got {window}")
        self.window = window
        self._senders: dict[str, _SenderWindow] = {}
        self._path = None if path is None else Path(path)
        if self._path is not None and self._path.exists():
            self._senders = self._load(self._path)

    def _load(self, path: Path) -> dict[str, _SenderWindow]:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return {
                str(name): _SenderWindow(int(e), int(top), int(mask, 16) & ((1 << self.window) - 1))
                for name, (e, top, mask) in data["senders"].items()
            }
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(
                f"replay state {path}: cannot read it ({exc}); an agent that cannot remember what "
                "it accepted could accept it again: remove the file only if no traffic to this "
                "agent can have been captured"
            ) from None

    def _save(self) -> None:
        if self._path is None:
            return
        data = {"senders": {n: [w.epoch, w.top, format(w.mask, "x")] for n, w in self._senders.items()}}
        self._path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self._path.with_name(self._path.name + ".tmp")
        tmp.write_text(json.dumps(data, separators=(",", ":")), encoding="utf-8")
        os.replace(tmp, self._path)

    def check(self, sender: str, epoch: int, seq: int) -> None:
        """Raise ``WireError("stale_epoch")`` for an epoch below the sender's current one, ``WireError("replay")``
        for a seq of the current epoch already seen or older than the window; change nothing."""
        state = self._senders.get(sender)
        if state is None or epoch > state.epoch:
            return
        if epoch < state.epoch:
            raise WireError("stale_epoch", f"{sender}: epoch {epoch} < current {state.epoch}")
        age = state.top - seq
        if age >= self.window:
            raise WireError("replay", f"{sender}: seq {seq} older than the window (top {state.top})")
        if age >= 0 and state.mask >> age & 1:
            raise WireError("replay", f"{sender}: seq {seq} already seen")

    def commit(self, sender: str, epoch: int, seq: int) -> None:
        """Record ``seq`` of ``sender`` in ``epoch`` (call after :meth:`check` passed)."""
        state = self._senders.get(sender)
        if state is None or epoch > state.epoch:
            self._senders[sender] = _SenderWindow(epoch, seq, 1)
            if len(self._senders) > MAX_SENDERS:
                del self._senders[min(self._senders, key=lambda name: self._senders[name].epoch)]
        elif seq > state.top:
            shift = seq - state.top
            state.mask = (state.mask << shift | 1) & ((1 << self.window) - 1) if shift < self.window else 1
            state.top = seq
        else:
            state.mask |= 1 << (state.top - seq)
        self._save()

    def snapshot(self) -> dict[str, tuple[int, int, int]]:
        """sender -> (epoch, highest seq, window bitmap): a copy, for inspection and tests."""
        return {name: (s.epoch, s.top, s.mask) for name, s in self._senders.items()}


def load_key(path: str | Path | None) -> bytes:
    """The shared HMAC key: the file's content as hex (if it is an even number of hex digits once surrounding
    whitespace is removed) or else the raw bytes without surrounding whitespace; at least
    :data:`MIN_KEY_BYTES` bytes, in a file only its owner can read (as ssh requires of a private key). ``None``
    gives the public :data:`DEV_KEY` and a :class:`DevKeyWarning` (development only: anyone can forge
    messages). Raises ValueError naming the file."""
    if path is None:
        warnings.warn(
            "no key file given: using the public development key (anyone can forge messages); "
            "pass --key-file for a real deployment",
            DevKeyWarning,
            stacklevel=2,
        )
        return DEV_KEY
    try:
        mode = Path(path).stat().st_mode
        content = Path(path).read_bytes().strip()
    except OSError as exc:
        raise ValueError(f"key file {path}: cannot read it ({exc.strerror or exc})") from exc
    if mode & 0o077:
        raise ValueError(f"key file {path}: readable or writable by others (mode {mode & 0o777:o}); chmod 600 {path}")
    key = bytes.fromhex(content.decode("ascii")) if _HEX.fullmatch(content) else content
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"key file {path}: key of {len(key)} bytes, need >= {MIN_KEY_BYTES} (hex digits or raw bytes)")
    return key


def load_keys(paths: Sequence[str | Path] | None) -> Keys:
    """The keys of ``--key-file`` given 0, 1 or 2 times: none gives :func:`load_key` (None)'s development key,
    one its key, two a rotation (the first, the new key, signs; both are accepted, so agents can change keys one
    at a time). ValueError naming the file, or for more than :data:`MAX_KEYS` or a key given twice."""
    if not paths:
        return load_key(None)
    if len(paths) > MAX_KEYS:
        raise ValueError(f"--key-file given {len(paths)} times: at most {MAX_KEYS} (the new and the old key)")
    keys = tuple(load_key(p) for p in paths)
    if len(set(keys)) != len(keys):
        raise ValueError(f"key files {', '.join(map(str, paths))} hold the same key")
    return keys[0] if len(keys) == 1 else keys
