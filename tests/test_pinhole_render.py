"""TinyRenderer's pixel sampling convention and the pinhole renderer built on it (sim.gl, sim.render).

docs/conventions.md: TinyRenderer samples column j at x_ndc = -1 + 2 j / W and (top-origin) row i at
y_ndc = -1 + 2 (H - 1 - i) / H; sim.gl.projection_matrix builds the frustum that makes pixel (row i,
col j) sample the ray of pixel (u, v) = (j, i) of a PinholeIntrinsics. These tests render flat discs
parallel to the image plane (such a disc projects to an exact circle, or an exact ellipse when
fx != fy, whose area centroid is the projection of the disc centre), supersampled 4x, and compare the
grey-weighted centroid of each dark disc with PinholeIntrinsics.project of its centre. A half-pixel
slip in the convention would show as a 0.5 px error. Tolerances: 0.1 px for the textured discs
(measured <= 0.06 px: nearest-texel sampling aliases the disc edge), 0.05 px for the mesh discs
(measured <= 0.012 px).

Also pinned: a sub-window (PinholeIntrinsics.crop) renders the pixels of the crop of the full
render, and the depth buffer converted by sim.gl.linear_depth gives the metric depth of a plane.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest

from sim.frames import axis_angle, quaternion
from sim.gl import linear_depth, projection_matrix, view_matrix
from sim.meshes import quad_obj_path
from sim.render import FAR, LIGHT, NEAR, render_pinhole, render_raw
from vision.pinhole import PinholeIntrinsics

W, H = 640, 480
F = 520.0
# a generic camera pose: nothing axis-aligned, so the view matrix is exercised too
R_WC = axis_angle(np.array([0.3, -0.5, 0.8]), 2.2)
T_WC = np.array([0.4, -0.3, 1.2])

INTRINSICS = {
    "centre": PinholeIntrinsics(W, H, F, F, (W - 1) / 2.0, (H - 1) / 2.0),
    "tinyrenderer_native": PinholeIntrinsics(W, H, F, F, W / 2.0, H / 2.0 - 1.0),
    "off_centre_fx_ne_fy": PinholeIntrinsics(W, H, F, 1.03 * F, 301.37, 262.81),
}
DISC_PX = 16.0  # disc diameter in the image (for the "centre" intrinsics)
SUPERSAMPLE = 4
CENTROID_TOL_PX = 0.1  # textured discs
MESH_TOL_PX = 0.05  # mesh discs (exact polygon edges)

# the textured disc: centre at texture (column, row) fractions TEX_C, radius TEX_R (of the quad side)
TEX_N = 512
TEX_C = (0.3, 0.7)
TEX_R = 0.12
QUAD_PX = 64.0  # textured quad side in the image


def disc_obj(path: Path, n: int = 256) -> Path:
    """A flat regular n-gon of unit diameter in the local x-y plane (normal +z), double-sided. Its
    centroid is exactly its centre whatever n is."""
    ang = np.arange(n) * 2 * np.pi / n
    lines = ["v 0 0 0"] + [f"v {0.5 * np.cos(a):.9f} {0.5 * np.sin(a):.9f} 0" for a in ang]
    lines += ["vt 0 0", "vn 0 0 1", "vn 0 0 -1"]
    for k in range(n):
        a, b = k + 2, (k + 1) % n + 2
        lines += [f"f 1/1/1 {a}/1/1 {b}/1/1", f"f 1/1/2 {b}/1/2 {a}/1/2"]
    path.write_text("\n".join(lines) + "\n")
    return path


def disc_texture(path: Path) -> Path:
    """White square texture with one dark anti-aliased disc (8x8 supersampled coverage)."""
    ss = 8
    yy, xx = (np.mgrid[0 : TEX_N * ss, 0 : TEX_N * ss] + 0.5) / (TEX_N * ss)
    inside = ((xx - TEX_C[0]) ** 2 + (yy - TEX_C[1]) ** 2 < TEX_R**2).astype(np.float32)
    cover = inside.reshape(TEX_N, ss, TEX_N, ss).mean(axis=(1, 3))
    grey = np.rint((1.0 - cover) * 255).astype(np.uint8)
    cv2.imwrite(str(path), np.repeat(grey[:, :, None], 3, axis=2))
    return path


def camera_point(u: float, v: float, z: float, K: PinholeIntrinsics) -> np.ndarray:
    """Camera-frame point at depth z that K projects to (u, v)."""
    return np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z])


def to_world(X_c: np.ndarray) -> np.ndarray:
    return T_WC + R_WC @ X_c


def to_cam(X_w: np.ndarray) -> np.ndarray:
    return (np.asarray(X_w) - T_WC) @ R_WC


@pytest.fixture(scope="module")
def disc_scene(tmp_path_factory):
    """Black mesh discs and textured-disc quads, all parallel to the image plane, on the white
    background, at seeded jittered positions over the image and depths 1-2.5 m."""
    folder = tmp_path_factory.mktemp("pinhole_discs")
    client = p.connect(p.DIRECT)
    rng = np.random.default_rng(20240611)
    K0 = INTRINSICS["centre"]
    disc_mesh = str(disc_obj(folder / "disc.obj"))
    tex = p.loadTexture(str(disc_texture(folder / "disc.png")), physicsClientId=client)
    # disc plane = image plane: the disc's local z along the optical axis
    R_disc = R_WC
    # quad front (+z local) faces the camera, local y up in the image (texture upright)
    R_quad = np.column_stack([R_WC[:, 0], -R_WC[:, 1], -R_WC[:, 2]])
    mesh_discs, tex_discs = [], []
    for row in range(3):
        for col in range(4):
            u = 80 + 160 * col + rng.uniform(-30, 30)
            v = 80 + 160 * row + rng.uniform(-30, 30)
            z = rng.uniform(1.0, 2.5)
            X = camera_point(u, v, z, K0)
            if (row + col) % 2 == 0:
                size = DISC_PX * z / F
                vis = p.createVisualShape(
                    p.GEOM_MESH,
                    fileName=disc_mesh,
                    meshScale=[size, size, 1.0],
                    rgbaColor=[0, 0, 0, 1],
                    physicsClientId=client,
                )
                p.createMultiBody(
                    baseVisualShapeIndex=vis,
                    basePosition=to_world(X).tolist(),
                    baseOrientation=quaternion(R_disc),
                    physicsClientId=client,
                )
                mesh_discs.append(X)
            else:
                size = QUAD_PX * z / F
                # put the quad so that its disc (not its centre) lands at (u, v)
                offset = R_quad[:, 0] * (TEX_C[0] - 0.5) * size + R_quad[:, 1] * (0.5 - TEX_C[1]) * size
                centre_w = to_world(X) - offset
                vis = p.createVisualShape(
                    p.GEOM_MESH, fileName=str(quad_obj_path()), meshScale=[size, size, 1.0], physicsClientId=client
                )
                body = p.createMultiBody(
                    baseVisualShapeIndex=vis,
                    basePosition=centre_w.tolist(),
                    baseOrientation=quaternion(R_quad),
                    physicsClientId=client,
                )
                p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
                tex_discs.append((X, to_cam(centre_w)))
    yield client, np.array(mesh_discs), tex_discs
    p.disconnect(client)


def weighted_centroid(weight: np.ndarray, u0: int, v0: int) -> tuple[float, float]:
    i, j = np.mgrid[0 : weight.shape[0], 0 : weight.shape[1]]
    total = weight.sum()
    return float((weight * j).sum() / total + u0), float((weight * i).sum() / total + v0)


def window(image: np.ndarray, u: float, v: float, half: int) -> tuple[np.ndarray, int, int]:
    j0, i0 = round(u) - half, round(v) - half
    assert j0 >= 0 and i0 >= 0 and j0 + 2 * half < image.shape[1] and i0 + 2 * half < image.shape[0]
    return image[i0 : i0 + 2 * half + 1, j0 : j0 + 2 * half + 1], j0, i0


@pytest.mark.parametrize("name", list(INTRINSICS))
def test_disc_centroids_match_pinhole_projection(disc_scene, name):
    client, mesh_discs, tex_discs = disc_scene
    K = INTRINSICS[name]
    grey = render_pinhole(client, K, R_WC, T_WC, {}, supersample=SUPERSAMPLE, grey=True).reflectance
    errors = []
    # mesh discs: black (0) on the white (1) background, weight = 1 - grey
    for X in mesh_discs:
        u, v = K.project(X)
        patch, j0, i0 = window(grey, u, v, 12)
        assert patch.min() == 0.0 and patch[0, 0] == 1.0  # the whole disc and some background
        cu, cv = weighted_centroid(1.0 - patch, j0, i0)
        errors.append((cu - u, cv - v))
    # textured discs: weight = (lit white of the quad) - grey, the quad's white sampled at its centre
    for X, quad_c in tex_discs:
        u, v = K.project(X)
        qu, qv = K.project(quad_c)
        white = grey[round(qv), round(qu)]
        assert 0.5 < white <= 1.0  # lit by ambient + diffuse light (sim.render.LIGHT)
        patch, j0, i0 = window(grey, u, v, 11)
        cu, cv = weighted_centroid(np.clip(white - patch, 0.0, None), j0, i0)
        errors.append((cu - u, cv - v))
    errors = np.array(errors)
    # measured (pybullet 3.2.7), max |error| over the 3 intrinsics: mesh 0.012 px, textured 0.062 px
    assert len(errors) == 12
    assert np.abs(errors[:6]).max() < MESH_TOL_PX, f"{name}: mesh disc errors (px)\n{np.round(errors[:6], 4)}"
    assert np.abs(errors).max() < CENTROID_TOL_PX, f"{name}: centroid errors (px)\n{np.round(errors, 4)}"


def test_raw_tinyrenderer_principal_point_is_w2_h2_minus_1(disc_scene):
    """The raw convention (docs/conventions.md), independent of sim.gl.projection_matrix: a symmetric frustum
    from pybullet's own computeProjectionMatrixFOV puts the principal point at (W/2, H/2 - 1)."""
    client, mesh_discs, _ = disc_scene
    fov_deg = 2 * np.degrees(np.arctan(H / 2 / F))
    proj = p.computeProjectionMatrixFOV(fov_deg, W / H, NEAR, FAR, physicsClientId=client)
    _, _, rgba, _, _ = p.getCameraImage(
        W * SUPERSAMPLE,
        H * SUPERSAMPLE,
        view_matrix(R_WC, T_WC),
        proj,
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
        **LIGHT,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(H * SUPERSAMPLE, W * SUPERSAMPLE, 4)[:, :, 0]
    grey = cv2.resize(rgb.astype(np.float32) / 255.0, (W, H), interpolation=cv2.INTER_AREA)
    # the supersampled render's principal point (W s / 2, H s / 2 - 1) in output pixels
    s = SUPERSAMPLE
    K = PinholeIntrinsics(W, H, F, F, (W * s / 2 + 0.5) / s - 0.5, (H * s / 2 - 1 + 0.5) / s - 0.5)
    for X in mesh_discs:
        u, v = K.project(X)
        patch, j0, i0 = window(grey, u, v, 12)
        cu, cv = weighted_centroid(1.0 - patch, j0, i0)
        assert abs(cu - u) < MESH_TOL_PX and abs(cv - v) < MESH_TOL_PX, (u, v, cu, cv)


# ------------------------------------------------------------------ sub-windows and depth
@pytest.fixture(scope="module")
def plane_scene(tmp_path_factory):
    """A tilted plane with a random texture filling the view, and lit boxes and spheres before it."""
    folder = tmp_path_factory.mktemp("pinhole_plane")
    client = p.connect(p.DIRECT)
    rng = np.random.default_rng(77)
    path = folder / "noise.png"
    cv2.imwrite(str(path), rng.integers(0, 256, (256, 256, 3), dtype=np.uint8))
    tex = p.loadTexture(str(path), physicsClientId=client)
    n_c = np.array([0.25, -0.15, -1.0])
    n_c /= np.linalg.norm(n_c)  # plane normal (camera frame), facing the camera
    distance = 2.3  # plane: n_c . X = -distance
    x = np.cross([0.0, 1.0, 0.0], n_c)
    x /= np.linalg.norm(x)
    R_plane = R_WC @ np.column_stack([x, np.cross(n_c, x), n_c])
    vis = p.createVisualShape(
        p.GEOM_MESH, fileName=str(quad_obj_path()), meshScale=[10.0, 10.0, 1.0], physicsClientId=client
    )
    plane = p.createMultiBody(
        baseVisualShapeIndex=vis,
        basePosition=to_world(-distance * n_c).tolist(),
        baseOrientation=quaternion(R_plane),
        physicsClientId=client,
    )
    p.changeVisualShape(plane, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    for k in range(12):
        X = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.45, 0.45), 1.0]) * rng.uniform(1.0, 1.6)
        rgba = [*rng.uniform(0.2, 1.0, 3), 1.0]
        if k % 2:
            shape = p.createVisualShape(p.GEOM_SPHERE, radius=0.08, rgbaColor=rgba, physicsClientId=client)
        else:
            shape = p.createVisualShape(
                p.GEOM_BOX, halfExtents=[0.1, 0.06, 0.04], rgbaColor=rgba, physicsClientId=client
            )
        p.createMultiBody(
            baseVisualShapeIndex=shape,
            basePosition=to_world(X).tolist(),
            baseOrientation=quaternion(axis_angle(rng.normal(size=3), rng.uniform(0, 3))),
            physicsClientId=client,
        )
    yield client, plane, n_c, distance
    p.disconnect(client)


