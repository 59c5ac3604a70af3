"""TinyRenderer calls and the clean image layers every camera of the testbed produces.

A clean render is two float32 layers plus the segmentation (see :class:`sim.sensor.CleanFrame`):
``reflectance`` (the scene under uniform light, 1 = white diffuse surface) and ``emission`` (light
emitted by LEDs that are switched on, in the same units; > 1 saturates). Light and shadow settings
are passed on every call, since PyBullet keeps them across calls that omit them (docs/pybullet-notes.md).
Shadows stay off: they use each view's own projection and would differ between cube faces and ROIs.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim.bullet import pybullet as p
from sim.gl import projection_matrix, view_matrix
from vision.pinhole import PinholeIntrinsics

LIGHT = {
    "lightDirection": [0.35, 0.25, 1.0],
    "lightColor": [1.0, 1.0, 1.0],
    "lightDistance": 10.0,
    "lightAmbientCoeff": 0.55,
    "lightDiffuseCoeff": 0.45,
    "lightSpecularCoeff": 0.0,
    "shadow": 0,
}
NEAR = 0.01
FAR = 40.0
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)


@dataclass(frozen=True)
class RawImage:
    """One TinyRenderer frame: RGB (H, W, 3) uint8 and segmentation (H, W) int32 (-1 = background)."""

    rgb: np.ndarray
    seg: np.ndarray


@dataclass(frozen=True)
class Layers:
    """Clean layers at the output resolution plus the segmentation at the supersampled resolution."""

    reflectance: np.ndarray
    emission: np.ndarray
    seg: np.ndarray
    supersample: int


def render_raw(client: int, K: PinholeIntrinsics, R_wc: np.ndarray, t_wc: np.ndarray) -> RawImage:
    """Render the pinhole view ``K`` of a camera at (``R_wc``, ``t_wc``) with TinyRenderer."""
    _, _, rgba, _, seg = p.getCameraImage(
        K.width,
        K.height,
        view_matrix(R_wc, t_wc),
        projection_matrix(K, NEAR, FAR),
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
        **LIGHT,
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(K.height, K.width, 4)
    return RawImage(rgba[:, :, :3], np.asarray(seg, dtype=np.int32).reshape(K.height, K.width))


def reflectance_of(rgb: np.ndarray, grey: bool) -> np.ndarray:
    """Reflectance (float32, 1 = white) of RGB values on the 0-255 scale (H, W, 3), grey (H, W) or RGB."""
    reflectance = rgb.astype(np.float32) * np.float32(1.0 / 255.0)
    return reflectance @ GREY_WEIGHTS if grey else reflectance


def raw_layers(raw: RawImage, emitters: dict[int, float], grey: bool) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance and emission layers of a raw frame, grey (H, W) or RGB (H, W, 3) (LEDs are white).

    ``emitters`` maps segmentation ids (object + link) of lit LEDs to their radiance.
    """
    reflectance = reflectance_of(raw.rgb, grey)
    emission = np.zeros(raw.seg.shape, dtype=np.float32)
    for seg_id, radiance in emitters.items():
        emission[raw.seg == seg_id] = radiance
    if not grey:
        emission = np.repeat(emission[:, :, None], 3, axis=2)
    return reflectance, emission


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Area-average ``image`` by an integer ``factor`` (the supersampling box filter)."""
    if factor == 1:
        return image
    h, w = image.shape[0] // factor, image.shape[1] // factor
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


def supersampled(K: PinholeIntrinsics, factor: int) -> PinholeIntrinsics:
    """Intrinsics of the same camera sampled ``factor`` times finer (pixel centres stay consistent)."""
    return PinholeIntrinsics(
        K.width * factor,
        K.height * factor,
        K.fx * factor,
        K.fy * factor,
        (K.cx + 0.5) * factor - 0.5,
        (K.cy + 0.5) * factor - 0.5,
    )


def render_pinhole(
    client: int,
    K: PinholeIntrinsics,
    R_wc: np.ndarray,
    t_wc: np.ndarray,
    emitters: dict[int, float],
    *,
    supersample: int = 1,
    grey: bool = False,
) -> Layers:
    """Clean layers of a pinhole view, rendered ``supersample`` times finer and area-averaged."""
    raw = render_raw(client, supersampled(K, supersample), R_wc, t_wc)
    reflectance, emission = raw_layers(raw, emitters, grey)
    return Layers(downsample(reflectance, supersample), downsample(emission, supersample), raw.seg, supersample)
