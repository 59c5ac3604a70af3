"""Positioning actions along a path from the sensor models: the action space of paper 5.2.

For every aid the sensor model is evaluated ONCE for all path samples (vectorised), giving an
:class:`ActionTable`: per sample whether the action is possible, the covariance ``C_S`` it yields
(paper section 3, closed form), its cost from the scenario's cost table and the heading it needs.
:func:`providers` then serves the tables to :func:`planning.graph.build_action_graph`.

The sensor models come in as fix models: callables returning a prediction with ``valid`` and ``cov`` (the
two-level models' total covariance, ``cov_frame + cov_sys``, ``docs/error-model.md``; e.g.
``sim.fix_models.OverheadFixModel`` and ``LandmarkFixModel``, or the paper's closed forms).

* Overhead camera (:func:`overhead_table`, paper 2.1 / 3.2): the camera's fix model ``model(poses, visible)``
  at the nominal pose ``[x_i, y_i, heading_i]`` (the robot stops on the path, heading None = the path's);
  possible where the model says the robot is measurable (>= 3 LEDs in the calibrated field of view and not
  occluded: ``visible``, computed by the caller); the cost is the overhead band of the angle between the
  camera's vertical (``model.position``) and the robot centre at LED height.
* Landmark (:func:`landmark_table`, paper 2.2 / 3.3): the robot turns on the spot to
  ``uncertainty.landmark.facing_heading`` (the fixed camera's axis through the landmark centre) and the
  landmark's fix model ``model(poses)`` is evaluated at that pose; possible where the model says so
  (in the image, obliquity, size), where the cost table has a band for the camera's distance ``l`` to the
  landmark (eq. 9) and where ``line_of_sight(camera_xy, landmark)`` says nothing occludes it. The turn's
  cost is added by the graph builder (``turn_cost_per_rad``).
* Combination (:func:`combined_table`, paper 5.2 "more than one positioning action ... at a given point"):
  an overhead fix and a landmark fix at the same sample, node type ``"overhead+landmark"``, aid
  ``(camera, landmark id)``; its covariance is the information-form merge of the two (eq. 23, the two
  measurements are independent), its cost the sum, its heading the landmark's. The overhead fix is taken
  at the path heading and the landmark fix at the facing heading; the turn between them is the
  landmark's turn and its small odometry noise is not modelled inside the node.

Costs (paper 5.2, a look-up table): a band ``(upto, t)`` applies to values ``<= upto``, the first one
that fits; beyond the last band the action is not offered. This module is pure NumPy on top of
``uncertainty``: occlusion comes in as a callable, calibrations and scenario objects are duck-typed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.graph import Action, ActionProvider, merge_batch
from planning.reliability import SuccessRates, expected_costs
from uncertainty.landmark import facing_heading
from uncertainty.onboard_camera import CameraMount

__all__ = [
    "ActionTable",
    "LineOfSight",
    "OverheadModel",
    "band_cost",
    "combined_table",
    "facing_poses",
    "inflated",
    "landmark_table",
    "overhead_table",
    "providers",
    "single_aids",
    "with_combinations",
    "with_success",
]

#: ``line_of_sight(camera_xy (N, 2), landmark) -> (N,) bool``: True where nothing hides the landmark
LineOfSight = Callable[[NDArray[np.float64], Any], NDArray[np.bool_]]


class OverheadModel(Protocol):
    """An overhead camera's fix model as :func:`overhead_table` uses it (e.g. ``sim.fix_models.OverheadFixModel``):
    ``model(poses, visible)`` a prediction with ``valid`` and ``cov``, ``position`` the camera's ``(x, y, z)``."""

    @property
    def position(self) -> Sequence[float]: ...

    def __call__(self, poses: NDArray[np.float64], visible: ArrayLike | None, /) -> Any: ...


@dataclass(frozen=True, eq=False)
class ActionTable:
    """One aid's action at every path sample: ``valid`` (n,), ``cov`` (n, 3, 3) ``C_S`` (NaN where not
    valid), ``cost_s`` (n,) without turning (NaN where not valid), ``heading`` (n,) the heading the action
    needs (None: the path heading) and ``detail`` (n,) a model quantity for reports (deg off axis for
    overhead cameras, m of camera distance for landmarks); ``success`` (n,) the probability that one attempt
    succeeds and ``retry_s`` (n,) the expected time of the failed attempts before one does
    (:func:`with_success`; None: the action never fails); ``cov_sys`` (n, 3, 3) the systematic part of ``cov``,
    the installation's error that every fix of the aid shares (None: not split, e.g. a combination)."""

    type: str
    aid: Any
    valid: NDArray[np.bool_]
    cov: NDArray[np.float64]
    cost_s: NDArray[np.float64]
    heading: NDArray[np.float64] | None
    detail: NDArray[np.float64]
    success: NDArray[np.float64] | None = None
    retry_s: NDArray[np.float64] | None = None
    cov_sys: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return len(self.valid)

    def action(self, i: int) -> Action | None:
        """The provider tuple ``(type, aid, C_S, cost_s, heading, p_success, retry_s)`` at sample ``i``, None if
        not valid."""
        if not self.valid[i]:
            return None
        heading = None if self.heading is None else float(self.heading[i])
        p = 1.0 if self.success is None else float(self.success[i])
        retry = 0.0 if self.retry_s is None else float(self.retry_s[i])
        return (self.type, self.aid, self.cov[i], float(self.cost_s[i]), heading, p, retry)


