"""What a detector's output on a golden frame says of its target, how two outputs differ, and how far one is
from the ground truth.

The target of an overhead frame is the placed robot (the output itself); of an on-board frame the landmark the
robot faces (``truth["landmark"]``): the detection of that id with a pose, else the first of that id
(:func:`target`). Outputs follow the detector interface (:mod:`vispos.studies.golden.pipelines`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uncertainty.se2 import wrap_angle

__all__ = ["accuracy", "accuracy_summary", "cov_ratio", "drift", "target"]


def target(kind: str, output: Mapping[str, Any], truth: Mapping[str, Any]) -> dict[str, Any]:
    """``{"ok", "reason", "pose", "cov", "points_px"}`` of the frame's target in ``output``: overhead, the LED
    centres; on-board, the landmark's inner-frame corners (``reason`` "not_found" / "wrong_id" when no detection
    has the landmark's id: nothing read, or only other ids)."""
    if kind == "overhead":
        return {k: output.get(k) for k in ("ok", "reason", "pose", "cov")} | {"points_px": output.get("centres_px")}
    dets = [d for d in output.get("detections", []) if d["id"] == truth["landmark"]]
    det = next((d for d in dets if d["pose"] is not None), dets[0] if dets else None)
    if det is None:
        reason = output.get("reason") or ("wrong_id" if output.get("detections") else "not_found")
        return {"ok": False, "reason": reason, "pose": None, "cov": None, "points_px": None}
    ok = det["pose"] is not None
    reason = None if ok else (det.get("reason") or output.get("reason") or "no_pose")
    return {"ok": ok, "reason": reason, "pose": det["pose"], "cov": det.get("cov"), "points_px": det["corners_px"]}


def cov_ratio(recorded: Sequence[Sequence[float]], now: Sequence[Sequence[float]]) -> float:
    """How far covariance ``now`` is from ``recorded``: the largest of lambda and 1 / lambda over the generalised
    eigenvalues lambda of (now, recorded) -- 1 for equal matrices, 2 when ``now`` is twice ``recorded`` in some
    direction (or half); inf when either is not positive definite."""
    A, B = np.asarray(now, dtype=float), np.asarray(recorded, dtype=float)
    try:
        L = np.linalg.cholesky(B)
        Li = np.linalg.inv(L)
        lam = np.linalg.eigvalsh(Li @ A @ Li.T)
    except np.linalg.LinAlgError:
        return math.inf
    if lam.min() <= 0.0:
        return math.inf
    return float(max(lam.max(), 1.0 / lam.min()))


