"""The room layout seen from above: walls, obstacles, overhead cameras, landmarks and robots.

:func:`draw_layout` draws onto a Matplotlib ``Axes`` so that later figures (uncertainty maps, planned
paths and positioning actions, cf. the paper's Fig. 14) can draw on top of the same layout.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon, Rectangle

from sim.placement import footprint
from sim.scenario.model import OverheadCamera, Scenario

CAMERA_COLOURS = ("#2f6fc0", "#1b9e77", "#d95f02", "#7570b3", "#e7298a")
COVERAGE_DEG = 70.0
"""Off-axis angle of the coverage circle drawn around each overhead camera (at LED height)."""

__all__ = ["COVERAGE_DEG", "coverage_radius", "draw_layout"]


def coverage_radius(cam: OverheadCamera, height: float, angle_deg: float = COVERAGE_DEG) -> float:
    """Floor radius (m) at which a point at ``height`` is ``angle_deg`` off a vertical camera's axis."""
    return float((cam.position[2] - height) * np.tan(np.radians(angle_deg)))


def draw_layout(
    ax: Axes, scenario: Scenario, robot_poses: Mapping[str, np.ndarray] | None = None, *, show_robots: bool = True
) -> None:
    """Draw the scenario from above onto ``ax`` (metres, world x right, y up).

    Outer and interior walls, obstacles (with their heights), overhead cameras (with a circle at
    :data:`COVERAGE_DEG` off-axis at the first robot's LED height), landmarks with their outward
    normals, and robots as rectangles with their LED dots, at ``robot_poses`` (name -> [x, y, theta];
    robots not named are drawn at their start poses; none with ``show_robots`` False). The floor is at
    zorder 0 and everything else at >= 2, so a map drawn at zorder 1 shows through.
    """
    poses = dict(robot_poses or {})
    sx, sy = scenario.room.size
    t = scenario.room.wall_thickness
    ax.add_patch(Rectangle((-t, -t), sx + 2 * t, sy + 2 * t, facecolor="0.55", edgecolor="none", zorder=0))
    ax.add_patch(Rectangle((0, 0), sx, sy, facecolor="0.97", edgecolor="none", zorder=0))
    for wall in scenario.room.walls:
        (x0, y0), (x1, y1) = wall.start, wall.end
        ax.plot([x0, x1], [y0, y1], color="0.45", lw=max(wall.thickness * 30, 2), solid_capstyle="butt", zorder=2)
    for ob in scenario.obstacles:
        poly = np.asarray(ob.polygon)
        ax.add_patch(Polygon(poly, closed=True, facecolor="#c8b49a", edgecolor="#7a6248", zorder=2))
        cx, cy = poly.mean(axis=0)
        ax.text(cx, cy, f"{ob.name}\n{ob.height:.2f} m", ha="center", va="center", fontsize=6.5, zorder=3)
    led_h = scenario.robots[0].leds.height if scenario.robots else 0.0
    for k, cam in enumerate(scenario.cameras):
        x, y, _ = cam.position
        colour = CAMERA_COLOURS[k % len(CAMERA_COLOURS)]
        ax.add_patch(
            Circle(
                (x, y),
                coverage_radius(cam, led_h),
                fill=False,
                ls="--",
                lw=1.0,
                edgecolor=colour,
                zorder=4,
                label=f"{cam.name}: {COVERAGE_DEG:.0f} deg off-axis",
            )
        )
        ax.plot(x, y, marker="s", ms=7, color=colour, zorder=5)
        ax.text(x + 0.12, y + 0.12, cam.name, color=colour, fontsize=8, zorder=5)
    for lm in scenario.landmarks:
        x, y = lm.position[:2]
        n = np.array([np.cos(lm.normal), np.sin(lm.normal)])
        half = 0.5 * lm.size[0] * np.array([-n[1], n[0]])
        ax.plot([x - half[0], x + half[0]], [y - half[1], y + half[1]], color="#b0007a", lw=3, zorder=5)
        ax.annotate(
            "",
            xy=(x + 0.5 * n[0], y + 0.5 * n[1]),
            xytext=(x, y),
            zorder=5,
            arrowprops={"arrowstyle": "->", "color": "#b0007a", "lw": 1.2},
        )
        ax.text(
            x + 0.65 * n[0],
            y + 0.65 * n[1],
            f"L{lm.id}",
            color="#b0007a",
            fontsize=8,
            ha="center",
            va="center",
            zorder=5,
        )
    for robot in scenario.robots if show_robots else ():
        pose = np.asarray(poses.get(robot.name, robot.start), dtype=float)
        ax.add_patch(
            Polygon(footprint(robot, pose), closed=True, facecolor="#4a5570", edgecolor="k", alpha=0.85, zorder=6)
        )
        c, s = np.cos(pose[2]), np.sin(pose[2])
        leds = robot.leds.positions()[:, :2] @ np.array([[c, s], [-s, c]]) + pose[:2]
        ax.plot(leds[:, 0], leds[:, 1], "o", ms=3.5, color="#ffd23f", mec="k", mew=0.4, zorder=7)
        tip = pose[:2] + 0.5 * robot.footprint[0] * np.array([c, s])
        ax.plot([pose[0], tip[0]], [pose[1], tip[1]], color="w", lw=1.2, zorder=7)
        ax.text(
            pose[0], pose[1] - 0.5 * robot.footprint[1] - 0.15, robot.name, fontsize=7, ha="center", va="top", zorder=7
        )
    ax.set_xlim(-t - 0.3, sx + t + 0.3)
    ax.set_ylim(-t - 0.3, sy + t + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
