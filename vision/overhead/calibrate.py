"""Calibrating an overhead fish-eye camera from images of a floor dot pattern (paper sections 2.1, 3.2).

The paper's cameras were calibrated internally (the "spherical transformation": only the distance from
the image centre is corrected) and with respect to the global frame; the errors left after the
correction were measured by comparing the image of a calibration pattern with its ground truth, giving
the primary uncertainty maps of C_fisheye (Fig. 5); the errors of a 1 deg non-vertical mount give
C_mount (Fig. 6); C_D = C_mount + C_fisheye (eq. 19). This module does that on any grey image (rendered
or real; no PyBullet here):

1. :func:`detect_dots`: dark discs on a bright background. The background is estimated by a large
   median filter (robust to the dots, which cover a small fraction of any window) and the image is
   normalised by it, ``w = (B - I) / B`` (0 on the background, 1 on a black dot), which removes uneven
   illumination and vignetting as the homomorphic filter does for the LED frames. Threshold, connected
   components (8-neighbours), size and elongation filters; each dot's own background is taken from a
   ring just outside it, dots with something dark in that ring (a wall, an obstacle, the sheet's
   edge) are dropped, and the centroid is weighted by the darkness against that local background
   over the component grown by one pixel (its blurred rim). Components touching the dark area
   outside the lens circle are dropped.
2. :func:`match_dots`: detections <-> pattern dots, starting from the NOMINAL camera (where it hangs, its
   yaw and the datasheet focal length with an equidistant guess r = f theta, principal point at the CCD
   centre): the common image offset near the centre is found by offset voting (an unknown principal
   point or a small tilt moves the image by more than half the dot spacing there), then mutual nearest
   neighbours within a fraction of the local dot spacing inside a radius, refit, grow the radius, until
   the whole image is matched.
3. :func:`fit_calibration`: ``scipy.optimize.least_squares`` (Levenberg-Marquardt) on the raw-pixel
   reprojection error over the image centre (c_u, c_v), the odd polynomial theta(r) = a1 r + a3 r^3 + ...
   (``n_terms`` terms, default 4), and the camera's x, y and yaw; the height z stays at the nominal value
   (a planar pattern at one height cannot separate height from focal scale). Robust: a soft-L1 loss (by
   reweighting), then outliers beyond 5 local sigmas are dropped and the fit is repeated with a plain
   quadratic loss. A disc's image centroid is not the image of its centre; with the discs' diameters
   the detections are corrected for that through the fitted model (:func:`disc_centroid_offset`) and
   the fit repeated. ``focal_c = 1 / a1``: corrected and raw pixels agree at the image centre. The
   degree is justified by k-fold cross-validation (held-out points, ``meta["degree_study"]``): on the
   default scenario the held-out RMS falls from 2 to 3 terms (cam_west 0.083 -> 0.064 px, cam_east
   0.130 -> 0.103 px) and is flat from 3 to 6 (within 0.1 %); 4 terms cost nothing and leave a margin
   for stronger high-order distortion.
4. The primary maps: residuals (corrected detections minus the corrected projections of the true world
   points, corrected pixels) are split into radial and tangential parts and divided by the correction's
   local gains (G_r = dr_c/dr, G_t = r_c/r, both 1 at the centre), which makes them roughly homogeneous
   ("raw-equivalent"); their mean squares are fitted as even polynomials in the radius (c0 + c1 rho^2 +
   c2 rho^4 + c3 rho^6, a shared c0 so the map is continuous at the centre) by iteratively reweighted
   least squares; then sigma_r^2 = G_r^2 p_r, sigma_t^2 = G_t^2 p_t and, at azimuth phi,
   sigma_u^2 = sigma_r^2 cos^2 phi + sigma_t^2 sin^2 phi, sigma_v^2 = sigma_r^2 sin^2 phi + sigma_t^2 cos^2 phi
   (eq. 18 keeps only the diagonal). Evaluated on a grid over the whole CCD (radius clamped to the data
   radius, so nothing is extrapolated), floored at :data:`SIGMA_FLOOR_PX`. ``valid`` marks grid nodes
   within the largest radius of matched dots: the correction is radial, so a radius seen in any
   azimuth is calibrated in all.
5. :func:`add_mount_maps`: detections of the pattern seen with the mount tilted in N azimuths, corrected
   by the vertical calibration (NOT refitted: the model assumes a vertical camera) and compared with the
   truth projected by it; the mean square displacement over the azimuths per dot is fitted as above.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.ndimage import maximum_filter, median_filter
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from uncertainty.overhead import RADIUS_NORM, rectify, untilt
from uncertainty.overhead_errors import CalibrationErrors
from vision.overhead.calibration import CalibrationError, OverheadCalibration, PrimaryMaps

__all__ = [
    "DEFAULT_TERMS",
    "GRID_SHAPE",
    "SIGMA_FLOOR_PX",
    "Dots",
    "LensFit",
    "add_mount_maps",
    "check_pairing",
    "detect_dots",
    "detect_dots_full",
    "disc_axes",
    "disc_centroid_offset",
    "extrinsic_refit_covariance",
    "fit_calibration",
    "fit_extrinsics",
    "fit_lens",
    "fit_radial_variances",
    "match_dots",
    "mount_displacements",
    "mounted_calibration",
    "nominal_calibration",
    "parameter_covariance",
    "residuals_corrected",
    "sigma_maps",
    "systematic_modes",
]

DEFAULT_TERMS = 4
"""Odd polynomial terms of theta(r) (a1 r + a3 r^3 + a5 r^5 + a7 r^7): the held-out error stops falling there."""
GRID_SHAPE = (33, 25)
"""(columns, rows) of the primary-map grid over the CCD (about 20 px cells on 640 x 480)."""
SIGMA_FLOOR_PX = 0.02
"""Floor of every primary-map sigma (corrected pixels): no pixel is ever claimed exact."""
MAP_POWERS = (1, 2, 3)
"""Even powers rho^(2k) of the radial and tangential variance polynomials (plus a shared constant)."""
OUTLIER_SIGMA = 5.0
ALIGN_CANDIDATES = 5
"""Highest peaks of the shift histogram that :func:`_align_translation` tries."""
ALIGN_SCALES = (1.0, 0.97, 1.03, 0.94, 1.06)
"""Relative focal lengths :func:`_align_translation` tries (the first among equals wins): the lab's tolerance is
2 %, and a 5.4 % shorter focal length (installation 9 of seed 7919) moved the dots 35 px from the centre by 1.9
px, a quarter of their spacing, so that a shift by a ring lined up more of them than the true one."""
ALIGN_MAX_PX = 24.0
"""Largest common image shift the pairing absorbs before any dot is paired (pixels): twice the lab's 3-sigma
principal-point tolerance (12 px), which a 3-sigma mount tilt (1.5 deg, ~4 px) adds to."""
MIN_MATCHED_FRACTION = 0.9
"""Fewest detected dots, as a fraction, that the pairing must give a pattern point for a calibration to be
accepted: a pairing that lost its way pairs far fewer (435 of 915, fitted to 1.75 px RMS, seen from a 70 px
start radius with a 4 % focal error beside a 12 px principal-point offset)."""
SOFT_L1_PX = 0.3
MIN_OUTLIER_PX = 0.5


# ------------------------------------------------------------------------------------------ detection
@dataclass(frozen=True)
class Dots:
    """Detected dark dots: grey-weighted centroids ``uv`` (n, 2) (u right, v down, pixel centres at
    integers), ``area`` (px above threshold), ``elongation`` (sqrt of the moment eigenvalue ratio),
    ``peak`` (largest normalised darkness)."""

    uv: np.ndarray
    area: np.ndarray
    elongation: np.ndarray
    peak: np.ndarray


def _grey(image: np.ndarray) -> np.ndarray:
    """A grey float32 image on the 0-255 scale from uint8 / float (0-1 or 0-255), grey or RGB."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    elif img.ndim != 2:
        raise ValueError(f"detect_dots expects a grey (H, W) or RGB (H, W, 3) image, got shape {img.shape}")
    if img.size == 0:
        raise ValueError("detect_dots: empty image")
    if np.issubdtype(img.dtype, np.floating):
        img = img.astype(np.float32)
        if not np.isfinite(img).all():
            raise ValueError("detect_dots: image contains NaN or infinite values")
        if img.max() <= 1.0 + 1e-6:
            img = img * np.float32(255.0)
        return img
    if img.dtype not in (np.uint8, np.uint16, np.int32, np.int64, np.int16):
        raise ValueError(f"detect_dots: unsupported image dtype {img.dtype}")
    return img.astype(np.float32) * np.float32(255.0 / 65535.0 if img.dtype == np.uint16 else 1.0)