def _pose_changes(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(position change m, |heading change| rad) between poses ``a`` and ``b``."""
    return float(math.hypot(b[0] - a[0], b[1] - a[1])), abs(float(wrap_angle(b[2] - a[2])))


def _found(points: Sequence[Any] | None) -> list[int]:
    return [i for i, p in enumerate(points or []) if p is not None]


def _outcome(t: Mapping[str, Any]) -> str:
    return "ok" if t["ok"] else str(t["reason"] or "failed")


def drift(recorded: Mapping[str, Any], now: Mapping[str, Any], tolerances: Mapping[str, float]) -> list[dict[str, Any]]:
    """Every quantity of target ``now`` that moved from ``recorded`` (both :func:`target`) beyond
    ``tolerances``: ``outcome`` (ok, or the reason code), ``position_m``, ``heading_rad``, ``points_px`` (the
    largest move of a point found in both), ``points_found`` (which points were found), ``cov_ratio``
    (:func:`cov_ratio`). Each row ``{"quantity", "recorded", "now", "change", "tolerance"}``."""
    rows: list[dict[str, Any]] = []

    def row(quantity: str, rec: Any, cur: Any, change: float | None, tol: float | None) -> None:
        rows.append({"quantity": quantity, "recorded": rec, "now": cur, "change": change, "tolerance": tol})

    if _outcome(recorded) != _outcome(now):
        row("outcome", _outcome(recorded), _outcome(now), None, None)
    if recorded["pose"] is not None and now["pose"] is not None:
        dxy, dth = _pose_changes(recorded["pose"], now["pose"])
        if dxy > tolerances["position_m"]:
            row("position_m", recorded["pose"][:2], now["pose"][:2], dxy, tolerances["position_m"])
        if dth > tolerances["heading_rad"]:
            row("heading_rad", recorded["pose"][2], now["pose"][2], dth, tolerances["heading_rad"])
    elif (recorded["pose"] is None) != (now["pose"] is None):
        row("pose", recorded["pose"], now["pose"], None, None)
    found_rec, found_now = _found(recorded["points_px"]), _found(now["points_px"])
    if found_rec != found_now:
        row("points_found", found_rec, found_now, None, None)
    both = sorted(set(found_rec) & set(found_now))
    if both:
        moves = [math.dist(recorded["points_px"][i], now["points_px"][i]) for i in both]
        k = int(np.argmax(moves))
        if moves[k] > tolerances["points_px"]:
            row(
                "points_px",
                recorded["points_px"][both[k]],
                now["points_px"][both[k]],
                moves[k],
                tolerances["points_px"],
            )
    if recorded["cov"] is not None and now["cov"] is not None:
        ratio = cov_ratio(recorded["cov"], now["cov"])
        if ratio > tolerances["cov_ratio"]:
            row("cov_ratio", None, None, ratio, tolerances["cov_ratio"])
    elif (recorded["cov"] is None) != (now["cov"] is None):
        row("cov", recorded["cov"] is not None, now["cov"] is not None, None, None)
    return rows


def accuracy(t: Mapping[str, Any], truth: Mapping[str, Any]) -> dict[str, Any]:
    """Target ``t`` (:func:`target`) against the ground truth: ``fix`` (a pose given), ``refuse`` (the frame
    must be refused), ``position_error_m``, ``heading_error_rad`` and ``points_error_px`` (RMS over the points
    both give; the truth's are the true LED images or inner-frame corners), None where there is nothing to
    compare."""
    out: dict[str, Any] = {
        "fix": t["pose"] is not None,
        "refuse": bool(truth["refuse"]),
        "position_error_m": None,
        "heading_error_rad": None,
        "points_error_px": None,
    }
    if t["pose"] is not None and not truth["refuse"]:
        out["position_error_m"], out["heading_error_rad"] = _pose_changes(truth["pose"], t["pose"])
    true_points = truth.get("points_px")
    if t["points_px"] is not None and true_points is not None and not truth["refuse"]:
        both = [i for i in _found(t["points_px"]) if true_points[i] is not None]
        if both:
            d2 = [math.dist(t["points_px"][i], true_points[i]) ** 2 for i in both]
            out["points_error_px"] = float(math.sqrt(sum(d2) / len(d2)))
    return out


def _rms(values: Sequence[float]) -> float | None:
    return float(math.sqrt(sum(v * v for v in values) / len(values))) if values else None


def accuracy_summary(rows: Sequence[tuple[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """Per kind (``overhead``, ``onboard``) over (kind, :func:`accuracy`) ``rows``: ``frames`` and ``fixes`` of
    the frames to locate, RMS and largest position error (m), RMS heading error (rad), RMS point error (px);
    and ``must_refuse`` / ``refused`` of the adversarial frames."""
    out: dict[str, Any] = {}
    for kind in sorted({k for k, _ in rows}):
        nominal = [a for k, a in rows if k == kind and not a["refuse"]]
        adversarial = [a for k, a in rows if k == kind and a["refuse"]]
        pos = [a["position_error_m"] for a in nominal if a["position_error_m"] is not None]
        out[kind] = {
            "frames": len(nominal),
            "fixes": sum(a["fix"] for a in nominal),
            "position_rms_m": _rms(pos),
            "position_max_m": max(pos) if pos else None,
            "heading_rms_rad": _rms([a["heading_error_rad"] for a in nominal if a["heading_error_rad"] is not None]),
            "points_rms_px": _rms([a["points_error_px"] for a in nominal if a["points_error_px"] is not None]),
            "must_refuse": len(adversarial),
            "refused": sum(not a["fix"] for a in adversarial),
        }
    return out
