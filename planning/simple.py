"""The simple positioning strategy of paper 5.4, the baseline the planned sequences are compared with.

"Using the simple strategy the robot observes its positional uncertainty. When the uncertainty exceeds
the threshold value, the robot uses the on-board camera to measure the distance and angle to an artificial
landmark or, if there is no landmark in the field of view, it asks for the positioning service from the
external cameras." An unsuccessful attempt costs its time and the robot stays where it is: it does not
move during the attempt, keeps its covariance and tries again at the next path sample.

:class:`SimplePolicy` is the decision, shared by the run on the model (:func:`simple_strategy`) and the
closed-loop execution in the testbed (``vispos.studies.execute``), where the decision is taken online from the
executed covariance and the real pipelines decide success. At a path sample whose arriving 95 % area
exceeds ``threshold_cm2`` (default: C_max, as in the paper, which used the same 500 cm² for both
strategies; the robot reacts only once the threshold is passed, so with threshold = C_max every action it
takes follows a sample above C_max):

* a landmark in view (its :class:`planning.actions.ActionTable` valid there): the one whose fix gives the
  smallest merged area; the robot turns to face it and back (``turn_cost_per_rad`` per radian);
* else a request to the overhead cameras: the cameras that can see the robot (model valid) answer, the one
  whose fix gives the smallest merged area is used, at its cost band; when none can, the request fails and
  costs ``failed_request_s`` (default: the largest overhead cost, a request that times out).

Motion between samples is the graph's (``uncertainty.odometry.motion_between`` from sample ``i`` to
``i + 1``, nominal path headings; the turn from the start heading and to the goal heading included), the
fix is the information-form merge (eq. 23) -- the same rule as :meth:`planning.graph.ActionGraph.check_sequence`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.actions import ActionTable
from planning.graph import area95_cm2, jsonable_aid, merge_batch, within_bound
from uncertainty.gaussian import validate_covariance
from uncertainty.odometry import OdometryModel, motion_between, turn
from uncertainty.se2 import wrap_angle

__all__ = ["Decision", "SimplePolicy", "SimpleResult", "simple_strategy"]


@dataclass(frozen=True)
class Decision:
    """What the simple strategy tries at a sample: ``type`` (``landmark``/``overhead``), ``aid`` (None
    for a request no camera can answer), the table it uses (None then), the heading it turns to (None:
    stays on the path heading) and the cost (s) of the attempt, turning included."""

    type: str
    aid: Any
    table: ActionTable | None
    heading: float | None
    cost_s: float

    def cov(self, i: int) -> NDArray[np.float64] | None:
        """The model's ``C_S`` of the fix at sample ``i`` (None when the model says it fails)."""
        return None if self.table is None or not self.table.valid[i] else self.table.cov[i]


@dataclass(frozen=True)
class SimplePolicy:
    """The decision rule of the simple strategy (module docstring) over the single-aid ``tables``
    (combination tables are ignored: the simple robot uses one aid at a time)."""

    tables: Sequence[ActionTable]
    threshold_cm2: float
    turn_cost_per_rad: float = 0.0
    failed_request_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.threshold_cm2 > 0.0:
            raise ValueError(f"the simple strategy's threshold must be > 0 cm^2, got {self.threshold_cm2}")

    @classmethod
    def of(
        cls,
        tables: Sequence[ActionTable],
        threshold_cm2: float,
        turn_cost_per_rad: float = 0.0,
        failed_request_s: float | None = None,
    ) -> SimplePolicy:
        """The policy over ``tables``; ``failed_request_s`` defaults to the largest overhead cost in them
        (0 without overhead actions)."""
        if failed_request_s is None:
            costs = [float(np.nanmax(t.cost_s)) for t in tables if t.type == "overhead" and t.valid.any()]
            failed_request_s = max(costs, default=0.0)
        return cls(tuple(tables), float(threshold_cm2), float(turn_cost_per_rad), float(failed_request_s))

    def _best(self, kind: str, i: int, C: NDArray[np.float64]) -> ActionTable | None:
        cands = [t for t in self.tables if t.type == kind and t.valid[i]]
        if not cands:
            return None
        areas = [float(area95_cm2(merge_batch(C, t.cov[i]))) for t in cands]
        return cands[min(range(len(cands)), key=lambda k: (areas[k], float(cands[k].cost_s[i])))]

    def decide(self, i: int, C: ArrayLike, path_heading: float) -> Decision | None:
        """The attempt at sample ``i`` for the covariance ``C`` on arrival (None: area within threshold)."""
        C = np.asarray(C, dtype=float)
        if within_bound(area95_cm2(C), self.threshold_cm2):
            return None
        lm = self._best("landmark", i, C)
        if lm is not None:
            if lm.heading is None:
                raise ValueError(f"landmark table {lm.aid!r} has no heading: a landmark fix needs a heading")
            psi = float(lm.heading[i])
            extra = 2.0 * abs(float(wrap_angle(psi - path_heading)))
            return Decision("landmark", lm.aid, lm, psi, float(lm.cost_s[i]) + self.turn_cost_per_rad * extra)
        oh = self._best("overhead", i, C)
        if oh is not None:
            return Decision("overhead", oh.aid, oh, None, float(oh.cost_s[i]))
        return Decision("overhead", None, None, None, float(self.failed_request_s))