def detect_dots_full(
    image: np.ndarray,
    *,
    background_px: int = 21,
    threshold: float = 0.4,
    min_area: float = 2.0,
    max_area: float = 600.0,
    max_elongation: float = 8.0,
    isolation: float = 0.12,
    min_background: float | None = None,
) -> Dots:
    """Dark dots on a bright background (see the module docstring, step 1).

    ``background_px``: median-filter size (odd, larger than any dot image) of the background that
    normalises the image for the threshold; ``threshold``: on the normalised darkness (B - I) / B;
    ``min_area`` / ``max_area``: pixels above threshold; ``max_elongation``: largest
    sqrt(lambda1 / lambda2) of a component's weighted moments (discs on the floor are elongated
    tangentially far off axis); ``isolation``: a dot whose ring of pixels 2-3 px outside it has its 10th
    percentile darker than its 75th by more than this fraction (a wall, an obstacle or the edge of
    the sheet next to it, which would pull its centroid) is dropped; ``min_background``: grey level
    below which the background counts as dark (outside the lens circle); default a quarter of its
    99th percentile.

    The dot's own background B_ring is a plane fitted to that ring; the centroid weights are
    ``(B_ring - I) / B_ring`` over the component grown by one pixel (its blurred rim), signed (the
    noise in the rim is zero-mean); the shape moments use them clipped at 0.
    """
    grey = _grey(image)
    k = int(background_px) | 1
    if k < 3:
        raise ValueError(f"background_px must be >= 3, got {background_px}")
    background = cv2.medianBlur(np.clip(np.rint(grey), 0, 255).astype(np.uint8), k).astype(np.float32)
    if min_background is None:
        min_background = 0.25 * float(np.percentile(background, 99))
    bright = background >= max(min_background, 1.0)
    bright = cv2.erode(bright.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    weight = np.where(bright, (background - grey) / np.maximum(background, 1.0), 0.0).astype(np.float32)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((weight > threshold).astype(np.uint8), connectivity=8)
    H, W = grey.shape
    out_uv, out_area, out_el, out_peak = [], [], [], []
    k3, k7 = np.ones((3, 3), np.uint8), np.ones((7, 7), np.uint8)
    pad = 4
    for lab in range(1, n):
        x0, y0, bw, bh, area = (int(v) for v in stats[lab])
        if area < min_area or area > max_area:
            continue
        if x0 < pad or y0 < pad or x0 + bw + pad > W or y0 + bh + pad > H:
            continue  # too close to the image border for its ring
        rows, cols = slice(y0 - pad, y0 + bh + pad), slice(x0 - pad, x0 + bw + pad)
        own = labels[rows, cols]
        mine = (own == lab).astype(np.uint8)
        others = cv2.dilate(((own != 0) & (own != lab)).astype(np.uint8), k3) > 0
        grown = (cv2.dilate(mine, k3) > 0) & ~others
        ring = (cv2.dilate(mine, k7) > 0) & ~(cv2.dilate(mine, np.ones((5, 5), np.uint8)) > 0) & ~others
        if not bright[rows, cols][cv2.dilate(mine, k7) > 0].all() or ring.sum() < 8:
            continue  # touches the dark area outside the lens circle
        patch = grey[rows, cols].astype(np.float64)
        ring_grey = patch[ring]
        level = float(np.percentile(ring_grey, 75))
        if level <= 0 or np.percentile(ring_grey, 10) < (1.0 - isolation) * level:
            continue  # not isolated: something dark next to it
        i, j = np.mgrid[rows, cols]
        # the local background: a plane fitted to the ring (illumination gradients across the dot
        # would otherwise tilt the rim weights and pull the centroid by a few hundredths of a pixel)
        A = np.column_stack([np.ones(ring.sum()), j[ring] - j.mean(), i[ring] - i.mean()])
        plane = np.linalg.lstsq(A, ring_grey, rcond=None)[0]
        b_local = plane[0] + plane[1] * (j - j.mean()) + plane[2] * (i - i.mean())
        if b_local.min() <= 0:
            continue
        wk = np.where(grown, (b_local - patch) / b_local, 0.0)
        total = wk.sum()
        if total <= 0:
            continue
        cu, cv = (wk * j).sum() / total, (wk * i).sum() / total
        wp = np.maximum(wk, 0.0)
        du, dv = j - cu, i - cv
        mu = np.array([(wp * du * du).sum(), (wp * du * dv).sum(), (wp * dv * dv).sum()]) / wp.sum()
        tr, det = mu[0] + mu[2], mu[0] * mu[2] - mu[1] ** 2
        disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
        lam1, lam2 = tr / 2 + disc, max(tr / 2 - disc, 1e-6)
        elongation = float(np.sqrt(max(lam1, 1e-6) / lam2))
        if not elongation <= max_elongation:
            continue
        out_uv.append((cu, cv))
        out_area.append(area)
        out_el.append(elongation)
        out_peak.append(float(wk[mine > 0].max()))
    return Dots(
        np.array(out_uv, dtype=float).reshape(-1, 2),
        np.array(out_area, dtype=float),
        np.array(out_el, dtype=float),
        np.array(out_peak, dtype=float),
    )


def detect_dots(image: np.ndarray, **options: Any) -> np.ndarray:
    """Centroids (n, 2) of the dark dots in ``image`` (options: :func:`detect_dots_full`)."""
    return detect_dots_full(image, **options).uv


# ------------------------------------------------------------------------------------------ model
@dataclass(frozen=True)
class _Geometry:
    """The camera model: image centre, theta(r) coefficients a1, a3, ..., position x, y, z, yaw and the tilt
    (rotation vector about world x and y, rad; :func:`uncertainty.overhead.untilt`)."""

    center: np.ndarray
    coeffs: np.ndarray
    xy: np.ndarray
    yaw: float
    z: float
    tilt: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))

    @classmethod
    def from_calibration(cls, calib: OverheadCalibration) -> _Geometry:
        return cls(
            np.asarray(calib.center, dtype=float),
            np.asarray(calib.theta_coeffs, dtype=float),
            np.asarray(calib.position[:2], dtype=float),
            float(calib.yaw),
            float(calib.position[2]),
            np.asarray(calib.tilt, dtype=float),
        )

    def with_terms(self, n: int) -> _Geometry:
        c = np.zeros(n)
        m = min(n, len(self.coeffs))
        c[:m] = self.coeffs[:m]
        return dataclasses.replace(self, coeffs=c)

    def vector(self, free: int | None = None, tilt: bool = True) -> np.ndarray:
        """Parameters [c_u, c_v, b_1..b_free, x, y, yaw, tilt_x, tilt_y], b_k = a_k R^(2k - 1) (R =
        RADIUS_NORM; :func:`uncertainty.overhead.parameter_names`); without the tilt if not ``tilt``."""
        n = len(self.coeffs) if free is None else free
        b = self.coeffs[:n] * RADIUS_NORM ** (2 * np.arange(n) + 1)
        return np.concatenate([self.center, b, self.xy, [self.yaw], self.tilt if tilt else []])

    @classmethod
    def from_vector(
        cls, p: np.ndarray, z: float, tail: np.ndarray | None = None, tilt: np.ndarray | None = None
    ) -> _Geometry:
        """Inverse of :meth:`vector`; ``tail`` holds the coefficients that were not free, ``tilt`` the tilt if
        it was not in ``p``."""
        n = len(p) - (5 if tilt is not None else 7)
        a = p[2 : 2 + n] / RADIUS_NORM ** (2 * np.arange(n) + 1)
        if tail is not None and len(tail):
            a = np.concatenate([a, tail])
        t = np.asarray(p[5 + n : 7 + n] if tilt is None else tilt, dtype=float)
        return cls(np.asarray(p[:2], dtype=float), a, np.asarray(p[2 + n : 4 + n], dtype=float), float(p[4 + n]), z, t)

    def theta(self, r: np.ndarray) -> np.ndarray:
        return _poly(r, self.coeffs)

    def dtheta(self, r: np.ndarray) -> np.ndarray:
        return _dpoly(r, self.coeffs)

    def radius(self, theta: np.ndarray) -> np.ndarray:
        """Inverse of theta(r) by Newton iterations; NaN where it does not converge (beyond the range
        in which the polynomial increases)."""
        t = np.asarray(theta, dtype=float)
        r = t / self.coeffs[0]
        for _ in range(40):
            d = self.dtheta(r)
            step = (self.theta(r) - t) / np.where(d > 0, d, np.nan)
            r = r - step
            if np.all(~np.isfinite(step) | (np.abs(step) < 1e-9)):
                break
        ok = np.isfinite(r) & (self.dtheta(r) > 0) & (np.abs(self.theta(r) - t) < 1e-9) & (r >= 0)
        return np.where(ok, r, np.nan)

    def floor(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera floor coordinates (x', y') and depth below the camera of world points (n, 3)."""
        p = np.asarray(world, dtype=float)
        d = p[..., :2] - self.xy
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], self.z - p[..., 2]

    def project(self, world: np.ndarray) -> np.ndarray:
        """Raw pixels (n, 2) of world points; NaN where the polynomial cannot be inverted."""
        x, y, dz = self.floor(untilt(world, (float(self.xy[0]), float(self.xy[1]), self.z), self.tilt))
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, dz)
        r = self.radius(theta)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(rho > 1e-12, r / np.maximum(rho, 1e-12), self.coeffs[0] ** -1 / np.maximum(dz, 1e-12))
        return np.stack([self.center[0] + x * scale, self.center[1] - y * scale], axis=-1)

    def corrected_truth(self, world: np.ndarray) -> np.ndarray:
        """Corrected pixels of world points (the ideal long-focal-length image of a vertical camera, focal_c =
        1 / a1)."""
        x, y, dz = self.floor(world)
        f = 1.0 / self.coeffs[0]
        return np.stack([self.center[0] + f * x / dz, self.center[1] - f * y / dz], axis=-1)

    def correct(self, uv: np.ndarray) -> np.ndarray:
        d = np.asarray(uv, dtype=float) - self.center
        r = np.hypot(d[..., 0], d[..., 1])
        f = 1.0 / self.coeffs[0]
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(r > 1e-9, f * np.tan(self.theta(r)) / np.maximum(r, 1e-12), 1.0)
        out = self.center + d * ratio[..., None]
        return rectify(out, self.center, f, self.yaw, self.tilt) if np.any(self.tilt) else out

    def gains(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G_r, G_t) = (d r_c / d r, r_c / r) of the spherical transformation (both 1 at r = 0)."""
        r = np.asarray(r, dtype=float)
        f = 1.0 / self.coeffs[0]
        th = self.theta(r)
        g_r = f * self.dtheta(r) / np.cos(th) ** 2
        with np.errstate(invalid="ignore", divide="ignore"):
            g_t = np.where(r > 1e-9, f * np.tan(th) / np.maximum(r, 1e-12), 1.0)
        return g_r, g_t

    def calibration(
        self, scenario: str, camera: str, image_size: tuple[int, int], r_max: float, maps: PrimaryMaps, meta: dict
    ) -> OverheadCalibration:
        return OverheadCalibration(
            scenario,
            camera,
            (int(image_size[0]), int(image_size[1])),
            (float(self.center[0]), float(self.center[1])),
            tuple(float(a) for a in self.coeffs),
            float(r_max),
            float(1.0 / self.coeffs[0]),
            (float(self.xy[0]), float(self.xy[1]), float(self.z)),
            float(self.yaw),
            maps,
            meta,
            tilt=(float(self.tilt[0]), float(self.tilt[1])),
        )


def _poly(r: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    r2 = r * r
    out = np.zeros_like(r)
    for a in coeffs[::-1]:
        out = out * r2 + a
    return out * r


def _dpoly(r: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    r2 = r * r
    out = np.zeros_like(r)
    for k in range(len(coeffs) - 1, -1, -1):
        out = out * r2 + (2 * k + 1) * coeffs[k]
    return out


def _empty_maps(image_size: tuple[int, int], grid_shape: tuple[int, int] = GRID_SHAPE) -> PrimaryMaps:
    gu, gv = _grid(image_size, grid_shape)
    z = np.zeros((len(gv), len(gu)))
    return PrimaryMaps(
        gu,
        gv,
        z + SIGMA_FLOOR_PX,
        z + SIGMA_FLOOR_PX,
        z + SIGMA_FLOOR_PX,
        z + SIGMA_FLOOR_PX,
        np.zeros(z.shape, dtype=bool),
    )


def _grid(image_size: tuple[int, int], grid_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    W, H = image_size
    return np.linspace(0.0, W - 1.0, grid_shape[0]), np.linspace(0.0, H - 1.0, grid_shape[1])


def nominal_calibration(
    image_size: tuple[int, int],
    position: Sequence[float],
    yaw: float,
    focal_px: float,
    *,
    fov: float | None = None,
    scenario: str = "",
    camera: str = "",
) -> OverheadCalibration:
    """The camera as a real engineer knows it before calibrating: hanging vertically at its nominal
    ``position`` with its nominal ``yaw``, an equidistant lens r = f theta with the datasheet focal
    length ``focal_px`` (focal length / pixel pitch) and the principal point at the CCD centre."""
    W, H = image_size
    half = np.pi / 2 * 0.98 if fov is None else fov / 2
    geo = _Geometry(
        np.array([(W - 1) / 2.0, (H - 1) / 2.0]),
        np.array([1.0 / focal_px]),
        np.asarray(position[:2], dtype=float),
        float(yaw),
        float(position[2]),
    )
    return geo.calibration(
        scenario,
        camera,
        image_size,
        focal_px * half,
        _empty_maps(image_size),
        {"kind": "nominal (uncalibrated): equidistant lens, datasheet focal length"},
    )


# ------------------------------------------------------------------------------------------ fitting
@dataclass(frozen=True)
class LensFit:
    """The result of :func:`fit_lens`: the model, which points are inliers, residuals (raw px, model
    minus detection), held-out residuals, and the disc-centroid offsets subtracted from the detections."""

    geometry: _Geometry
    inliers: np.ndarray
    residuals: np.ndarray
    heldout: np.ndarray | None = None
    offset: np.ndarray | None = None

    @property
    def rms_px(self) -> float:
        """Fit RMS (raw px, 2-D) over the inliers."""
        return _rms(self.residuals[self.inliers])

    @property
    def heldout_rms_px(self) -> float:
        """Held-out RMS (raw px, 2-D) over the inliers (k-fold cross-validation), NaN if not computed."""
        return float("nan") if self.heldout is None else _rms(self.heldout[self.inliers])


def _rms(e: np.ndarray) -> float:
    e = np.asarray(e, dtype=float).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) if len(e) else float("nan")


def _least_squares(
    geo: _Geometry,
    uv: np.ndarray,
    world: np.ndarray,
    weights: np.ndarray | None = None,
    free: int | None = None,
    fit_tilt: bool = True,
) -> _Geometry:
    """Weighted least squares on the raw-pixel reprojection error (Levenberg-Marquardt, MINPACK:
    its QR has no threaded BLAS behind it, which on a busy 2-core machine made the SVD of 'trf'
    hundreds of times slower). Only the first ``free`` polynomial coefficients vary (default all), and the
    tilt only with ``fit_tilt`` (else it is held)."""
    z = geo.z
    n_free = len(geo.coeffs) if free is None else min(free, len(geo.coeffs))
    tail = geo.coeffs[n_free:]
    held = None if fit_tilt else geo.tilt
    sw = np.ones(len(uv)) if weights is None else np.sqrt(np.asarray(weights, dtype=float))

    def fun(p: np.ndarray) -> np.ndarray:
        res = _Geometry.from_vector(p, z, tail, held).project(world) - uv
        return (np.nan_to_num(res, nan=50.0) * sw[:, None]).ravel()

    sol = least_squares(
        fun,
        geo.vector(n_free, tilt=fit_tilt),
        x_scale="jac",
        method="lm",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-10,
        max_nfev=400 * (n_free + 8),
    )
    return _Geometry.from_vector(sol.x, z, tail, held)


def _soft_l1(
    geo: _Geometry,
    uv: np.ndarray,
    world: np.ndarray,
    f_scale: float = SOFT_L1_PX,
    rounds: int = 3,
    free: int | None = None,
    fit_tilt: bool = True,
) -> _Geometry:
    """The soft-L1 loss rho(z) = 2 (sqrt(1 + z) - 1), z = (|e| / f_scale)^2, by iteratively
    reweighted least squares (weights rho'(z) = 1 / sqrt(1 + z) per point)."""
    geo = _least_squares(geo, uv, world, free=free, fit_tilt=fit_tilt)
    for _ in range(rounds):
        res = np.nan_to_num(geo.project(world) - uv, nan=50.0)
        w = 1.0 / np.sqrt(1.0 + np.sum(res * res, axis=1) / f_scale**2)
        geo = _least_squares(geo, uv, world, w, free, fit_tilt)
    return geo


def _local_sigma(r: np.ndarray, norms: np.ndarray, window: int = 61) -> np.ndarray:
    """Robust per-point sigma (one axis) from the residual norms of the ``window`` points nearest in
    radius (running median; the median of a 2-D Rayleigh norm is 1.1774 sigma)."""
    order = np.argsort(r)
    out = np.empty(len(r))
    out[order] = median_filter(norms[order], size=min(window, len(r)) | 1, mode="nearest")
    return out / 1.1774


def disc_axes(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (n, 3) spanning the plane of discs with unit ``normals`` (n, 3), right-handed about
    the normal: world x and y for a disc facing up, the horizontal right axis and the vertical for a disc
    on a wall."""
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    flat = np.abs(n[:, 2]) > 0.999
    e1 = np.where(flat[:, None], [1.0, 0.0, 0.0], np.cross([0.0, 0.0, 1.0], n))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def disc_centroid_offset(
    geo: _Geometry | OverheadCalibration,
    world: np.ndarray,
    diameters: np.ndarray,
    normals: np.ndarray | None = None,
    segments: int = 64,
) -> np.ndarray:
    """Image area centroid minus image of the centre (n, 2), raw px, of discs (centres ``world`` (n, 3),
    ``diameters`` (n,) m, unit ``normals`` (n, 3), default up: horizontal discs) through the model: the lens
    and the oblique view magnify a disc's near side more than its far side, so its image centroid sits
    closer to the image centre than the image of its centre (Heikkilä 2000; here up to ~0.05 px at 70 deg)."""
    g = geo if isinstance(geo, _Geometry) else _Geometry.from_calibration(geo)
    world = np.asarray(world, dtype=float)
    normals = np.tile([0.0, 0.0, 1.0], (len(world), 1)) if normals is None else np.asarray(normals, dtype=float)
    e1, e2 = disc_axes(normals)
    ang = np.arange(segments) * 2 * np.pi / segments
    ring = np.cos(ang)[None, :, None] * e1[:, None] + np.sin(ang)[None, :, None] * e2[:, None]  # (n, segments, 3)
    outline = world[:, None, :] + ring * (np.asarray(diameters, dtype=float)[:, None, None] / 2)
    q = g.project(outline.reshape(-1, 3)).reshape(len(world), segments, 2)
    x, y = q[..., 0], q[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * y1 - x1 * y
    area = cross.sum(axis=1) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.column_stack([((x + x1) * cross).sum(axis=1), ((y + y1) * cross).sum(axis=1)]) / (
            6 * area[:, None]
        )
    return np.nan_to_num(centroid - g.project(world))


def _robust_fit(
    geo: _Geometry,
    uv: np.ndarray,
    world: np.ndarray,
    outlier_sigma: float,
    free: int | None = None,
    fit_tilt: bool = True,
) -> tuple[_Geometry, np.ndarray]:
    geo = _soft_l1(geo, uv, world, free=free, fit_tilt=fit_tilt)
    inliers = np.ones(len(uv), dtype=bool)
    for _ in range(2):
        res = geo.project(world) - uv
        norms = np.nan_to_num(np.hypot(res[:, 0], res[:, 1]), nan=1e9)
        r = np.hypot(*(uv - geo.center).T)
        sigma = _local_sigma(r, norms)
        inliers = norms < np.maximum(outlier_sigma * sigma, MIN_OUTLIER_PX)
        geo = _least_squares(geo, uv[inliers], world[inliers], free=free, fit_tilt=fit_tilt)
    return geo, inliers


def fit_lens(
    uv: np.ndarray,
    world: np.ndarray,
    initial: _Geometry | OverheadCalibration,
    *,
    n_terms: int = DEFAULT_TERMS,
    folds: int = 0,
    seed: int = 0,
    outlier_sigma: float = OUTLIER_SIGMA,
    diameters: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    free_terms: int | None = None,
    fit_tilt: bool = True,
) -> LensFit:
    """Fit the camera model (centre, ``n_terms`` coefficients of theta(r), x, y, yaw and, with ``fit_tilt``, the
    tilt; z fixed) to matched detections ``uv`` (n, 2) and world points (n, 3); robust (soft-L1 pass,
    rejection beyond ``outlier_sigma`` local sigmas, quadratic refit, twice). With the discs'
    ``diameters`` (n,) (and ``normals`` (n, 3), default up), the detections are then corrected by
    :func:`disc_centroid_offset` through the fitted model and the fit is repeated (once is enough: the
    offsets change by < 1e-4 px). With ``folds`` >= 2, also the held-out residuals of a ``folds``-fold
    cross-validation on the inliers. ``free_terms`` < ``n_terms`` holds the higher coefficients at their
    initial values."""
    uv = np.asarray(uv, dtype=float)
    world = np.asarray(world, dtype=float)
    if len(uv) != len(world) or uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"fit_lens: uv {uv.shape} and world {world.shape} must be (n, 2) and (n, 3)")
    geo = initial if isinstance(initial, _Geometry) else _Geometry.from_calibration(initial)
    geo = geo.with_terms(n_terms)
    n_par = n_terms + (7 if fit_tilt else 5)
    if len(uv) < 3 * n_par:
        raise ValueError(f"fit_lens: {len(uv)} matched points are too few for {n_par} parameters")
    geo, inliers = _robust_fit(geo, uv, world, outlier_sigma, free_terms, fit_tilt)
    offset = np.zeros_like(uv)
    if diameters is not None:
        offset = disc_centroid_offset(geo, world, diameters, normals)
        uv = uv - offset
        geo, inliers = _robust_fit(geo, uv, world, outlier_sigma, free_terms, fit_tilt)
    res = geo.project(world) - uv
    heldout = None
    if folds >= 2:
        heldout = np.full(res.shape, np.nan)
        idx = np.flatnonzero(inliers)
        perm = np.random.default_rng(seed).permutation(idx)
        for k in range(folds):
            test = perm[k::folds]
            train = np.setdiff1d(idx, test)
            g = _least_squares(geo, uv[train], world[train], free=free_terms, fit_tilt=fit_tilt)
            heldout[test] = g.project(world[test]) - uv[test]
    return LensFit(geo, inliers, res, heldout, offset)


# ------------------------------------------------------------------------------------------ fit uncertainty
def _lens_jacobian(geo: _Geometry, world: np.ndarray, free: Sequence[int]) -> np.ndarray:
    """d(raw pixels) / d(parameters ``free`` of :meth:`_Geometry.vector`) at ``world`` points, (2n, len(free)),
    by central differences."""
    p0 = geo.vector()
    cols = []
    for k in free:
        h = 1e-6 * max(abs(p0[k]), 1e-2)
        plus, minus = p0.copy(), p0.copy()
        plus[k] += h
        minus[k] -= h
        d = _Geometry.from_vector(plus, geo.z).project(world) - _Geometry.from_vector(minus, geo.z).project(world)
        cols.append(d.ravel() / (2.0 * h))
    return np.column_stack(cols)


def parameter_covariance(
    geo: _Geometry, uv: np.ndarray, world: np.ndarray, free: Sequence[int] | None = None
) -> np.ndarray:
    """Covariance (p, p) of the fitted parameters (:meth:`_Geometry.vector`, ``p = 5 + terms``) from the
    matched inliers ``uv`` / ``world`` of the least-squares fit: the heteroscedasticity-consistent sandwich
    ``(J^T J)^-1 J^T diag(e^2) J (J^T J)^-1 n / (n - p)`` (HC1) of the raw-pixel reprojection residuals ``e``
    over the ``free`` parameters (default all); rows and columns of the parameters held fixed are zero."""
    p = len(geo.vector())
    free = list(range(p)) if free is None else list(free)
    J = _lens_jacobian(geo, world, free)
    e = (geo.project(world) - np.asarray(uv, dtype=float)).ravel()
    ok = np.isfinite(e) & np.all(np.isfinite(J), axis=1)
    J, e = J[ok], e[ok]
    A = np.linalg.inv(J.T @ J)
    meat = (J * (e * e)[:, None]).T @ J
    n = len(e)
    cov_free = A @ meat @ A * n / max(n - len(free), 1)
    out = np.zeros((p, p))
    out[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    return out


def extrinsic_refit_covariance(
    geo: _Geometry, uv: np.ndarray, world: np.ndarray, intrinsic_cov: np.ndarray
) -> np.ndarray:
    """Covariance (p, p) of a camera calibrated on a stand, then mounted and its x, y, yaw refitted
    (:func:`fit_extrinsics`) to ``uv`` / ``world``: the lens block of ``intrinsic_cov`` (the stand fit's
    :func:`parameter_covariance`), the refit's own noise, and the correlation the refit takes from the lens
    error (``dq = A dl`` with ``A = -(J_q^T J_q)^-1 J_q^T J_l``, ``q`` = x, y, yaw, ``l`` the lens)."""
    p = len(geo.vector())
    ext, lens = [p - 5, p - 4, p - 3], list(range(p - 5))
    J_q = _lens_jacobian(geo, world, ext)
    J_l = _lens_jacobian(geo, world, lens)
    ok = np.all(np.isfinite(J_q), axis=1) & np.all(np.isfinite(J_l), axis=1)
    A = -np.linalg.solve(J_q[ok].T @ J_q[ok], J_q[ok].T @ J_l[ok])
    S_l = np.asarray(intrinsic_cov, dtype=float)[np.ix_(lens, lens)]
    S_q = parameter_covariance(geo, uv, world, ext)[np.ix_(ext, ext)]
    out = np.zeros((p, p))
    out[np.ix_(lens, lens)] = S_l
    out[np.ix_(ext, lens)] = A @ S_l
    out[np.ix_(lens, ext)] = S_l @ A.T
    out[np.ix_(ext, ext)] = A @ S_l @ A.T + S_q
    return 0.5 * (out + out.T)


def systematic_modes(
    geo: _Geometry, world: np.ndarray, free: Sequence[int], *, tilt_step: float = 1e-3, height_step: float = 1e-3
) -> dict[str, list[float]]:
    """How the calibration's ``free`` parameters absorb what its model cannot represent, per unit of it: a
    tilt of the optical axis about world x and about world y (rad) and a camera height off the assumed one
    (m). For each, the pattern ``world`` points are projected by the fitted model ``geo`` so perturbed (the
    stand-in for the true camera) and the free parameters are refitted to them, linearised: the change of
    :meth:`_Geometry.vector` per unit. ``uncertainty.overhead_errors`` uses these to predict the error a tilt
    or a height error leaves after the calibration workflow's fit."""
    J = _lens_jacobian(geo, world, free)
    base = geo.project(world)
    pos = (float(geo.xy[0]), float(geo.xy[1]), float(geo.z))
    out: dict[str, list[float]] = {}
    for name, step in (("tilt_x", tilt_step), ("tilt_y", tilt_step), ("height", height_step)):
        if name == "height":
            moved = dataclasses.replace(geo, z=geo.z + step).project(world)
        else:
            tilt = (step, 0.0) if name == "tilt_x" else (0.0, step)
            moved = geo.project(untilt(world, pos, tilt))
        d = (moved - base).ravel()
        ok = np.isfinite(d) & np.all(np.isfinite(J), axis=1)
        delta = np.zeros(len(geo.vector()))
        delta[list(free)] = np.linalg.lstsq(J[ok], d[ok], rcond=None)[0] / step
        out[name] = [float(v) for v in delta]
    return out


def fit_extrinsics(
    uv: np.ndarray, world: np.ndarray, calib: OverheadCalibration
) -> tuple[OverheadCalibration, np.ndarray]:
    """The camera's x, y and yaw refitted to matched detections ``uv`` / pattern points ``world`` with the
    lens (centre, theta(r)) and the height of ``calib`` held: the second step of a camera calibrated on a stand
    and then mounted (robust like :func:`fit_lens`). Returns the calibration with the new pose and the inlier
    mask."""
    geo = _Geometry.from_calibration(calib)
    uv = np.asarray(uv, dtype=float)
    world = np.asarray(world, dtype=float)
    inl = np.ones(len(uv), dtype=bool)
    for _ in range(3):

        def fun(q: np.ndarray, keep: np.ndarray = inl, base: _Geometry = geo) -> np.ndarray:
            g = dataclasses.replace(base, xy=q[:2], yaw=float(q[2]))
            return np.nan_to_num(g.project(world[keep]) - uv[keep], nan=50.0).ravel()

        sol = least_squares(fun, np.r_[geo.xy, geo.yaw], method="lm", xtol=1e-12, ftol=1e-12)
        geo = dataclasses.replace(geo, xy=sol.x[:2], yaw=float(sol.x[2]))
        res = np.hypot(*(geo.project(world) - uv).T)
        sigma = _local_sigma(np.hypot(*(uv - geo.center).T), np.nan_to_num(res, nan=1e9))
        inl = np.nan_to_num(res, nan=1e9) < np.maximum(OUTLIER_SIGMA * sigma, MIN_OUTLIER_PX)
    out = dataclasses.replace(calib, position=(float(geo.xy[0]), float(geo.xy[1]), float(geo.z)), yaw=float(geo.yaw))
    return out, inl


# ------------------------------------------------------------------------------------------ matching
def _mutual_nearest(det: np.ndarray, pred: np.ndarray, gate: np.ndarray) -> np.ndarray:
    """Pairs (m, 2) [detection, prediction] that are each other's nearest within ``gate`` (per prediction)."""
    ok = np.all(np.isfinite(pred), axis=1)
    if len(det) == 0 or not ok.any():
        return np.zeros((0, 2), dtype=int)
    pidx = np.flatnonzero(ok)
    dist, nearest = cKDTree(pred[pidx]).query(det)
    _, back = cKDTree(det).query(pred[pidx][nearest])
    good = (back == np.arange(len(det))) & (dist < gate[pidx][nearest])
    return np.column_stack([np.flatnonzero(good), pidx[nearest[good]]])


def check_pairing(detected: int, matched: int, what: str) -> None:
    """Raise :class:`CalibrationError` when fewer than :data:`MIN_MATCHED_FRACTION` of the ``detected`` dots of
    ``what`` (a camera, an image) were paired with the pattern: the calibration would be fitted to a wrong
    pairing."""
    if detected == 0 or matched < MIN_MATCHED_FRACTION * detected:
        raise CalibrationError(
            f"{what}: only {matched} of {detected} detected calibration dots were paired with "
            f"the pattern (need {MIN_MATCHED_FRACTION:.0%}): the camera is farther from its "
            "nominal design than the pairing can follow, or the pattern is not in view"
        )


def _spacing(pred: np.ndarray) -> np.ndarray:
    """Distance from each predicted dot to its nearest predicted neighbour (NaN where not predicted)."""
    ok = np.all(np.isfinite(pred), axis=1)
    out = np.full(len(pred), np.nan)
    if ok.sum() >= 2:
        d, _ = cKDTree(pred[ok]).query(pred[ok], k=2)
        out[ok] = d[:, 1]
    return out


def _align_translation(
    geo: _Geometry,
    uv: np.ndarray,
    world: np.ndarray,
    radius: float,
    max_shift: float = ALIGN_MAX_PX,
    bin_px: float = 0.5,
) -> _Geometry:
    """Shift the image centre by the common offset between the predicted dots near the centre and the
    detections, and scale the focal length: for each relative focal length of :data:`ALIGN_SCALES` (the
    predictions' radii scaled), every (detection - prediction) offset up to ``max_shift`` px votes in a 2-D
    histogram of ``bin_px`` bins, and of its (lightly smoothed) :data:`ALIGN_CANDIDATES` highest local peaks the
    (shift, scale) that brings the most predicted dots within a fifth of their spacing of a detection wins, the
    shift refined by the median of the offsets within one bin of it. This absorbs an unknown principal-point
    offset or a small mount tilt (a few pixels, more than half the dot spacing near the centre) and a focal
    length within its tolerance before any dot is paired. A shift by about one ring of the pattern can get
    nearly as many votes as the true one (the highest peak was such a shift, 11.8 / -8.7 px for 8.7 / 5.2, for a
    vertical camera on a stand with 9 px of principal-point offset), but it lines up far fewer dots."""
    pred0 = geo.project(world)
    ok = np.all(np.isfinite(pred0), axis=1)
    ok[ok] = np.hypot(*(pred0[ok] - geo.center).T) <= radius
    det = uv[np.hypot(*(uv - geo.center).T) <= radius + max_shift]
    if ok.sum() < 5 or len(det) < 5:
        return geo
    tree = cKDTree(det)
    edges = np.arange(-max_shift, max_shift + bin_px / 2, bin_px)
    centres = edges[:-1] + bin_px / 2
    best: tuple[int, float, np.ndarray, np.ndarray] | None = None
    for scale in ALIGN_SCALES:
        near = geo.center + scale * (pred0[ok] - geo.center)
        offsets = [det[j] - q for q, nb in zip(near, tree.query_ball_point(near, max_shift), strict=True) for j in nb]
        if len(offsets) < 5:
            continue
        off = np.asarray(offsets)
        hist, _, _ = np.histogram2d(off[:, 0], off[:, 1], bins=(edges, edges))
        hist = cv2.GaussianBlur(hist, (0, 0), 0.7)
        peaks = np.flatnonzero((hist == maximum_filter(hist, size=5)) & (hist > 0))
        peaks = peaks[np.argsort(hist.ravel()[peaks])[::-1][:ALIGN_CANDIDATES]]
        tol = 0.2 * _spacing(near)
        for i, j in zip(*np.unravel_index(peaks, hist.shape), strict=True):
            shift = np.array([centres[i], centres[j]])
            count = int(np.count_nonzero(tree.query(near + shift)[0] < tol))
            if best is None or count > best[0]:
                best = (count, scale, shift, off)
    if best is None:
        return geo
    _, scale, peak, off = best
    close = np.hypot(*(off - peak).T) <= 1.5 * bin_px
    shift = np.median(off[close], axis=0) if close.sum() >= 3 else peak
    coeffs = geo.coeffs / scale ** (2 * np.arange(len(geo.coeffs)) + 1)  # theta(r) = theta_0(r / scale)
    return dataclasses.replace(geo, center=geo.center + shift, coeffs=coeffs)


def match_dots(
    uv: np.ndarray,
    world_points: np.ndarray,
    initial: OverheadCalibration,
    *,
    gate: float = 0.4,
    start_radius: float = 35.0,
    growth: float = 1.3,
    n_terms: int = DEFAULT_TERMS,
    refit: bool = True,
) -> np.ndarray:
    """Pairs (m, 2) of indices [detection, world point] of the detections ``uv`` (n, 2) and the
    pattern's world points (k, 3), starting from ``initial`` (the nominal camera, or a calibration).

    First the image centre is shifted by the common offset of the dots near the centre
    (:func:`_align_translation`: a principal-point offset or a small tilt moves the whole image by a
    few pixels). Then, inside a radius around the
    image centre, detections and predicted projections are paired when they are mutual nearest
    neighbours closer than ``gate`` x the predicted spacing of the dots there; the model is refitted
    to the pairs (1 free polynomial term at first, up to ``n_terms`` as the radius grows; the initial
    model's higher terms are kept meanwhile), the radius grows by ``growth``, and so on until every detection
    is inside the radius and the pairs no longer change. ``refit=False`` pairs once with ``initial``
    as it is. The refits only serve the pairing, and hold the tilt (a few rings of dots cannot tell it from the
    image centre; the final fit takes it). The start radius is small (35 px, a few rings of dots) so that
    a focal length and a yaw within the tolerances (a few per cent, a degree or two) move the first dots by
    less than the gate; from 70 px a 4 % focal error beside a 12 px principal-point offset paired half the
    dots wrongly.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    world = np.asarray(world_points, dtype=float).reshape(-1, 3)
    geo = _Geometry.from_calibration(initial)
    pairs = np.zeros((0, 2), dtype=int)
    if len(uv) == 0 or len(world) == 0:
        return pairs
    if not refit:
        pred = geo.project(world)
        return _mutual_nearest(uv, pred, gate * _spacing(pred))
    geo = _align_translation(geo, uv, world, start_radius)
    first_terms = len(geo.coeffs)
    radius = start_radius
    step = 0
    while True:
        pred = geo.project(world)
        r_det = np.hypot(*(uv - geo.center).T)
        inside = np.flatnonzero(r_det <= radius)
        with np.errstate(invalid="ignore"):
            near = np.hypot(*(pred - geo.center).T) <= radius * 1.15
        pred_in = np.where(near[:, None], pred, np.nan)
        found = _mutual_nearest(uv[inside], pred_in, gate * _spacing(pred))
        found[:, 0] = inside[found[:, 0]]
        done = radius >= r_det.max() and len(found) == len(pairs) and np.array_equal(found, pairs)
        pairs = found
        if done or step > 40:
            return pairs
        # the polynomial gets free terms as the radius grows (a small radius cannot constrain the high
        # ones); the initial model's higher terms are kept meanwhile
        free = min(n_terms, 1 + step // 2)
        terms = max(first_terms, free)
        if len(pairs) >= 3 * (free + 5):
            geo = fit_lens(
                uv[pairs[:, 0]], world[pairs[:, 1]], geo, n_terms=terms, free_terms=free, fit_tilt=False
            ).geometry
        radius = min(radius * growth, r_det.max()) if radius < r_det.max() else radius
        step += 1


# ------------------------------------------------------------------------------------------ maps
def residuals_corrected(calib: OverheadCalibration, uv: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Corrected detections minus the corrected projections of the true world points (n, 2), in
    corrected pixels (``calib.correct(uv)`` vs the ideal pinhole image of ``world``)."""
    geo = _Geometry.from_calibration(calib)
    return calib.correct(uv) - geo.corrected_truth(world)


def _design(rho: np.ndarray) -> np.ndarray:
    return np.stack([rho ** (2 * k) for k in MAP_POWERS], axis=-1)


def fit_radial_variances(r: np.ndarray, qr2: np.ndarray, qt2: np.ndarray) -> np.ndarray:
    """Coefficients [c0, c_r..., c_t...] of p_r(rho) = c0 + sum c_rk rho^2k, p_t likewise (shared c0),
    least squares on the squared raw-equivalent residuals, reweighted by 1 / p^2 (var(q^2) ~ p^2)."""
    rho = r / RADIUS_NORM
    D = _design(rho)
    n, m = D.shape
    A = np.zeros((2 * n, 1 + 2 * m))
    A[:, 0] = 1.0
    A[:n, 1 : 1 + m] = D
    A[n:, 1 + m :] = D
    b = np.concatenate([qr2, qt2])
    w = np.ones(2 * n)
    coef = np.zeros(1 + 2 * m)
    for _ in range(4):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(A * sw[:, None], b * sw, rcond=None)[0]
        model = np.maximum(A @ coef, max(float(np.mean(b)) * 0.05, 1e-12))
        w = 1.0 / model**2
    return coef


def sigma_maps(
    calib: OverheadCalibration,
    uv: np.ndarray,
    errors: np.ndarray,
    r_data: float,
    *,
    grid_shape: tuple[int, int] = GRID_SHAPE,
    floor: float = SIGMA_FLOOR_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """Smooth sigma_u, sigma_v maps (corrected px) on a ``grid_shape`` (columns, rows) grid over the
    CCD from corrected-pixel ``errors`` (n, 2) (or (n, k, 2): k samples per point, e.g. azimuths) at
    raw pixels ``uv`` (n, 2); see the module docstring, step 4. Returns (grid_u, grid_v, sigma_u,
    sigma_v, info) with the maps of shape (rows, columns)."""
    geo = _Geometry.from_calibration(calib)
    uv = np.asarray(uv, dtype=float)
    e = np.asarray(errors, dtype=float)
    if e.ndim == 2:
        e = e[:, None, :]
    d = uv - geo.center
    r = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        n_r = np.where(r[:, None] > 1e-9, d / np.maximum(r, 1e-12)[:, None], [1.0, 0.0])
    e_r = e[..., 0] * n_r[:, None, 0] + e[..., 1] * n_r[:, None, 1]
    e_t = -e[..., 0] * n_r[:, None, 1] + e[..., 1] * n_r[:, None, 0]
    g_r, g_t = geo.gains(r)
    qr2 = np.mean((e_r / g_r[:, None]) ** 2, axis=1)
    qt2 = np.mean((e_t / g_t[:, None]) ** 2, axis=1)
    coef = fit_radial_variances(r, qr2, qt2)
    m = len(MAP_POWERS)
    gu, gv = _grid(calib.image_size, grid_shape)
    U, V = np.meshgrid(gu, gv)
    du, dv = U - geo.center[0], V - geo.center[1]
    rn = np.hypot(du, dv)
    rc = np.minimum(rn, r_data)
    D = _design(rc / RADIUS_NORM)
    p_r = np.maximum(coef[0] + D @ coef[1 : 1 + m], 0.0)
    p_t = np.maximum(coef[0] + D @ coef[1 + m :], 0.0)
    G_r, G_t = geo.gains(rc)
    var_r, var_t = G_r**2 * p_r, G_t**2 * p_t
    with np.errstate(invalid="ignore", divide="ignore"):
        c2 = np.where(rn > 1e-9, (du / np.maximum(rn, 1e-12)) ** 2, 0.5)
    sigma_u = np.sqrt(np.maximum(var_r * c2 + var_t * (1 - c2), floor**2))
    sigma_v = np.sqrt(np.maximum(var_r * (1 - c2) + var_t * c2, floor**2))
    info = {
        "basis": f"raw-equivalent radial/tangential mean squares: c0 + sum_k c_k rho^(2k), k in "
        f"{list(MAP_POWERS)}, rho = r / {RADIUS_NORM:g} px, shared c0",
        "coefficients_px2": [float(c) for c in coef],
        "floor_px": floor,
        "r_data_px": float(r_data),
        "samples": int(e.shape[0] * e.shape[1]),
    }
    return gu, gv, sigma_u, sigma_v, info


def _valid(calib: OverheadCalibration, grid_u: np.ndarray, grid_v: np.ndarray, r_data: float) -> np.ndarray:
    U, V = np.meshgrid(grid_u, grid_v)
    return np.hypot(U - calib.center[0], V - calib.center[1]) <= r_data


# ------------------------------------------------------------------------------------------ calibration
def _version() -> str:
    try:
        return importlib.metadata.version("vispos")
    except importlib.metadata.PackageNotFoundError:
        pass
    try:
        with open(Path(__file__).resolve().parents[2] / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "unknown"


def fit_calibration(
    uv: np.ndarray,
    world: np.ndarray,
    image_size: tuple[int, int],
    nominal_position: Sequence[float],
    nominal_yaw: float,
    *,
    nominal_focal_px: float | None = None,
    initial: OverheadCalibration | None = None,
    n_terms: int = DEFAULT_TERMS,
    dot_diameters: np.ndarray | None = None,
    dot_normals: np.ndarray | None = None,
    scenario: str = "",
    camera: str = "",
    folds: int = 5,
    seed: int = 0,
    degree_study: Sequence[int] = (),
    grid_shape: tuple[int, int] = GRID_SHAPE,
    meta: dict | None = None,
    return_fit: bool = False,
    fit_tilt: bool = True,
) -> OverheadCalibration | tuple[OverheadCalibration, LensFit]:
    """Calibrate from matched detections ``uv`` (n, 2) and pattern world points ``world`` (n, 3).

    Starts from ``initial`` or from the nominal camera (``nominal_position``, ``nominal_yaw``,
    ``nominal_focal_px``); the height stays ``nominal_position[2]``. ``fit_tilt``: the camera's tilt is a
    parameter of the fit (a camera calibrated as mounted); without it the camera is taken as vertical (on a
    stand). ``dot_diameters`` (n,) (m) turns
    on the disc-centroid correction (:func:`disc_centroid_offset`; ``dot_normals`` (n, 3) for discs that do not
    face up). Returns the calibration with the
    C_fisheye maps, the C_mount maps at the floor value (see :func:`add_mount_maps`) and ``meta``:
    lens model, number of points and outliers, fit RMS (raw and corrected px), held-out RMS
    (``folds``-fold cross-validation), the data radius and angle, and for every term count in
    ``degree_study`` its fit and held-out RMS. ``return_fit``: also return the :class:`LensFit`
    (inliers, residuals, disc-centroid offsets).
    """
    uv = np.asarray(uv, dtype=float)
    world = np.asarray(world, dtype=float)
    if initial is None:
        if nominal_focal_px is None:
            raise ValueError("fit_calibration needs nominal_focal_px or an initial calibration")
        initial = nominal_calibration(image_size, nominal_position, nominal_yaw, nominal_focal_px)
    geo0 = dataclasses.replace(_Geometry.from_calibration(initial), z=float(nominal_position[2]))
    fit = fit_lens(
        uv,
        world,
        geo0,
        n_terms=n_terms,
        folds=folds,
        seed=seed,
        diameters=dot_diameters,
        normals=dot_normals,
        fit_tilt=fit_tilt,
    )
    geo, inl = fit.geometry, fit.inliers
    assert fit.offset is not None  # fit_lens always records it (zeros without dot diameters)
    uv_c = uv - fit.offset  # detections corrected for the disc-centroid offset
    r_data = float(np.hypot(*(uv_c[inl] - geo.center).T).max())
    if np.any(geo.dtheta(np.linspace(0.0, r_data, 256)) <= 0):
        raise ValueError("fit_calibration: the fitted theta(r) is not increasing over the data radius")
    base = geo.calibration(scenario, camera, image_size, r_data, _empty_maps(image_size, grid_shape), {})
    res_c = residuals_corrected(base, uv_c, world)
    gu, gv, su, sv, info = sigma_maps(base, uv_c[inl], res_c[inl], r_data, grid_shape=grid_shape)
    valid = _valid(base, gu, gv, r_data)
    floor = np.full(su.shape, SIGMA_FLOOR_PX)
    maps = PrimaryMaps(gu, gv, su, sv, floor, floor.copy(), valid)
    heldout_c = None
    if fit.heldout is not None:
        # held-out prediction (raw px) of each point, corrected, against its corrected detection
        heldout_c = base.correct(uv_c + fit.heldout) - base.correct(uv_c)
    study = []
    for n in degree_study:
        f = fit_lens(uv_c[inl], world[inl], geo, n_terms=int(n), folds=max(folds, 2), seed=seed, fit_tilt=fit_tilt)
        study.append({"terms": int(n), "fit_rms_px": round(f.rms_px, 5), "heldout_rms_px": round(f.heldout_rms_px, 5)})
    m = {
        "scenario": scenario,
        "camera": camera,
        "lens_model": f"odd polynomial theta(r), {n_terms} terms",
        "points": len(uv),
        "inliers": int(inl.sum()),
        "outliers": int((~inl).sum()),
        "fit_rms_px": fit.rms_px,
        "fit_rms_corrected_px": _rms(res_c[inl]),
        "heldout_rms_px": fit.heldout_rms_px,
        "heldout_rms_corrected_px": float("nan") if heldout_c is None else _rms(heldout_c[inl]),
        "folds": int(folds),
        "r_data_px": r_data,
        "theta_data_max_deg": float(np.degrees(geo.theta(np.asarray(r_data)))),
        "height_fixed_m": float(nominal_position[2]),
        "tilt_fitted": bool(fit_tilt),
        "tilt_deg": [float(np.degrees(t)) for t in geo.tilt],
        "disc_centroid_correction_max_px": float(np.abs(fit.offset).max()) if dot_diameters is not None else None,
        "sigma_floor_px": SIGMA_FLOOR_PX,
        "fisheye_map": info,
        "mount_tilt_deg": None,
        "degree_study": study,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "vispos_version": _version(),
        "nominal": {
            "position_m": [float(v) for v in nominal_position],
            "yaw_rad": float(nominal_yaw),
            "focal_px": None if nominal_focal_px is None else float(nominal_focal_px),
        },
    }
    m.update(meta or {})
    pts = world[inl]
    free = range(len(geo.vector()) - (0 if fit_tilt else 2))
    errors = CalibrationErrors(
        "in_place",
        parameter_covariance(geo, uv_c[inl], pts, free),
        {k: tuple(v) for k, v in systematic_modes(geo, pts, free).items()},
    )
    calib = dataclasses.replace(base, maps=maps, meta=m, errors=errors)
    return (calib, fit) if return_fit else calib


def mounted_calibration(
    stand: OverheadCalibration, uv: np.ndarray, world: np.ndarray, position: Sequence[float], yaw: float
) -> OverheadCalibration:
    """A camera calibrated on a stand (``stand``: the lens, fitted with the camera vertical at a known
    distance), then hung at its nominal ``position`` (the height is taken as nominal) with nominal ``yaw``:
    x, y and yaw refitted (:func:`fit_extrinsics`) to the mounted camera's matched detections ``uv`` of the
    pattern points ``world``, with the errors of this workflow (``on_stand``: the lens and refit covariance
    of :func:`extrinsic_refit_covariance`, and the modes a refit of x, y, yaw absorbs)."""
    if len(position) != 3:
        raise ValueError(f"mounted_calibration: position must be (x, y, z), got {position!r}")
    start = dataclasses.replace(
        stand, position=(float(position[0]), float(position[1]), float(position[2])), yaw=float(yaw)
    )
    calib, inl = fit_extrinsics(uv, world, start)
    if stand.errors is None:
        raise ValueError("mounted_calibration: the stand calibration carries no fit covariance")
    geo = _Geometry.from_calibration(calib)
    pts = np.asarray(world, dtype=float)[inl]
    p = len(geo.vector())
    cov = extrinsic_refit_covariance(geo, np.asarray(uv, dtype=float)[inl], pts, stand.errors.parameter_cov)
    modes = systematic_modes(geo, pts, [p - 5, p - 4, p - 3])
    meta = dict(calib.meta)
    meta["workflow"] = {
        "kind": "on_stand",
        "mounted_inliers": int(inl.sum()),
        "mounted_points": len(inl),
        "stand_position_m": list(stand.position),
        "stand_yaw_rad": stand.yaw,
    }
    return dataclasses.replace(
        calib, meta=meta, errors=CalibrationErrors("on_stand", cov, {k: tuple(v) for k, v in modes.items()})
    )


def mount_displacements(
    calib: OverheadCalibration,
    detections: Sequence[np.ndarray],
    world: np.ndarray,
    *,
    dot_diameters: np.ndarray | None = None,
    dot_normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacements of the pattern seen by a tilted camera, one detection set (n_k, 2) per tilt
    azimuth, as the vertical model ``calib`` sees them (NOT refitted).

    Detections are paired with the world points by :func:`match_dots` started from ``calib`` (the
    refits there only find correspondences); each displacement is ``calib.correct(detection)`` minus
    the corrected projection of the true point by ``calib``, in corrected pixels. Returns (index of
    the world points seen in every azimuth (m,), their raw pixels through ``calib`` (m, 2), the
    displacements (m, n_azimuths, 2))."""
    world = np.asarray(world, dtype=float)
    geo = _Geometry.from_calibration(calib)
    truth_c = geo.corrected_truth(world)
    offset = (
        np.zeros((len(world), 2))
        if dot_diameters is None
        else disc_centroid_offset(geo, world, dot_diameters, dot_normals)
    )
    per = []
    for det in detections:
        pairs = match_dots(det, world, calib)
        d = np.full((len(world), 2), np.nan)
        d[pairs[:, 1]] = calib.correct(np.asarray(det)[pairs[:, 0]] - offset[pairs[:, 1]]) - truth_c[pairs[:, 1]]
        per.append(d)
    disp = np.stack(per, axis=1)
    seen = np.flatnonzero(np.all(np.isfinite(disp), axis=(1, 2)))
    uv = geo.project(world[seen])
    ok = np.all(np.isfinite(uv), axis=1)
    return seen[ok], uv[ok], disp[seen[ok]]


def add_mount_maps(
    calib: OverheadCalibration,
    detections: Sequence[np.ndarray],
    world: np.ndarray,
    tilt_deg: float,
    azimuths_deg: Sequence[float],
    *,
    dot_diameters: np.ndarray | None = None,
    dot_normals: np.ndarray | None = None,
    floor: float = SIGMA_FLOOR_PX,
) -> OverheadCalibration:
    """``calib`` with the C_mount maps: the RMS over the tilt azimuths of the displacement of every
    pattern point seen in all of them (:func:`mount_displacements`), smoothed like the C_fisheye maps.

    With N >= 3 equally spaced azimuths the mean square displacement of every point is the same in
    all directions (sum_k cos^2(phi - alpha_k) = N / 2), as for a tilt of unknown direction, so the
    radial/tangential map model is exact; 2 azimuths would leave it direction-dependent."""
    if len(detections) != len(azimuths_deg) or len(detections) < 3:
        raise ValueError("add_mount_maps needs one detection set per azimuth, at least three azimuths")
    seen, uv, disp = mount_displacements(calib, detections, world, dot_diameters=dot_diameters, dot_normals=dot_normals)
    if len(seen) < 30:
        raise ValueError(f"add_mount_maps: only {len(seen)} pattern points were seen in every tilted view")
    r_data = calib.r_max
    shape = (len(calib.maps.grid_u), len(calib.maps.grid_v))
    _, _, su, sv, info = sigma_maps(calib, uv, disp, r_data, grid_shape=shape, floor=floor)
    maps = dataclasses.replace(calib.maps, sigma_u_mount=su, sigma_v_mount=sv)
    rms = np.sqrt(np.mean(np.sum(disp**2, axis=2), axis=1))
    meta = dict(calib.meta)
    meta.update(
        {
            "mount_tilt_deg": float(tilt_deg),
            "mount_azimuths_deg": [float(a) for a in azimuths_deg],
            "mount_points": len(seen),
            "mount_map": info,
            "mount_rms_displacement_px": {"min": float(rms.min()), "max": float(rms.max())},
        }
    )
    return dataclasses.replace(calib, maps=maps, meta=meta)
