"""The on-board camera as the landmark models read it: its mount on the robot and its pinhole CCD (paper 2.2).

:class:`CameraMount` is where the camera sits on the robot and where it looks; :class:`PinholeCamera` what a
prediction reads of the whole camera (``sim.scenario.model.OnboardCamera`` is one). The paper's measurement
equations (:mod:`uncertainty.landmark`) read the mount's ``x``, ``y`` and ``yaw``; the sheet estimator
(:mod:`uncertainty.sheet`) its height and pitch too. Pure Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["NO_MOUNT", "CameraMount", "PinholeCamera"]


@dataclass(frozen=True)
class CameraMount:
    """Where the on-board camera sits on the robot: position ``(x, y)`` (m) in the robot frame (x forward,
    y left), ``yaw`` (rad), the facing of its optical axis relative to the robot heading, and, for the sheet
    estimator (:mod:`uncertainty.sheet`), ``z`` the optical centre's height above the floor (m) and ``pitch``
    (rad, up positive).

    This is ``sim.scenario.model.OnboardCamera`` (``position``, ``yaw``, ``pitch``). The paper's measurement
    equations need a horizontal optical axis and do not depend on the height (module docstring): they read
    ``x``, ``y``, ``yaw`` only, and :func:`predict_covariance` refuses a pitched camera.
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    z: float = 0.0
    pitch: float = 0.0

    @classmethod
    def of(cls, camera: Any) -> CameraMount:
        """The mount of any object with ``position`` (x, y[, z]), ``yaw`` and optionally ``pitch`` (e.g. an
        ``OnboardCamera``)."""
        pos = tuple(float(v) for v in camera.position)
        return cls(
            pos[0], pos[1], float(camera.yaw), pos[2] if len(pos) > 2 else 0.0, float(getattr(camera, "pitch", 0.0))
        )


class PinholeCamera(Protocol):
    """An on-board pinhole camera as the landmark model reads it (``sim.scenario.model.OnboardCamera`` is one):
    ``focal`` length (m), ``pixel_pitch`` (m, in u and v) and ``resolution`` (W, H) of its CCD, with the
    principal point at the CCD centre, and its mount on the robot (:meth:`CameraMount.of`): ``position`` (x, y,
    z) in the robot frame, ``yaw`` and ``pitch`` (rad)."""

    @property
    def focal(self) -> float: ...

    @property
    def pixel_pitch(self) -> tuple[float, float]: ...

    @property
    def resolution(self) -> tuple[int, int]: ...

    @property
    def position(self) -> tuple[float, float, float]: ...

    @property
    def yaw(self) -> float: ...

    @property
    def pitch(self) -> float: ...


NO_MOUNT = CameraMount()
"""A camera at the robot centre facing the robot heading (the paper's eq. 13 case)."""
