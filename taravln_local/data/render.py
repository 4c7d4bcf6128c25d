"""Drawing demo frames whose content agrees with the labels.

The robot's motion is integrated from ``label.json`` itself: ``[FORWARD]`` walks at 1.3 m/s (the
protocol's speed, so the evaluator's speed branch measures the drawn path), the rotations turn at
30 deg/s, ``[WAIT]`` and ``[STOP]`` stand still. Landmarks are placed where the script says the
robot ends up, so a landmark grows while the robot walks to it, slides sideways while it turns
(``[LEFT ROTATE]`` moves the world right in view) and fills the view at ``[STOP]``.

The camera is a front camera 0.38 m above the ground with a 120 deg equidistant ("fisheye")
horizontal field of view, like the quadruped's super-wide lens. Everything is flat colour:
it keeps frames fast to draw (a few ms) and small as JPEG::

    >>> world = World("farm", labels, landmarks=[(Landmark("red barrel"), (0.0, 6.0))], seed="farm_1")
    >>> draw_frame(world, world.pose_at(2.4)).size
    (640, 360)
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Sequence

from PIL import Image, ImageDraw

from taravln_local.actions import FORWARD, FORWARD_SPEED, LEFT_ROTATE, RIGHT_ROTATE
from taravln_local.data.episode import Segment
from taravln_local.data.instructions import Landmark

WIDTH, HEIGHT = 640, 360
FOV = math.radians(120)
PX_PER_RAD = (WIDTH / 2) / (FOV / 2)
HORIZON_Y = 0.42 * HEIGHT  # the lens points slightly down, as on the robot
CAMERA_HEIGHT = 0.38  # metres
ROTATE_SPEED = math.radians(30)  # rad/s
PATH_HALF_WIDTH = 0.55  # metres

# scene -> (sky, ground, far band, path, decor kind, decor colour, decor accent)
PALETTES: dict[str, tuple] = {
    "farm": ((150, 200, 235), (150, 115, 70), (95, 130, 60), (205, 185, 140),
             "crop", (70, 140, 50), (60, 110, 40)),
    "greenhouse": ((222, 232, 226), (105, 145, 80), (190, 200, 195), (170, 160, 140),
                   "post", (245, 245, 240), (200, 205, 200)),
    "forest": ((120, 160, 140), (60, 80, 40), (35, 70, 35), (125, 100, 70),
               "tree", (30, 75, 30), (90, 60, 35)),
    "mountain": ((170, 190, 215), (120, 120, 115), (140, 145, 160), (165, 155, 135),
                 "rock", (90, 90, 95), (70, 70, 75)),
    "garden": ((160, 210, 240), (90, 170, 70), (60, 130, 60), (210, 200, 170),
               "bush", (40, 120, 50), (230, 230, 230)),
    "village": ((180, 210, 235), (170, 150, 110), (150, 140, 130), (140, 140, 140),
                "house", (200, 175, 145), (120, 70, 55)),
}


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    heading: float  # radians, counter-clockwise; a left turn increases it


def integrate(labels: Sequence[Segment], t: float) -> Pose:
    """The robot's pose at time ``t`` from the label actions held since 0."""
    x = y = heading = 0.0
    for seg in labels:
        if seg.start >= t:
            break
        dt = min(t, seg.end) - seg.start
        if seg.action == FORWARD:
            x += FORWARD_SPEED * dt * math.cos(heading)
            y += FORWARD_SPEED * dt * math.sin(heading)
        elif seg.action == LEFT_ROTATE:
            heading += ROTATE_SPEED * dt
        elif seg.action == RIGHT_ROTATE:
            heading -= ROTATE_SPEED * dt
    return Pose(x, y, heading)


def ahead(pose: Pose, distance: float) -> tuple[float, float]:
    """The point ``distance`` metres straight ahead of ``pose``."""
    return (pose.x + distance * math.cos(pose.heading), pose.y + distance * math.sin(pose.heading))


