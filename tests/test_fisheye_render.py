"""Geometry of the fish-eye renderer (sim.fisheye): a floor calibration pattern seen through every lens.

A minimal PyBullet world holds only a floor pattern: black flat discs (60 mm, every 0.5 m) on the
white background, all in one mesh (sim.patterns). The discs are meshes rather than a dotted texture: TinyRenderer
samples textures nearest-texel without mipmaps, so a texture large enough for 16 m of floor at
sub-millimetre texels would not load; a mesh edge is exact. Under the default scenario's overhead
camera (2.95 m above the floor) the pattern is rendered through each lens model with FisheyeCamera
(supersample 3); the dots are detected (threshold + connected components + grey-weighted centroid)
and matched to the dots' true projections (FisheyeProjection.project of the world dot centres
through the TRUE lens).

A dot's image is a small ellipse distorted by the lens, so its area centroid is not exactly the
projection of its centre; for these dots the difference (computed from the exact projected outline)
is below 0.01 px at every angle, so the detections are compared with the centre projections
directly. What does grow off axis is the sampling error: at 65-70 deg a dot is ~0.3 px thick radially
and ~1.6 px wide, and the centroid of such a sliver sampled on a 1/3 px grid scatters by ~0.1 px
(rms). The scatter has no systematic part: the mean (du, dv), radial and tangential errors stay below
0.03 px in every band, which a wrong ray convention (a pixel-centre slip, a wrong face rotation, a
wrong principal point or focal length) would not pass (a 0.15 px slip of the rays in u fails).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p
import pytest
from scipy.spatial import cKDTree

from sim.fisheye import FisheyeCamera
from sim.frames import overhead_rotation
from sim.groundtruth import to_camera
from sim.patterns import DotPattern, grid_layout
from sim.patterns import dot_outline as disc_outline
from sim.render import Layers
from sim.scenario import load_scenario
from sim.scenario.model import Lens, OverheadCamera

DOT_DIAMETER = 0.06
DOT_PITCH = 0.5
GRID_OFFSET = (0.13, 0.07)  # grid phase against the camera axis (dots land at all sub-pixel phases)
DOT_SEGMENTS = 32
MAX_PATTERN_DEG = 74.0  # dots are laid out to this angle off the (vertical) axis
SUPERSAMPLE = 3
THRESHOLD = 0.03  # on the dot weight 1 - grey (background 1, dot 0)
MATCH_PX = 1.0
STRAY_PX = 3.0  # every blob lies this close to a dot's true projection (measured <= 1.5)
IMAGE_MARGIN_PX = 4
CENTRE_DEG = 30.0
CENTRE_TOL_PX = 0.3
EDGE_TOL_PX = 0.7
EDGE_MEAN_TOL_PX = 0.2
BIAS_TOL_PX = 0.03

# lens models: focal lengths chosen so that ~70 deg stays in the 640 x 480 image (gnomonic: 150 deg fov)
LENSES = {
    "equidistant": Lens("equidistant", 1.25e-3, np.radians(170.0)),
    "equisolid": Lens("equisolid", 1.25e-3, np.radians(170.0)),
    "stereographic": Lens("stereographic", 1.0e-3, np.radians(170.0)),
    "orthographic": Lens("orthographic", 1.5e-3, np.radians(176.0)),
    "gnomonic": Lens("gnomonic", 0.6e-3, np.radians(150.0)),
    "kannala_brandt": Lens("kannala_brandt", 1.25e-3, np.radians(170.0), (-0.035, -0.004, 0.0006, 0.0)),
}
# the angle up to which the edge bound is asserted; the orthographic lens squeezes a floor dot at
# 65-70 deg to < 0.15 px radially (dr/dtheta = f cos theta), below what a 3x supersample resolves
EDGE_DEG = {name: 65.0 if name == "orthographic" else 70.0 for name in LENSES}
# measured (pybullet 3.2.7, supersample 3), |detection - true projection| in px:
#   lens            < 30 deg max/mean    30 deg-edge max/mean   edge (deg)   |mean radial|, |mean tangential|
#   equidistant     0.063 / 0.029        0.428 / 0.080          70           <= 0.003
#   equisolid       0.086 / 0.031        0.432 / 0.091          70           <= 0.005
#   stereographic   0.087 / 0.036        0.354 / 0.072          70           <= 0.008
#   orthographic    0.058 / 0.026        0.523 / 0.082          65           <= 0.011
#   gnomonic        0.139 / 0.056        0.144 / 0.051          70           <= 0.008 (dots 1.6 px everywhere:
#                                                                                  floor parallel to the image)
#   kannala_brandt  0.080 / 0.030        0.430 / 0.095          70           <= 0.008


def base_camera() -> OverheadCamera:
    return load_scenario().camera("cam_west")


def camera_for(name: str) -> OverheadCamera:
    cam = dataclasses.replace(base_camera(), lens=LENSES[name])
    if name == "kannala_brandt":  # exercise an image yaw and an off-centre principal point too
        cam = dataclasses.replace(cam, yaw=0.3, principal_offset_px=(1.5, -1.0))
    return cam


def dot_centres(cam: OverheadCamera) -> np.ndarray:
    """World centres (n, 3) of the pattern dots on the floor (z = 0)."""
    xy = grid_layout((0.0, 0.0), DOT_PITCH, 9.0, GRID_OFFSET)
    keep = np.degrees(np.arctan2(np.hypot(xy[:, 0], xy[:, 1]), cam.position[2])) < MAX_PATTERN_DEG
    xy = xy[keep] + np.asarray(cam.position[:2])
    return np.column_stack([xy, np.zeros(len(xy))])


def dot_outline() -> np.ndarray:
    """Vertices (DOT_SEGMENTS, 2) of a dot polygon around its centre (the mesh's polygon)."""
    return disc_outline(DOT_DIAMETER, DOT_SEGMENTS)


@pytest.fixture(scope="module")
def pattern(tmp_path_factory):
    """(client, dot centres): a minimal world with the floor dot pattern only (sim.patterns meshes,
    no white sheet: the background is the renderer's white)."""
    centres = dot_centres(base_camera())
    client = p.connect(p.DIRECT)
    DotPattern(centres, DOT_DIAMETER, segments=DOT_SEGMENTS).add(client, tmp_path_factory.mktemp("fisheye_pattern"))
    yield client, centres
    p.disconnect(client)


# ------------------------------------------------------------------ detection and matching
@dataclass
class Blobs:
    uv: np.ndarray  # (n, 2) grey-weighted centroids, whole-image pixels
    labels: np.ndarray  # component label image (0 = none), label k + 1 for blob k
    boxes: np.ndarray  # (n, 4) x0, y0, w, h


def lens_mask(fe: FisheyeCamera, shape: tuple[int, int], offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Pixels well inside the lens's image circle (outside it the image is black)."""
    h, w = shape
    j, i = np.meshgrid(np.arange(w) + offset[0], np.arange(h) + offset[1])
    inside = np.isfinite(fe.projection.unproject(np.stack([j, i], axis=-1).astype(float))[..., 0])
    return cv2.erode(inside.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0


def detect(grey: np.ndarray, valid: np.ndarray, offset: tuple[int, int] = (0, 0)) -> Blobs:
    """Dark dots: threshold the weight 1 - grey, connected components (8-neighbours), centroid weighted
    by 1 - grey over each component grown by one pixel (the faint rim below the threshold)."""
    weight = np.where(valid, 1.0 - grey, 0.0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((weight > THRESHOLD).astype(np.uint8), connectivity=8)
    uv = []
    for k in range(1, n):
        x0, y0, bw, bh, _ = stats[k]
        rows = slice(max(y0 - 1, 0), min(y0 + bh + 1, grey.shape[0]))
        cols = slice(max(x0 - 1, 0), min(x0 + bw + 1, grey.shape[1]))
        own = labels[rows, cols]
        grown = cv2.dilate((own == k).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        wk = weight[rows, cols] * (grown & ((own == 0) | (own == k)))
        i, j = np.mgrid[rows, cols]
        uv.append(((wk * j).sum() / wk.sum() + offset[0], (wk * i).sum() / wk.sum() + offset[1]))
    return Blobs(np.array(uv).reshape(-1, 2), labels, stats[1:, :4])


def match(truth_uv: np.ndarray, blobs: Blobs) -> np.ndarray:
    """Index of the blob matched to each true dot (mutual nearest within MATCH_PX), -1 if none."""
    out = np.full(len(truth_uv), -1)
    if len(blobs.uv) == 0:
        return out
    ok = np.all(np.isfinite(truth_uv), axis=1)
    dist, idx = cKDTree(blobs.uv).query(np.where(ok[:, None], truth_uv, 1e9))
    _, back = cKDTree(np.where(ok[:, None], truth_uv, 1e9)).query(blobs.uv[idx])
    good = ok & (dist < MATCH_PX) & (back == np.arange(len(truth_uv)))
    out[good] = idx[good]
    return out


def outline_centroids(fe: FisheyeCamera, centres: np.ndarray, R_wc: np.ndarray) -> np.ndarray:
    """Area centroids (n, 2) of the dots' exact projected outlines (8 points per polygon edge)."""
    ring = dot_outline()
    s = np.linspace(0.0, 1.0, 8, endpoint=False)[None, :, None]
    boundary = (ring[:, None, :] * (1 - s) + np.roll(ring, -1, axis=0)[:, None, :] * s).reshape(-1, 2)
    pts = np.concatenate([centres[:, None, :2] + boundary[None], np.zeros((len(centres), len(boundary), 1))], axis=2)
    q = fe.projection.project(to_camera(pts, R_wc, fe.t_wc))
    x, y = q[..., 0], q[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * y1 - x1 * y
    area = cross.sum(axis=1) / 2
    return np.column_stack([((x + x1) * cross).sum(axis=1) / (6 * area), ((y + y1) * cross).sum(axis=1) / (6 * area)])


@dataclass
class Result:
    """One rendered pattern: the true projections, angles off axis and matched detections."""

    fe: FisheyeCamera
    layers: Layers
    blobs: Blobs
    truth_uv: np.ndarray  # true projections of the dots considered (inside the image)
    theta_deg: np.ndarray
    centres: np.ndarray
    matched: np.ndarray  # blob index per dot, -1 if none

    @property
    def error(self) -> np.ndarray:
        """Detection - truth (n, 2); NaN for unmatched dots."""
        err = np.full(self.truth_uv.shape, np.nan)
        m = self.matched >= 0
        err[m] = self.blobs.uv[self.matched[m]] - self.truth_uv[m]
        return err

    def radial_tangential(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.truth_uv - np.asarray(self.fe.projection.principal_point)
        d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
        e = self.error
        return (e * d).sum(axis=1), e[:, 1] * d[:, 0] - e[:, 0] * d[:, 1]


def dots_in_image(
    fe: FisheyeCamera, centres: np.ndarray, R_wc: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres, true projections and angles off axis of the dots inside the image (with a margin)."""
    cam_pts = to_camera(centres, R_wc, fe.t_wc)
    uv = fe.projection.project(cam_pts)
    theta = np.degrees(np.arctan2(np.hypot(cam_pts[:, 0], cam_pts[:, 1]), cam_pts[:, 2]))
    w, h = fe.spec.resolution
    m = IMAGE_MARGIN_PX
    with np.errstate(invalid="ignore"):
        inside = (
            np.all(np.isfinite(uv), axis=1)
            & (uv[:, 0] > m)
            & (uv[:, 0] < w - 1 - m)
            & (uv[:, 1] > m)
            & (uv[:, 1] < h - 1 - m)
        )
    return centres[inside], uv[inside], theta[inside]


def render_and_match(
    client: int, centres: np.ndarray, cam: OverheadCamera, R_truth: np.ndarray | None = None
) -> Result:
    fe = FisheyeCamera(cam, supersample=SUPERSAMPLE)
    layers = fe.render(client, {})
    R = fe.R_wc if R_truth is None else R_truth
    c, uv, theta = dots_in_image(fe, centres, R)
    blobs = detect(layers.reflectance, lens_mask(fe, layers.reflectance.shape))
    return Result(fe, layers, blobs, uv, theta, c, match(uv, blobs))


@pytest.fixture(scope="module")
def results(pattern):
    """Lens name -> Result, rendered once per module on first use."""
    client, centres = pattern
    cache: dict[str, Result] = {}

    def get(name: str) -> Result:
        if name not in cache:
            cache[name] = render_and_match(client, centres, camera_for(name))
        return cache[name]

    return get


@pytest.fixture(params=list(LENSES))
def lens_result(request, results):
    return request.param, results(request.param)


# ------------------------------------------------------------------ tests
@pytest.mark.slow
def test_pattern_is_rendered_through_the_lens(lens_result, pattern):
    name, r = lens_result
    grey = r.layers.reflectance
    assert grey.shape == (480, 640)
    valid = lens_mask(r.fe, grey.shape)
    assert np.median(grey[valid]) == 1.0  # white background inside the lens circle
    assert grey[0, 0] == 0.0 and not np.isfinite(r.fe.projection.unproject(np.array([0.0, 0.0]))).any()
    # every dot out to the edge angle is found once ...
    considered = r.theta_deg <= EDGE_DEG[name]
    assert considered.sum() > 300
    assert np.all(r.matched[considered] >= 0), f"{name}: {(r.matched[considered] < 0).sum()} dots not matched"
    # ... and nothing but dots is found (beyond the edge angle dots may merge or break up)
    every = r.fe.projection.project(to_camera(pattern[1], r.fe.R_wc, r.fe.t_wc))
    every = every[np.all(np.isfinite(every), axis=1)]
    assert cKDTree(every).query(r.blobs.uv)[0].max() < STRAY_PX


@pytest.mark.slow
def test_dot_centroids_match_true_projection(lens_result):
    name, r = lens_result
    err = np.hypot(*r.error.T)
    centre = r.theta_deg < CENTRE_DEG
    edge = (r.theta_deg >= CENTRE_DEG) & (r.theta_deg <= EDGE_DEG[name])
    assert centre.sum() >= 30 and edge.sum() >= 300
    assert err[centre].max() < CENTRE_TOL_PX, f"{name}: centre errors {np.sort(err[centre])[-5:]}"
    assert err[edge].max() < EDGE_TOL_PX, f"{name}: edge errors {np.sort(err[edge])[-5:]}"
    assert err[edge].mean() < EDGE_MEAN_TOL_PX
    # no systematic error in any band (the scatter is sampling noise): a shifted principal point or
    # half-pixel slip shows in the mean (du, dv), a wrong focal or lens mapping in the mean radial
    # error, a rotated image in the mean tangential error
    radial, tangential = r.radial_tangential()
    for lo, hi in ((0.0, CENTRE_DEG), (CENTRE_DEG, 50.0), (50.0, EDGE_DEG[name])):
        band = (r.theta_deg >= lo) & (r.theta_deg < hi)
        assert band.sum() >= 30
        mean_uv = r.error[band].mean(axis=0)
        assert np.all(np.abs(mean_uv) < BIAS_TOL_PX), f"{name} {lo}-{hi} deg mean (du, dv) {mean_uv}"
        assert abs(radial[band].mean()) < BIAS_TOL_PX, f"{name} {lo}-{hi} deg radial bias {radial[band].mean()}"
        assert abs(tangential[band].mean()) < BIAS_TOL_PX, f"{name} {lo}-{hi} deg tangential bias"


@pytest.mark.slow
def test_lens_distortion_of_dot_images_is_negligible(lens_result):
    """The exact projected outline's centroid is within 0.02 px of the centre's projection for these
    dots (measured <= 0.009 px, orthographic at 65 deg), so comparing detections with centre
    projections is fair; and detections agree with the outline centroids as well as with the centres."""
    name, r = lens_result
    considered = r.theta_deg <= EDGE_DEG[name]
    oc = outline_centroids(r.fe, r.centres[considered], r.fe.R_wc)
    assert np.abs(oc - r.truth_uv[considered]).max() < 0.02
    det = r.blobs.uv[r.matched[considered]]
    assert np.hypot(*(det - oc).T).max() < EDGE_TOL_PX


def owner_map(fe: FisheyeCamera) -> np.ndarray:
    """The cube face (window index) that serves each supersampled fish-eye pixel, -1 outside the lens."""
    plan = fe._full_plan
    owner = np.full(plan.map_y.shape, -1)
    for k, win in enumerate(plan.windows):
        inside = (plan.map_y >= win.row - 1) & (plan.map_y <= win.row + win.K.height) & (plan.map_x >= 0)
        owner[inside] = k
    return owner


def seam_flags(r: Result) -> np.ndarray:
    """True for matched dots whose pixels are served by more than one cube face."""
    owner = owner_map(r.fe)
    ss = r.fe.supersample
    flags = np.zeros(len(r.truth_uv), dtype=bool)
    for d, b in enumerate(r.matched):
        if b < 0:
            continue
        x0, y0, bw, bh = r.blobs.boxes[b]
        mask = r.blobs.labels[y0 : y0 + bh, x0 : x0 + bw] == b + 1
        mask = np.kron(mask, np.ones((ss, ss), dtype=bool))
        faces = np.unique(owner[y0 * ss : (y0 + bh) * ss, x0 * ss : (x0 + bw) * ss][mask])
        flags[d] = len(faces[faces >= 0]) > 1
    return flags


def test_cube_face_seams_do_not_shift_dots(results):
    """Dots that straddle a seam between cube faces (the seams run at 45-55 deg around the down face and
    beyond along the diagonals) have errors no larger than dots away from seams at the same angles off
    axis: each seam dot is compared with the mean error of the seam-free dots in its 5 deg band.
    Pooled over all lenses for enough seam dots."""
    ratios, seam_vec, seam_err, plain_max = [], [], [], 0.0
    for name in LENSES:
        r = results(name)
        flags = seam_flags(r)
        considered = (r.theta_deg <= EDGE_DEG[name]) & (r.matched >= 0)
        err = np.hypot(*r.error.T)
        radial, tangential = r.radial_tangential()
        bins = np.floor(r.theta_deg / 5.0)
        for d in np.nonzero(considered & flags)[0]:
            same = considered & ~flags & (bins == bins[d])
            assert same.sum() >= 10
            ratios.append(err[d] / err[same].mean())
        seam_err.append(err[considered & flags])
        seam_vec.append(np.column_stack([radial, tangential])[considered & flags])
        plain_max = max(plain_max, float(err[considered & ~flags].max()))
    ratios, seam, vec = np.array(ratios), np.concatenate(seam_err), np.concatenate(seam_vec)
    # measured: 129 seam dots (10-26 per lens, 44-70 deg), mean error 0.97 x that of the seam-free dots
    # at the same angle (per lens 0.88-1.14), max 0.19 px (seam-free max 0.52 px), mean signed error
    # (radial, tangential) (-0.006, -0.002) px
    assert len(seam) >= 50
    assert ratios.mean() <= 1.2, ratios.mean()
    assert seam.max() <= plain_max, (seam.max(), plain_max)
    assert np.all(np.abs(vec.mean(axis=0)) < BIAS_TOL_PX), vec.mean(axis=0)


@pytest.mark.slow
def test_mount_tilt_moves_the_image_as_the_tilted_rotation_says(pattern):
    client, centres = pattern
    tilt, azimuth = np.radians(1.0), np.radians(30.0)
    cam = dataclasses.replace(camera_for("equisolid"), tilt=tilt, tilt_azimuth=azimuth)
    R_tilted = overhead_rotation(cam)
    # the optical axis leans by `tilt` towards the floor direction `azimuth`
    axis = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
    assert np.allclose(R_tilted[:, 2], axis, atol=1e-12)
    r = render_and_match(client, centres, cam, R_truth=R_tilted)
    err = np.hypot(*r.error.T)
    centre = r.theta_deg < CENTRE_DEG
    edge = (r.theta_deg >= CENTRE_DEG) & (r.theta_deg <= EDGE_DEG["equisolid"])
    assert np.all(r.matched[centre | edge] >= 0)
    # measured: centre max 0.047 px, edge max 0.38 px
    assert err[centre].max() < CENTRE_TOL_PX
    assert err[edge].max() < EDGE_TOL_PX
    # the untilted rotation misses every dot by >= 2.66 px (measured): the test sees a 1 deg tilt
    _, uv_level, _ = dots_in_image(r.fe, r.centres[centre], overhead_rotation(camera_for("equisolid")))
    det = r.blobs.uv[r.matched[centre]]
    assert np.hypot(*(det - uv_level).T).min() > 1.5


# ------------------------------------------------------------------ regions of interest
# (u0, v0, width, height): near the axis, off axis (30-60 deg), across seams out to the edge, and a
# wide strip and the whole image (both rendered as 2 x 2 aimed tiles)
ROIS = [(290, 210, 60, 60), (380, 150, 96, 80), (130, 280, 120, 90), (0, 0, 640, 240), (0, 0, 640, 480)]


@pytest.mark.slow
@pytest.mark.parametrize("roi", ROIS)
def test_roi_render_equals_crop_of_full_render(pattern, results, roi):
    """A region of interest is rendered through its own aimed pinhole view(s), not through the cube
    faces of the full frame, so it samples the scene on a different grid: the images agree closely
    but not exactly, and each dot's centroid differs by the two renders' independent sampling errors
    (each ~0.03 px rms near the axis, ~0.1 px at 60-70 deg). Measured (equisolid, supersample 3):
        roi                  views  mean |diff|  |roi - full| centroid max / mean   roi vs truth max
        (290, 210, 60, 60)   1      0.0008       0.091 / 0.064  (4 dots, < 30 deg)  0.072
        (380, 150, 96, 80)   2 x 2  0.0012       0.148 / 0.055  (25 dots)           0.112
        (130, 280, 120, 90)  2 x 2  0.0021       0.325 / 0.091  (70 dots)           0.268
        (0, 0, 640, 240)     2 x 2  0.0008       0.505 / 0.091  (400 dots)          0.410
        (0, 0, 640, 480)     2 x 2  0.0008       0.515 / 0.086  (827 dots)          0.385
    So the test asserts the image agreement, that the ROI's dots meet the same accuracy bounds
    against the truth as the full frame's, and that the two renders' centroids agree within the sum
    of those bounds (0.15 px near the axis)."""
    client, _ = pattern
    full = results("equisolid")
    u0, v0, w, h = roi
    layers = full.fe.render(client, {}, roi=roi)
    assert layers.reflectance.shape == (h, w)
    assert layers.seg.shape == (h * SUPERSAMPLE, w * SUPERSAMPLE)
    crop = full.layers.reflectance[v0 : v0 + h, u0 : u0 + w]
    assert np.abs(layers.reflectance - crop).mean() < 0.01
    roi_blobs = detect(layers.reflectance, lens_mask(full.fe, (h, w), (u0, v0)), (u0, v0))
    x, y = full.truth_uv[:, 0], full.truth_uv[:, 1]
    inside = (
        (x > u0 + 3) & (x < u0 + w - 4) & (y > v0 + 3) & (y < v0 + h - 4) & (full.theta_deg <= EDGE_DEG["equisolid"])
    )
    assert inside.sum() >= 4
    m = match(full.truth_uv[inside], roi_blobs)
    assert np.all(m >= 0)
    roi_err = roi_blobs.uv[m] - full.truth_uv[inside]
    full_uv = full.blobs.uv[full.matched[inside]]
    theta = full.theta_deg[inside]
    centre = theta < CENTRE_DEG
    assert np.all(np.hypot(*roi_err[centre].T) < CENTRE_TOL_PX)
    assert np.all(np.hypot(*roi_err[~centre].T) < EDGE_TOL_PX)
    between = np.hypot(*(roi_blobs.uv[m] - full_uv).T)
    assert np.all(between[centre] < 0.15), between[centre]
    assert np.all(between < 2 * EDGE_TOL_PX)
    assert between.mean() < 0.15
    if inside.sum() >= 25:
        assert np.all(np.abs(roi_err.mean(axis=0)) < 0.05)


@pytest.mark.parametrize(
    "roi",
    [
        (600, 400, 64, 100),
        (-1, 0, 10, 10),
        (0, -5, 10, 10),
        (0, 0, 0, 10),
        (10, 10, 5, -1),
        (0, 0, 641, 480),
        (0, 470, 640, 11),
    ],
)
def test_roi_outside_the_image_raises(roi):
    fe = FisheyeCamera(camera_for("equisolid"), supersample=1)
    with pytest.raises(ValueError, match="region of interest"):
        fe.render(-1, {}, roi=roi)