def band_cost(bands: Iterable[Any], values: ArrayLike) -> NDArray[np.float64]:
    """Cost (s) of each value from a cost table: the ``t`` of the first band (``upto``, ``t``; objects with
    those attributes, e.g. ``sim.scenario.CostBand``, or pairs) whose ``upto >= value``; NaN beyond the last
    band or for NaN values."""
    rows = [(float(b.upto), float(b.t)) if hasattr(b, "upto") else (float(b[0]), float(b[1])) for b in bands]
    v = np.asarray(values, dtype=float)
    out = np.full(v.shape, np.nan)
    for upto, t in reversed(rows):
        out = np.where(v <= upto, t, out)
    return out


def _poses(path: Any) -> NDArray[np.float64]:
    return np.column_stack([np.asarray(path.points, dtype=float), np.asarray(path.headings, dtype=float)])


def overhead_table(
    path: Any, name: str, model: OverheadModel, leds: Any, bands: Iterable[Any], visible: ArrayLike | None = None
) -> ActionTable:
    """The overhead camera ``name``'s action along ``path`` (module docstring).

    ``model(poses, visible)`` the camera's fix model (a prediction with ``valid`` and ``cov``; its
    ``position`` gives the off-axis angle), ``leds`` the robot's LED layout (its ``height``), ``bands`` the
    overhead cost bands (``upto`` in rad off the vertical), ``visible`` (n, 4) which LEDs the camera can see at
    each sample (occlusion by obstacles; None: all)."""
    poses = _poses(path)
    pred = model(poses, visible)
    cx, cy, cz = (float(v) for v in model.position)
    off_axis = np.arctan2(np.hypot(poses[:, 0] - cx, poses[:, 1] - cy), cz - float(leds.height))
    cost = band_cost(bands, off_axis)
    valid = pred.valid & np.isfinite(cost)
    return ActionTable(
        "overhead",
        name,
        valid,
        np.where(valid[:, None, None], pred.cov, np.nan),
        np.where(valid, cost, np.nan),
        None,
        np.degrees(off_axis),
        cov_sys=_systematic(pred, valid),
    )