@dataclass
class World:
    """One episode's scene: palette, landmarks at fixed places, decor, and the walked path."""

    scene: str
    labels: Sequence[Segment]
    landmarks: list[tuple[Landmark, tuple[float, float]]]
    seed: str
    decor: list[tuple[str, tuple[float, float], float]] = field(default_factory=list)
    waypoints: list[tuple[float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        # the path is the polyline through the positions where each [FORWARD] segment ends
        self._forward_ends = [s.end for s in self.labels if s.action == FORWARD]
        self.waypoints = [(0.0, 0.0)] + [self._xy(integrate(self.labels, e)) for e in self._forward_ends]
        if not self.decor:
            self.decor = self._scatter_decor()

    @staticmethod
    def _xy(p: Pose) -> tuple[float, float]:
        return (p.x, p.y)

    def pose_at(self, t: float) -> Pose:
        return integrate(self.labels, t)

    def _scatter_decor(self, count: int = 14) -> list[tuple[str, tuple[float, float], float]]:
        rng = random.Random(f"decor:{self.seed}")  # str seeds hash with sha512: stable across runs
        kind = PALETTES[self.scene][4]
        out = []
        while len(out) < count:
            r, a = rng.uniform(3.0, 22.0), rng.uniform(-math.pi, math.pi)
            xy = (r * math.cos(a), r * math.sin(a))
            clear_of_path = _dist_to_polyline(xy, self.waypoints) > 2.0
            if clear_of_path and all(math.dist(xy, lm_xy) > 2.0 for _, lm_xy in self.landmarks):
                out.append((kind, xy, rng.uniform(0.7, 1.3)))
        return out

    def path_ahead(self, t: float) -> list[tuple[float, float]]:
        """The rest of the path from just ahead of the pose at ``t``, sampled every 0.4 m."""
        here = self._xy(self.pose_at(t))
        corners = [here] + [self.waypoints[i + 1] for i, e in enumerate(self._forward_ends) if e > t]
        corners = [c for i, c in enumerate(corners) if i == 0 or math.dist(c, corners[i - 1]) > 1e-6]
        if len(corners) < 2:
            return []
        # start 0.2 m along the path: the ground under the lens projects far below the frame
        (ax, ay), (bx, by) = corners[0], corners[1]
        u = min(0.2, math.dist(corners[0], corners[1]) / 2) / math.dist(corners[0], corners[1])
        corners[0] = (ax + (bx - ax) * u, ay + (by - ay) * u)
        pts = [corners[0]]
        for a, b in zip(corners, corners[1:]):
            n = max(1, int(math.dist(a, b) / 0.4))
            pts += [(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n) for k in range(1, n + 1)]
        return pts


def _dist_to_polyline(p: tuple[float, float], line: list[tuple[float, float]]) -> float:
    best = math.dist(p, line[0])
    for a, b in zip(line, line[1:]):
        ax, ay, bx, by = *a, *b
        L2 = (bx - ax) ** 2 + (by - ay) ** 2
        u = 0.0 if L2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * (bx - ax) + (p[1] - ay) * (by - ay)) / L2))
        best = min(best, math.dist(p, (ax + u * (bx - ax), ay + u * (by - ay))))
    return best


# --------------------------------------------------------------------------------------------
# Camera


def _relative(pose: Pose, xy: tuple[float, float]) -> tuple[float, float]:
    """(forward, left) metres of a world point in the camera frame."""
    dx, dy = xy[0] - pose.x, xy[1] - pose.y
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    return (dx * c + dy * s, -dx * s + dy * c)


def _screen_x(bearing: float) -> float:
    return WIDTH / 2 - PX_PER_RAD * bearing  # positive bearing = to the left


def _clamp(v: float) -> float:
    return max(-4 * WIDTH, min(5 * WIDTH, v))


def object_box(pose: Pose, xy: tuple[float, float], width: float, height: float) -> tuple[float, ...] | None:
    """Screen box (x0, y0, x1, y1) of an upright object standing at ``xy``, or None if behind."""
    fwd, left = _relative(pose, xy)
    d = math.hypot(fwd, left)
    bearing = math.atan2(left, fwd)
    if d < 0.05 or abs(bearing) > math.radians(110):
        return None
    half = math.atan((width / 2) / d)
    x0, x1 = _screen_x(bearing + half), _screen_x(bearing - half)
    y0 = HORIZON_Y - PX_PER_RAD * math.atan((height - CAMERA_HEIGHT) / d)
    y1 = HORIZON_Y + PX_PER_RAD * math.atan(CAMERA_HEIGHT / d)
    return tuple(_clamp(v) for v in (x0, y0, x1, y1))


def _ground_point(pose: Pose, xy: tuple[float, float]) -> tuple[float, float] | None:
    fwd, left = _relative(pose, xy)
    if fwd < 0.05:
        return None
    d = math.hypot(fwd, left)
    return (_clamp(_screen_x(math.atan2(left, fwd))), HORIZON_Y + PX_PER_RAD * math.atan(CAMERA_HEIGHT / d))


