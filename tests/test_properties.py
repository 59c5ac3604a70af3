"""Property-based tests (Hypothesis) of the two readers that take input from outside the project: the scenario
loader and the wire decoder. Each gets 2 000 generated inputs (fixed seed, ``derandomize``): a reader either
returns its result or raises its documented error -- ``ScenarioError`` naming a key, ``WireError`` of a
documented kind -- and never accepts what it must refuse (a scenario with a non-finite number, a datagram with
an altered byte)."""

from __future__ import annotations

import json
import math
import re
import unicodedata

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.scenario import ScenarioError, loads_scenario
from sim.scenario.load import default_scenario_path
from sim.scenario.summary import scenario_to_dict
from vispos.agents import wire

pytestmark = pytest.mark.slow

LAB = default_scenario_path().read_text(encoding="utf-8")
ASSIGNMENTS = [i for i, line in enumerate(LAB.splitlines()) if re.match(r"^\s*[A-Za-z_]+\s*=", line)]
"""The lines of the default scenario that assign a value (the mutation sites)."""

SETTINGS = settings(
    max_examples=2000,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

_numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, 0.5, 16, 16384, 2**63]),
)
_text = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)
_scalars = st.one_of(
    _numbers.map(lambda v: _toml(v)),
    st.booleans().map(lambda b: "true" if b else "false"),
    _text.map(lambda s: _toml(s)),
)
_literals = st.one_of(
    _scalars,
    st.lists(_numbers, max_size=5).map(lambda v: "[" + ", ".join(_toml(x) for x in v) + "]"),
    st.lists(_scalars, max_size=3).map(lambda v: "[" + ", ".join(v) + "]"),
    st.dictionaries(st.sampled_from(["model", "focal_mm", "fov_deg", "k", "x"]), _scalars, max_size=3).map(
        lambda d: "{ " + ", ".join(f"{k} = {v}" for k, v in d.items()) + " }"
    ),
    st.sampled_from(["", "=", "[", "{", '"', "[[x]]", "nan", "-inf"]),
)


def _toml(value: object) -> str:
    """A TOML literal of a number or a string (strings JSON-escaped, which TOML's basic strings read, with DEL
    escaped too)."""
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    return str(value)


def _all_finite(value: object) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(_all_finite(v) for v in value)
    return True


@SETTINGS
@given(edits=st.lists(st.tuples(st.sampled_from(ASSIGNMENTS), st.one_of(st.none(), _literals)), min_size=1, max_size=3))
def test_the_scenario_loader_accepts_or_names_the_key(edits):
    """The default scenario with 1-3 assignments replaced by generated literals (numbers of any size or sign,
    NaN, infinities, strings with any character, arrays, inline tables, broken syntax) or deleted: the loader
    returns a scenario or raises ScenarioError with a one-line message naming the file, and an accepted
    scenario holds finite numbers only, inside the loader's bounds."""
    lines = LAB.splitlines()
    for at, literal in edits:
        key = lines[at].split("=", 1)[0]
        lines[at] = "" if literal is None else f"{key}= {literal}"
    text = "\n".join(lines) + "\n"
    try:
        scenario = loads_scenario(text, "fuzz.toml")
    except ScenarioError as exc:
        message = str(exc)
        assert message.startswith("fuzz.toml: ") and "\n" not in message
        return
    assert _all_finite(scenario_to_dict(scenario)), "an accepted scenario holds a non-finite number"
    assert all(0 < v <= 1000 for v in scenario.room.size)
    for cam in scenario.cameras:
        assert all(16 <= v <= 16384 for v in cam.resolution)
        assert 0 < cam.position[0] < scenario.room.size[0] and 0 < cam.position[1] < scenario.room.size[1]
    for robot in scenario.robots:
        assert all(16 <= v <= 16384 for v in robot.camera.resolution)
        assert not any(unicodedata.category(c).startswith("C") for c in robot.name)


KEY = b"k" * 32
_names = st.text(st.characters(exclude_categories=("Cs",)), min_size=0, max_size=10)
_finite = st.floats(allow_nan=False, allow_infinity=False)
_json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), _finite, _names),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(_names, inner, max_size=3)),
    max_leaves=8,
)


def _envelopes() -> st.SearchStrategy[dict]:
    """JSON objects that look like envelopes: the envelope's keys (some missing, some extra) with values of any
    JSON type, or of the right type."""
    types = st.one_of(st.sampled_from(sorted(wire.MESSAGE_TYPES)), _names)
    fields = {
        "t": types,
        "s": _names,
        "r": _names,
        "c": _names,
        "q": st.integers(min_value=-1, max_value=2**64),
        "e": st.integers(min_value=-1, max_value=2**64),
        "d": _finite,
        "b": _json_values,
        "a": st.one_of(st.none(), st.integers()),
    }
    return st.fixed_dictionaries({}, optional={**fields, "zz": _json_values})


@SETTINGS
@given(
    kind=st.sampled_from(["bytes", "flipped", "json"]),
    raw=st.binary(max_size=300),
    obj=_envelopes(),
    flip=st.integers(min_value=0, max_value=10**6),
)
def test_the_wire_decoder_returns_an_envelope_or_a_documented_error(kind, raw, obj, flip):
    """Arbitrary bytes, an authenticated datagram with one bit flipped, and authenticated JSON objects shaped
    like envelopes: ``decode`` gives an envelope or a WireError of a documented kind; a flipped bit is never
    accepted; an accepted envelope re-encodes to a datagram that decodes to itself."""
    if kind == "bytes":
        data = raw
    else:
        payload = json.dumps(obj, allow_nan=False).encode("utf-8")
        data = wire.frame(payload, KEY) if len(payload) < 60000 else raw
        if kind == "flipped":
            b = bytearray(data)
            i = flip % (8 * len(b))
            b[i // 8] ^= 1 << (i % 8)
            data = bytes(b)
    try:
        env = wire.decode(data, KEY)
    except wire.WireError as exc:
        assert exc.kind in wire.DROP_KINDS
        return
    assert kind == "json", "an altered or random datagram was accepted"
    again = wire.decode(wire.encode(env, KEY), KEY)
    assert again == env and np.isfinite(env.deadline)