def sub_windows(seed: int, count: int) -> list[tuple[int, int, int, int]]:
    rng = np.random.default_rng(seed)
    out = [(0, 0, W, H), (W - 1, H - 1, 1, 1), (0, 0, 1, 1), (333, 271, 97, 83)]
    while len(out) < count:
        w, h = int(rng.integers(1, 320)), int(rng.integers(1, 240))
        out.append((int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1)), w, h))
    return out


def test_sub_window_renders_the_crop_of_the_full_render(disc_scene, plane_scene):
    K = INTRINSICS["off_centre_fx_ne_fy"]
    # black-and-white geometry: every pixel equal
    client = disc_scene[0]
    full = render_raw(client, K, R_WC, T_WC)
    for u0, v0, w, h in sub_windows(1, 12):
        sub = render_raw(client, K.crop(u0, v0, w, h), R_WC, T_WC)
        assert np.array_equal(sub.rgb, full.rgb[v0 : v0 + h, u0 : u0 + w]), (u0, v0, w, h)
        assert np.array_equal(sub.seg, full.seg[v0 : v0 + h, u0 : u0 + w]), (u0, v0, w, h)
    # supersampled layers too (sim.render.supersampled keeps pixel centres consistent)
    full_ss = render_pinhole(client, K, R_WC, T_WC, {}, supersample=2, grey=True).reflectance
    u0, v0, w, h = 37, 101, 210, 150
    sub_ss = render_pinhole(client, K.crop(u0, v0, w, h), R_WC, T_WC, {}, supersample=2, grey=True).reflectance
    assert np.array_equal(sub_ss, full_ss[v0 : v0 + h, u0 : u0 + w])

    # textured and shaded surfaces: the coverage (segmentation) is identical; the colour differs at a
    # handful of pixels where a texel boundary or a shading rounding falls exactly on a sample and the
    # different frustum arithmetic tips it (measured: 20 of 0.93 M pixels over 40 windows, all on texel
    # ties of the textured plane, +-1 grey level on shading). So "exactly" holds for geometry only.
    client = plane_scene[0]
    full = render_raw(client, K, R_WC, T_WC)
    assert np.count_nonzero(full.seg == plane_scene[1]) > 0.5 * W * H
    differing, total = 0, 0
    for u0, v0, w, h in sub_windows(2, 24):
        sub = render_raw(client, K.crop(u0, v0, w, h), R_WC, T_WC)
        crop = full.rgb[v0 : v0 + h, u0 : u0 + w]
        assert np.array_equal(sub.seg, full.seg[v0 : v0 + h, u0 : u0 + w]), (u0, v0, w, h)
        differing += int(np.count_nonzero(np.any(sub.rgb != crop, axis=2)))
        total += w * h
    assert differing <= 1e-4 * total, f"{differing} of {total} pixels differ"