# --------------------------------------------------------------------------------------------
# Drawing


def _draw_path(draw: ImageDraw.ImageDraw, world: World, pose: Pose, t: float, colour) -> None:
    """The path ahead as one polygon: left edge out, right edge back, then across the near end."""
    pts = world.path_ahead(t)
    if len(pts) < 2:
        return
    ring: list[tuple[float, float]] = []
    normals = []
    for i, p in enumerate(pts):
        a, b = (pts[i], pts[i + 1]) if i + 1 < len(pts) else (pts[i - 1], pts[i])
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        normals.append((-math.sin(heading) * PATH_HALF_WIDTH, math.cos(heading) * PATH_HALF_WIDTH))
    edge_l = [(p[0] + n[0], p[1] + n[1]) for p, n in zip(pts, normals)]
    edge_r = [(p[0] - n[0], p[1] - n[1]) for p, n in zip(pts, normals)]
    (px, py), (nx, ny) = pts[0], normals[0]
    across = [(px - nx * k / 4, py - ny * k / 4) for k in range(-3, 4)]  # near end, left to right
    for xy in edge_l + edge_r[::-1] + across[::-1]:
        q = _ground_point(pose, xy)
        if q is not None:
            ring.append(q)
    if len(ring) >= 3:
        draw.polygon(ring, fill=colour)


def _draw_decor(draw: ImageDraw.ImageDraw, kind: str, box: tuple[float, ...], colour, accent) -> None:
    x0, y0, x1, y1 = box
    w = x1 - x0
    if kind == "tree":
        draw.rectangle((x0 + 0.4 * w, y0 + 0.5 * (y1 - y0), x1 - 0.4 * w, y1), fill=accent)
        draw.polygon([(x0, y0 + 0.75 * (y1 - y0)), (x1, y0 + 0.75 * (y1 - y0)), ((x0 + x1) / 2, y0)], fill=colour)
    elif kind == "house":
        roof = y0 + 0.35 * (y1 - y0)
        draw.rectangle((x0, roof, x1, y1), fill=colour)
        draw.polygon([(x0 - 0.05 * w, roof), (x1 + 0.05 * w, roof), ((x0 + x1) / 2, y0)], fill=accent)
    elif kind in ("rock", "bush", "crop"):
        draw.ellipse((x0, y0, x1, y1), fill=colour)
        if kind == "bush":  # a few white flowers
            cx, cy, r = (x0 + x1) / 2, (y0 + y1) / 2, max(1.0, w / 10)
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=accent)
    else:  # post
        draw.rectangle(box, fill=colour)


_DECOR_SIZE = {"tree": (1.6, 3.5), "house": (4.0, 3.5), "rock": (1.5, 0.8), "bush": (1.2, 0.9),
               "crop": (0.8, 0.6), "post": (0.15, 2.5)}


def draw_frame(world: World, pose: Pose, t: float | None = None) -> Image.Image:
    """One 640x360 RGB frame of ``world`` seen from ``pose`` (``t`` trims the path already walked)."""
    sky, ground, band, path, _, decor_colour, accent = PALETTES[world.scene]
    im = Image.new("RGB", (WIDTH, HEIGHT), ground)
    draw = ImageDraw.Draw(im)
    draw.rectangle((0, 0, WIDTH, HORIZON_Y), fill=sky)
    draw.rectangle((0, HORIZON_Y - 10, WIDTH, HORIZON_Y), fill=band)  # distant tree line / hills
    if t is not None:
        _draw_path(draw, world, pose, t, path)

    # painter's algorithm: far things first
    items = []
    for kind, xy, scale in world.decor:
        w, h = _DECOR_SIZE[kind]
        box = object_box(pose, xy, w * scale, h * scale)
        if box:
            items.append((math.dist(xy, (pose.x, pose.y)), "decor", kind, box))
    for lm, xy in world.landmarks:
        box = object_box(pose, xy, lm.width, lm.height)
        if box:
            items.append((math.dist(xy, (pose.x, pose.y)), "landmark", lm, box))
    for _, what, obj, box in sorted(items, key=lambda it: -it[0]):
        if what == "decor":
            _draw_decor(draw, obj, box, decor_colour, accent)
        else:
            x0, y0, x1, y1 = box
            radius = int(max(1, min(20, (x1 - x0) / 5, (y1 - y0) / 5)))
            draw.rounded_rectangle(box, radius=radius, fill=obj.colour)
    return im
