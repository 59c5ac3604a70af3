"""The testbed: a scenario's world with its cameras, rendering frames with their ground truth.

This is the one place that puts the pieces together: :class:`sim.world.World` (PyBullet bodies),
:class:`sim.fisheye.FisheyeCamera` (overhead views through the TRUE lens), the on-board pinhole camera,
the seeded sensor model (:mod:`sim.sensor`) and the ground truth (:mod:`sim.groundtruth`). Clean
renders and sensed frames are separate steps, so tests can use either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.fisheye import FisheyeCamera
from sim.frames import onboard_pose
from sim.groundtruth import LedTruth, QuadTruth, quad_truth, seen_pixels, to_camera
from sim.regions import Region, paste_regions, quad_region, region_layers, render_with_regions
from sim.render import NEAR, Layers
from sim.scenario.model import Scenario
from sim.sensor import CleanFrame, Window, apply_sensor, sense_pair
from sim.world import World
from vision.pinhole import PinholeIntrinsics

LED_MARGIN_PX = 2
"""Margin (pixels) around an LED's image in its finer region: the optical blur (sigma 0.6 px) spreads it ~2 px."""


@dataclass(frozen=True)
class OverheadPair:
    """A sensed LEDs-on / LEDs-off pair (uint8, whole image or ROI) with the ground truth."""

    camera: str
    on: np.ndarray
    off: np.ndarray
    roi: tuple[int, int, int, int] | None
    leds: tuple[LedTruth, ...]


def onboard_intrinsics(scenario: Scenario, robot: str | None = None) -> PinholeIntrinsics:
    """Intrinsics of a robot's on-board camera (CCD size, resolution and focal length, paper 2.2)."""
    cam = scenario.robot(robot).camera
    return PinholeIntrinsics.from_ccd(cam.resolution, cam.ccd_size, cam.focal)