def render_depth(client: int, K: PinholeIntrinsics) -> np.ndarray:
    _, _, _, depth, _ = p.getCameraImage(
        K.width,
        K.height,
        view_matrix(R_WC, T_WC),
        projection_matrix(K, NEAR, FAR),
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
        **LIGHT,
    )
    return linear_depth(np.asarray(depth, dtype=np.float64).reshape(K.height, K.width), NEAR, FAR)


def test_linear_depth_of_a_fronto_parallel_plane(tmp_path):
    client = p.connect(p.DIRECT)
    try:
        distance = 1.7
        vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=str(quad_obj_path()),
            meshScale=[8.0, 8.0, 1.0],
            rgbaColor=[0.5, 0.5, 0.5, 1],
            physicsClientId=client,
        )
        R_plane = np.column_stack([R_WC[:, 0], -R_WC[:, 1], -R_WC[:, 2]])
        p.createMultiBody(
            baseVisualShapeIndex=vis,
            basePosition=to_world(np.array([0.3, -0.2, distance])).tolist(),
            baseOrientation=quaternion(R_plane),
            physicsClientId=client,
        )
        z = render_depth(client, INTRINSICS["off_centre_fx_ne_fy"])
        # measured: max |error| 4e-5 m
        assert np.abs(z - distance).max() < 1e-3
    finally:
        p.disconnect(client)


@pytest.mark.parametrize("name", ["tinyrenderer_native", "off_centre_fx_ne_fy"])
def test_linear_depth_of_a_tilted_plane_per_pixel(plane_scene, name):
    """Depth along the optical axis of the ray of each pixel (u, v) = (j, i) hitting the plane
    n . X = -d: z = -d / (n . [(u - cx) / fx, (v - cy) / fy, 1]). Pins the depth and the pixel rays."""
    client, plane, n_c, distance = plane_scene
    K = INTRINSICS[name]
    z = render_depth(client, K)
    seg = render_raw(client, K, R_WC, T_WC).seg
    j, i = np.meshgrid(np.arange(W), np.arange(H))
    z_true = -distance / (K.unproject(np.stack([j, i], axis=-1).astype(float)) @ n_c)
    on_plane = seg == plane
    assert on_plane.sum() > 0.5 * W * H
    assert z_true[on_plane].max() - z_true[on_plane].min() > 0.5  # the depth really varies
    # measured: max |error| 4e-5 m (a one-pixel slip of the rays would be ~2 mm here)
    assert np.abs(z - z_true)[on_plane].max() < 1e-3