@dataclass
class SimpleResult:
    """Outcome of the simple strategy: ``attempts`` (dicts ``sample``, ``s_m``, ``type``, ``aid``, ``ok``,
    ``cost_s``), ``profile`` ``(s_m, area95_cm2)`` at the start, on arrival at every sample and after every
    successful fix, ``cost_s`` the total time of all attempts, ``exceeded`` whether any arriving area was
    above C_max (``ok`` is its negation, ``reason`` says where)."""

    method: str
    ok: bool
    reason: str
    cost_s: float
    attempts: list[dict[str, Any]]
    profile: list[tuple[float, float]]
    max_area95_cm2: float
    exceeded: bool
    threshold_cm2: float
    stats: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The stable ``plan.json`` fields (docs/planning.md); ``node`` is None (no action graph), every attempt
        is listed with ``ok``, and ``expected_cost_s`` and ``p_success`` are None: the strategy decides online,
        so what its attempts cost depends on how they turn out."""
        return {
            "method": self.method,
            "ok": self.ok,
            "reason": self.reason,
            "cost_s": self.cost_s,
            "actions": [
                {
                    "node": None,
                    "s_m": a["s_m"],
                    "type": a["type"],
                    "aid": jsonable_aid(a["aid"]),
                    "ok": a["ok"],
                    "cost_s": a["cost_s"],
                }
                for a in self.attempts
            ],
            "max_area95_cm2": self.max_area95_cm2,
            "profile": [{"s_m": s, "area95_cm2": a} for s, a in self.profile],
            "expected_cost_s": None,
            "p_success": None,
        }


def simple_strategy(
    path: Any,
    odometry: Any,
    tables: Sequence[ActionTable],
    c0: ArrayLike,
    cmax_cm2: float,
    threshold_cm2: float | None = None,
    *,
    turn_cost_per_rad: float = 0.0,
    failed_request_s: float | None = None,
    start_heading: float | None = None,
    goal_heading: float | None = None,
) -> SimpleResult:
    """Run the simple strategy on the model along ``path`` (module docstring).

    ``tables``: the action tables of the path (:mod:`planning.actions`); ``c0``: covariance at the start;
    ``cmax_cm2``: the bound the result is judged by; ``threshold_cm2``: when to act (default ``cmax_cm2``);
    ``failed_request_s``: cost of an overhead request no camera can answer (default: the largest overhead
    cost in ``tables``, else 0)."""
    od = OdometryModel.of(odometry)
    k, b = od.k, od.wheel_base
    cmax = float(cmax_cm2)
    if not cmax > 0.0:
        raise ValueError(f"C_max must be > 0 cm^2, got {cmax_cm2}")
    policy = SimplePolicy.of(
        tables, cmax if threshold_cm2 is None else float(threshold_cm2), turn_cost_per_rad, failed_request_s
    )
    poses = np.column_stack([np.asarray(path.points, float), np.asarray(path.headings, float)])
    s = np.asarray(path.s, dtype=float)
    h0 = float(poses[0, 2] if start_heading is None else start_heading)
    C = validate_covariance(c0, 3, "c0")
    profile = [(float(s[0]), float(area95_cm2(C)))]
    C = turn(C, float(wrap_angle(poses[0, 2] - h0)), k, b, h0)
    attempts: list[dict[str, Any]] = []
    exceeded_at: list[float] = []
    for i in range(len(poses)):
        if i > 0:
            F, Q = motion_between(poses[i - 1], poses[i], k, b)
            C = F @ C @ F.T + Q
            profile.append((float(s[i]), float(area95_cm2(C))))
        if i == len(poses) - 1 and goal_heading is not None:
            C = turn(C, float(wrap_angle(goal_heading - poses[i, 2])), k, b, poses[i, 2])
            profile[-1] = (float(s[i]), float(area95_cm2(C)))
        if not within_bound(profile[-1][1], cmax):
            exceeded_at.append(float(s[i]))
        d = policy.decide(i, C, float(poses[i, 2]))
        if d is None:
            continue
        cs = d.cov(i)
        attempts.append(
            {"sample": i, "s_m": float(s[i]), "type": d.type, "aid": d.aid, "ok": cs is not None, "cost_s": d.cost_s}
        )
        if cs is not None:
            C = _fix(C, cs, d.heading, float(poses[i, 2]), k, b)
            profile.append((float(s[i]), float(area95_cm2(C))))
    cost = float(sum(a["cost_s"] for a in attempts))
    reason = (
        ""
        if not exceeded_at
        else (f"C_max exceeded at {len(exceeded_at)} path sample(s), first at s = {exceeded_at[0]:.2f} m")
    )
    return SimpleResult(
        "simple",
        not exceeded_at,
        reason,
        cost,
        attempts,
        profile,
        max(a for _, a in profile),
        bool(exceeded_at),
        policy.threshold_cm2,
        {"failed_attempts": sum(not a["ok"] for a in attempts)},
    )


def _fix(
    C: NDArray[np.float64],
    cs: NDArray[np.float64],
    heading: float | None,
    path_heading: float,
    k: tuple[float, float],
    b: float,
) -> NDArray[np.float64]:
    """Turn to ``heading`` (if any), merge the fix ``cs`` (information form), turn back to the path."""
    if heading is None:
        return merge_batch(C, cs)
    dphi = float(wrap_angle(heading - path_heading))
    C = merge_batch(turn(C, dphi, k, b, path_heading), cs)
    return turn(C, -dphi, k, b, heading)