def facing_poses(path: Any, landmark: Any, mount: CameraMount) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The poses (n, 3) at which :func:`landmark_table` evaluates the landmark's fix model, each path sample turned
    to face the landmark (heading 0 where it cannot), and the facing heading (n,) (NaN where it cannot)."""
    pts = np.asarray(path.points, dtype=float)
    heading = facing_heading(pts, np.asarray(landmark.pose, dtype=float), mount)
    return np.column_stack([pts, np.where(np.isfinite(heading), heading, 0.0)]), heading


def landmark_table(
    path: Any,
    landmark: Any,
    mount: CameraMount,
    model: Callable[[NDArray[np.float64]], Any],
    bands: Iterable[Any],
    line_of_sight: LineOfSight | None = None,
) -> ActionTable:
    """The landmark's action along ``path`` after turning to face it (module docstring).

    ``landmark``: ``id`` and ``pose`` ``[x, y, normal]``; ``mount``: the on-board camera's mount on the robot;
    ``model(poses)``: the landmark's fix model (a prediction with ``valid`` and ``cov``); ``bands``: landmark
    cost bands (``upto`` in m of the camera's distance to the landmark centre); ``line_of_sight``: occlusion
    test (None: never occluded)."""
    pts = np.asarray(path.points, dtype=float)
    X_L = np.asarray(landmark.pose, dtype=float)
    poses, heading = facing_poses(path, landmark, mount)
    has = np.isfinite(heading)
    pred = model(poses)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    cam_xy = np.column_stack([pts[:, 0] + c * mount.x - s * mount.y, pts[:, 1] + s * mount.x + c * mount.y])
    dist = np.hypot(cam_xy[:, 0] - X_L[0], cam_xy[:, 1] - X_L[1])
    cost = band_cost(bands, dist)
    valid = has & pred.valid & np.isfinite(cost)
    if line_of_sight is not None and valid.any():
        idx = np.flatnonzero(valid)
        seen = np.asarray(line_of_sight(cam_xy[idx], landmark), dtype=bool)
        valid[idx[~seen]] = False
    return ActionTable(
        "landmark",
        int(landmark.id),
        valid,
        np.where(valid[:, None, None], pred.cov, np.nan),
        np.where(valid, cost, np.nan),
        np.where(has, heading, np.nan),
        dist,
        cov_sys=_systematic(pred, valid),
    )


def _systematic(pred: Any, valid: NDArray[np.bool_]) -> NDArray[np.float64] | None:
    """The systematic part of a fix model's prediction where the action is valid (None: the model has no
    two-level split, e.g. the paper's closed forms)."""
    cov_sys = getattr(pred, "cov_sys", None)
    return None if cov_sys is None else np.where(valid[:, None, None], cov_sys, np.nan)


def single_aids(kind: str, aid: Any) -> list[tuple[str, Any]]:
    """The single aids ``(type, aid)`` of an action: itself, or the parts of a combination (:func:`combined_table`:
    type ``"overhead+landmark"``, aid ``(camera, landmark id)``)."""
    return list(zip(kind.split("+"), aid if "+" in kind else (aid,), strict=True))


def combined_table(overhead: ActionTable, landmark: ActionTable) -> ActionTable:
    """Both actions at one sample (module docstring): valid where both are, ``C_S`` their information merge
    (``(C_o^-1 + C_l^-1)^-1``), cost the sum, the landmark's heading."""
    valid = overhead.valid & landmark.valid
    cov = np.full_like(overhead.cov, np.nan)
    if valid.any():
        cov[valid] = merge_batch(overhead.cov[valid], landmark.cov[valid])
    return ActionTable(
        f"{overhead.type}+{landmark.type}",
        (overhead.aid, landmark.aid),
        valid,
        cov,
        np.where(valid, overhead.cost_s + landmark.cost_s, np.nan),
        landmark.heading,
        landmark.detail,
        None if overhead.success is None and landmark.success is None else _success(overhead) * _success(landmark),
        None if overhead.retry_s is None and landmark.retry_s is None else _retry(overhead) + _retry(landmark),
    )


def _success(table: ActionTable) -> NDArray[np.float64]:
    return np.ones(len(table)) if table.success is None else table.success


def _retry(table: ActionTable) -> NDArray[np.float64]:
    return np.zeros(len(table)) if table.retry_s is None else table.retry_s


def with_success(table: ActionTable, rates: SuccessRates) -> ActionTable:
    """A single aid's ``table`` with the validated success of one attempt at each sample (``rates`` by the
    table's ``detail``) and the expected time of the failed attempts, ``t (1/p - 1)`` for an attempt of ``t``
    (:func:`planning.reliability.expected_costs`): each part of a combination is tried until it succeeds."""
    if "+" in table.type:
        raise ValueError(f"with_success takes a single aid's table, got a {table.type!r} combination")
    p = rates.probability(table.type, table.detail)
    retry = np.where(table.valid, expected_costs(np.nan_to_num(table.cost_s), p) - np.nan_to_num(table.cost_s), 0.0)
    return dataclasses.replace(table, success=p, retry_s=retry)


def inflated(table: ActionTable, factor: float) -> ActionTable:
    """``table`` with its covariances ``C_S`` times ``factor`` (a validated margin, :mod:`planning.risk`)."""
    if not (math.isfinite(factor) and factor > 0.0):
        raise ValueError(f"an inflation factor must be positive and finite, got {factor!r}")
    f = float(factor)
    return dataclasses.replace(table, cov=table.cov * f, cov_sys=None if table.cov_sys is None else table.cov_sys * f)


def with_combinations(tables: Sequence[ActionTable]) -> list[ActionTable]:
    """``tables`` plus the :func:`combined_table` of every (overhead, landmark) pair possible somewhere."""
    out = list(tables)
    for o in (t for t in tables if t.type == "overhead"):
        for lm in (t for t in tables if t.type == "landmark"):
            if np.any(o.valid & lm.valid):
                out.append(combined_table(o, lm))
    return out


def providers(tables: Sequence[ActionTable]) -> list[ActionProvider]:
    """One action provider per table for :func:`planning.graph.build_action_graph` (``provider(i, pose)``
    returns the table's action at sample ``i``, if any; the pose is the path's, already in the table)."""

    def serve(table: ActionTable) -> ActionProvider:
        def provider(i: int, pose: NDArray[np.float64]) -> list[Action]:
            act = table.action(i)
            return [] if act is None else [act]

        return provider

    return [serve(t) for t in tables]
