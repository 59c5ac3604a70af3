"""Body schemas of the agents' messages (paper section 4.2).

Each message type of the wire protocol (:mod:`vispos.agents.wire`) has one :class:`Obj` here: its required and
optional keys and their JSON types. :func:`vispos.agents.wire.validate_body` checks every body against it, on send
and on receive, so an agent never acts on a body of the wrong shape. A key that is not declared is refused
unless the schema is ``open`` (then undeclared keys may hold any JSON value).

A type spec is one of

- a JSON type name: ``"string"``, ``"integer"`` (an int, not a bool), ``"number"`` (an int or a finite float,
  not a bool), ``"boolean"``, ``"null"``, ``"object"`` (any object), ``"array"`` (any array);
- :class:`Obj`: an object with its own required / optional keys;
- :class:`ArrayOf`: an array whose items all match one spec, with an optional length range.

Extending the protocol: add a message type by adding an entry to :data:`BODY_SCHEMAS`, or a key by adding it
to the entry's ``required`` / ``optional`` mapping. Nothing else in this module is meant to change. A spec
naming an unknown JSON type, or a key both required and optional, fails at import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = ["AGENT_ENTRY", "BODY_SCHEMAS", "JSON_TYPES", "POSE", "POSE_COV", "TASKS", "ArrayOf", "Obj", "Spec"]

JSON_TYPES = frozenset({"string", "integer", "number", "boolean", "null", "object", "array"})
"""The JSON type names a spec may use."""


@dataclass(frozen=True)
class Obj:
    """An object spec: ``required`` keys must be present, ``optional`` ones may be; both map key -> spec.
    ``open=True`` also admits undeclared keys (with any JSON value)."""

    required: Mapping[str, Spec] = field(default_factory=dict)
    optional: Mapping[str, Spec] = field(default_factory=dict)
    open: bool = False


@dataclass(frozen=True)
class ArrayOf:
    """An array spec: every item matches ``item``; its length lies in [``min_len``, ``max_len``]
    (``max_len=None``: no upper bound beyond the datagram size)."""

    item: Spec
    min_len: int = 0
    max_len: int | None = None


Spec = str | Obj | ArrayOf
"""A type spec (see the module docstring)."""

TASKS = ("ovr_loc_active", "ovr_loc_passive", "cam_loc_active", "cam_loc_passive")
"""The positioning task types of the paper (section 4.2): overhead-camera and on-board-camera localisation,
active (the agent localises another) and passive (the agent is localised)."""

POSE = ArrayOf("number", 3, 3)
"""A pose ``[x, y, theta]`` (m, m, rad)."""

POSE_COV = ArrayOf(ArrayOf("number", 3, 3), 3, 3)
"""A 3x3 pose covariance, rows in the order ``[x, y, theta]``."""

AGENT_ENTRY = Obj(
    required={"name": "string", "type": "string", "host": "string", "port": "integer", "tasks": ArrayOf("string")},
    optional={"epoch": "integer"},
)
"""One agent of the directory: its symbolic name, type (``"oa"``, ``"pa"``, ``"ra"``), address, port and the
tasks it can perform (paper section 4.2)."""

_SCHEMAS: dict[str, Obj] = {
    # Directory service (paper section 4.2): an agent entering the system registers with the OA, which sends
    # the (versioned) directory to all; heartbeats keep an agent listed, deregister removes it.
    "register": Obj(
        required={"name": "string", "type": "string", "host": "string", "port": "integer", "tasks": ArrayOf("string")}
    ),
    "directory": Obj(required={"version": "integer", "agents": ArrayOf(AGENT_ENTRY)}),
    "heartbeat": Obj(optional={"directory_version": "integer", "queue": "integer"}),
    "deregister": Obj(optional={"reason": "string"}),
    # Liveness probe, answered by every Endpoint itself (vispos.agents.transport).
    "ping": Obj(),
    "pong": Obj(required={"name": "string", "epoch": "integer", "uptime_s": "number"}, optional={"type": "string"}),
    # FIPA Contract Net (paper section 4.2): the manager's call for proposals carries its
    # pose estimate; a bid carries the predicted covariance C_RA(PA) and T_loc; the result carries the pose.
    "cfp": Obj(
        required={"task": "string", "pose": POSE, "cov": POSE_COV},
        optional={"topic": "string", "robot": "string", "model": "string"},
    ),  # H5: vispos.agents.contract_net
    "propose": Obj(
        required={"task": "string", "cov": POSE_COV, "t_loc_s": "number"},
        optional={"area95_cm2": "number", "pose": POSE, "steps": ArrayOf("object")},
    ),
    "refuse": Obj(optional={"task": "string", "reason": "string"}),
    "accept": Obj(optional={"task": "string", "sim": "object"}),  # H5: "sim" = simulation truth, vispos.agents.world
    "reject": Obj(optional={"task": "string", "reason": "string"}),
    "inform": Obj(
        required={"pose": POSE, "cov": POSE_COV},
        optional={
            "task": "string",
            "t_s": "number",
            "area95_cm2": "number",
            "steps": ArrayOf("object"),
            "detail": "object",
        },
    ),
    "failure": Obj(required={"reason": "string"}, optional={"task": "string", "detail": "object"}),
    # The generic answer: an Endpoint's handler returning a dict sends it as an "ack" body.
    "ack": Obj(optional={"ok": "boolean", "detail": "string"}, open=True),
}

BODY_SCHEMAS: Mapping[str, Obj] = MappingProxyType(_SCHEMAS)
"""Message type -> body schema; its keys are the protocol's message types (``vispos.agents.wire.MESSAGE_TYPES``)."""


def _verify(spec: Spec, where: str) -> None:
    """Raise ValueError naming ``where`` for a spec that could never match (a typo in a schema)."""
    if isinstance(spec, Obj):
        both = spec.required.keys() & spec.optional.keys()
        if both:
            raise ValueError(f"vispos.agents.schema {where}: key(s) {sorted(both)} both required and optional")
        for key, sub in {**spec.required, **spec.optional}.items():
            _verify(sub, f"{where}.{key}")
    elif isinstance(spec, ArrayOf):
        _verify(spec.item, f"{where}[]")
    elif spec not in JSON_TYPES:
        raise ValueError(f"vispos.agents.schema {where}: unknown JSON type {spec!r} (one of {sorted(JSON_TYPES)})")


for _name, _schema in _SCHEMAS.items():
    _verify(_schema, _name)