class Testbed:
    """Renders overhead and on-board frames of a scenario; owns one PyBullet client."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.world = World(scenario)
        self._fisheyes: dict[tuple, FisheyeCamera] = {}

    def close(self) -> None:
        """Release the PyBullet client and generated files."""
        self.world.close()

    def __enter__(self) -> Testbed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- state
    def place(self, robot: str, pose: np.ndarray) -> None:
        """Set a robot's pose [x, y, theta]."""
        self.world.set_robot_pose(robot, pose)

    def leds(self, robot: str, on: bool | list[bool]) -> None:
        """Switch a robot's LEDs on or off (one flag or four)."""
        self.world.set_leds(robot, on)

    def fisheye(
        self,
        camera: str,
        *,
        tilt: float | None = None,
        tilt_azimuth: float | None = None,
        supersample: int | None = None,
    ) -> FisheyeCamera:
        """The fish-eye renderer of an overhead camera (tables built once per configuration)."""
        key = (camera, tilt, tilt_azimuth, supersample)
        if key not in self._fisheyes:
            self._fisheyes[key] = FisheyeCamera(
                self.scenario.camera(camera), tilt=tilt, tilt_azimuth=tilt_azimuth, supersample=supersample
            )
        return self._fisheyes[key]

    # ----------------------------------------------------------------- overhead
    def overhead_clean(self, fisheye: FisheyeCamera, roi: tuple[int, int, int, int] | None = None) -> Layers:
        """Clean grey layers of an overhead view (or its region of interest ``roi``) in the current state: at
        the fish-eye's supersample, with the region of every LED in it at the camera's ``led_supersample`` when
        that is finer (:meth:`led_regions`, :mod:`sim.regions`)."""
        client, emitters = self.world.client, self.world.emitters()
        layers = fisheye.render(client, emitters, roi=roi)
        factor = fisheye.spec.led_supersample
        if factor <= fisheye.supersample:
            return layers
        finer = fisheye.finer(factor)
        regions = [
            region_layers(finer.render(client, emitters, roi=r), r, fisheye.supersample)
            for r in self.led_regions(fisheye, roi)
        ]
        return paste_regions(layers, regions, origin=(0, 0) if roi is None else (roi[0], roi[1]))

    def led_regions(self, fisheye: FisheyeCamera, roi: tuple[int, int, int, int] | None = None) -> list[Region]:
        """Image regions (u0, v0, w, h) of every robot's LEDs in a fish-eye view, inside ``roi`` if given
        (:meth:`sim.fisheye.FisheyeCamera.sphere_region` with :data:`LED_MARGIN_PX`)."""
        regions = [
            fisheye.sphere_region(centre, rb.spec.leds.diameter, LED_MARGIN_PX, roi)
            for rb in self.world.robots.values()
            for centre in rb.led_positions()
        ]
        return [r for r in regions if r is not None]

    def led_truth(self, fisheye: FisheyeCamera, layers: Layers) -> tuple[LedTruth, ...]:
        """Every robot's LEDs through the TRUE lens, with what the render ``layers`` show of them."""
        truths = []
        for name, robot in self.world.robots.items():
            uv = fisheye.projection.project(to_camera(robot.led_positions(), fisheye.R_wc, fisheye.t_wc))
            for i, seg_id in enumerate(robot.led_seg_ids):
                pixels = seen_pixels(layers, seg_id)
                truths.append(
                    LedTruth(
                        name,
                        i,
                        float(uv[i, 0]),
                        float(uv[i, 1]),
                        bool(pixels > 0 and np.all(np.isfinite(uv[i]))),
                        pixels,
                    )
                )
        return tuple(truths)

    def overhead_pair(
        self, fisheye: FisheyeCamera, robot: str, rng: np.random.Generator, roi: tuple[int, int, int, int] | None = None
    ) -> OverheadPair:
        """Render and sense the LEDs-on / LEDs-off pair of ``robot`` (other robots keep their state)."""
        self.leds(robot, True)
        on = self.overhead_clean(fisheye, roi)
        truth = self.led_truth(fisheye, on)
        self.leds(robot, False)
        off = self.overhead_clean(fisheye, roi)
        window = None
        if roi is not None:
            window = Window(roi[0], roi[1], *fisheye.spec.resolution)
        img_on, img_off = sense_pair(
            CleanFrame(on.reflectance, on.emission),
            CleanFrame(off.reflectance, off.emission),
            self.scenario.overhead_sensor,
            rng,
            window,
        )
        return OverheadPair(fisheye.spec.name, img_on, img_off, roi, truth)

    # ----------------------------------------------------------------- on-board
    def onboard_clean(self, robot: str) -> Layers:
        """Clean RGB layers of a robot's on-board camera view: the frame at the camera's ``supersample``, the
        region of every landmark sheet facing it at ``landmark_supersample`` (:mod:`sim.regions`)."""
        rb = self.world.robots[robot]
        cam = rb.spec.camera
        R_wc, t_wc = onboard_pose(cam, rb.pose)
        regions = self.sheet_regions(robot) if cam.landmark_supersample > cam.supersample else []
        return render_with_regions(
            self.world.client,
            onboard_intrinsics(self.scenario, robot),
            R_wc,
            t_wc,
            self.world.emitters(),
            supersample=cam.supersample,
            regions=regions,
            region_supersample=cam.landmark_supersample,
        )

    def _sheets(self, robot: str) -> list[tuple[int, np.ndarray, int]]:
        """(landmark id, world corners TL, TR, BR, BL, segmentation id) of every sheet ``robot``'s camera may
        see: the wall landmarks and those the other robots carry."""
        walls = [(lid, quad.corners, quad.body) for lid, quad in self.world.landmark_quads.items()]
        carried = [
            (other.spec.landmark_id, other.landmark_corners(), other.landmark_seg_id)
            for name, other in self.world.robots.items()
            if name != robot and other.landmark_link is not None
        ]
        return walls + carried

    def sheet_regions(self, robot: str) -> list[Region]:
        """Image regions (u0, v0, w, h) of the landmark sheets that face ``robot``'s on-board camera (a sheet
        seen from behind is skipped), each its projected bounding box plus a margin, clipped to the image."""
        rb = self.world.robots[robot]
        R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
        K = onboard_intrinsics(self.scenario, robot)
        regions = []
        for _, corners_w, _ in self._sheets(robot):
            corners = to_camera(corners_w, R_wc, t_wc)
            if np.all(corners[:, 2] > NEAR):
                u, v = K.project(corners).T
                if np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)) <= 0.0:  # not clockwise on screen: its back
                    continue
            region = quad_region(corners, K, NEAR)
            if region is not None:
                regions.append(region)
        return regions

    def landmark_truth(self, robot: str, layers: Layers) -> tuple[QuadTruth, ...]:
        """Corner pixels and visibility of every landmark sheet in a robot's on-board view: the wall
        landmarks and those the other robots carry."""
        rb = self.world.robots[robot]
        R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
        K = onboard_intrinsics(self.scenario, robot)
        return tuple(
            quad_truth(lid, corners, seg_id, K, R_wc, t_wc, layers) for lid, corners, seg_id in self._sheets(robot)
        )

    def onboard_frame(self, robot: str, rng: np.random.Generator) -> tuple[np.ndarray, tuple[QuadTruth, ...]]:
        """A sensed on-board RGB frame with the landmark ground truth."""
        layers = self.onboard_clean(robot)
        image = apply_sensor(CleanFrame(layers.reflectance, layers.emission), self.scenario.onboard_sensor, rng)
        return image, self.landmark_truth(robot, layers)

    def facing(self, robot: str, position: np.ndarray, at: np.ndarray) -> float:
        """Heading that turns ``robot`` on the spot at ``position`` [x, y] so that its on-board camera's
        optical axis passes through the floor point ``at`` [x, y]."""
        cam = self.scenario.robot(robot).camera
        heading = float(np.arctan2(at[1] - position[1], at[0] - position[0])) - cam.yaw
        for _ in range(20):  # the camera sits off the turning centre: fixed-point iteration
            _, t_wc = onboard_pose(cam, np.array([position[0], position[1], heading]))
            new = float(np.arctan2(at[1] - t_wc[1], at[0] - t_wc[0])) - cam.yaw
            if abs(new - heading) < 1e-12:
                break
            heading = new
        return float(np.arctan2(np.sin(heading), np.cos(heading)))
