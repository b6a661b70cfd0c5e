"""A perspective camera on the robot, rendered for a batch of robots with numpy and OpenCV.

Everything that depends only on the camera is computed once: each pixel's ray, where it
meets the floor, which pixels see the robot's own body. Per step, those floor points are
moved to the robot's pose and read from the track's class map in one ``cv2.transform`` and
one ``cv2.remap``. Off the road is solid wall at least ``wall_height_m`` tall, so along an
image column, from the bottom row up, everything past the first wall point is wall. Floor
points are also taken half-way between rows so that no wall slips between two rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sim.config import AppearanceConfig, CameraConfig, RobotConfig
from sim.track import FLOOR, LINE, WALL, Track

BODY, SKY = 3, 4
TEXTURED_FLOOR, TEXTURE_LEVELS = 5, 8  # a textured floor's cells are classes 5..12, one per pattern level
NUM_CLASSES = TEXTURED_FLOOR + TEXTURE_LEVELS
TEXTURE_OFFSETS = (np.arange(TEXTURE_LEVELS) + 0.5) / TEXTURE_LEVELS * 2 - 1  # each level's gray offset, per unit of texture contrast
assert (WALL, FLOOR, LINE) == (0, 1, 2)


def palette(appearance: AppearanceConfig, texture: float | None = None, shift: np.ndarray | None = None) -> np.ndarray:
    """(NUM_CLASSES, 3) uint8: each class's colour; ``texture`` and ``shift`` (per class RGB)
    replace the appearance's texture contrast and move the colours, for randomisation."""
    a = appearance
    base = np.array([a.wall_rgb, a.floor_rgb, a.line_rgb, a.body_rgb, a.sky_rgb], np.float64)
    contrast = a.texture if texture is None else texture
    colours = np.concatenate([base, base[FLOOR] + contrast * TEXTURE_OFFSETS[:, None]])
    if shift is not None:
        colours[:TEXTURED_FLOOR] += shift[:TEXTURED_FLOOR]
        colours[TEXTURED_FLOOR:] += shift[FLOOR]
    return np.clip(np.rint(colours), 0, 255).astype(np.uint8)


PALETTE = palette(AppearanceConfig())  # the paper's world


def textured_class_map(track: Track, appearance: AppearanceConfig) -> np.ndarray:
    """The track's class map with the floor split into TEXTURE_LEVELS classes by a seeded pattern
    (shared, read-only: a random road is met again and again in training)."""
    return _textured_class_map(track, appearance.texture_scale_m, appearance.texture_seed)


@lru_cache(maxsize=64)
def _textured_class_map(track: Track, texture_scale_m: float, texture_seed: int) -> np.ndarray:
    n = track.class_map.shape[0]
    cells = max(2, int(round(track.config.arena_m / texture_scale_m)))
    coarse = np.random.default_rng(texture_seed).standard_normal((cells, cells)).astype(np.float32)
    pattern = cv2.resize(coarse, (n, n), interpolation=cv2.INTER_CUBIC)
    ranks = np.argsort(np.argsort(pattern, axis=None)).reshape(n, n)  # equal shares of each level
    levels = (ranks * TEXTURE_LEVELS // ranks.size).astype(np.uint8)
    textured = np.where(track.class_map == FLOOR, TEXTURED_FLOOR + levels, track.class_map).astype(np.uint8)
    textured.flags.writeable = False
    return textured


def _camera_axes(config: CameraConfig) -> tuple[tuple[float, float, float], ...]:
    """The camera's forward, left and up unit vectors in the robot's frame (REP 103: x forward,
    y left, z up), from its pitch (down), yaw (left) and roll."""
    pitch, yaw, roll = (math.radians(a) for a in (config.pitch_deg, config.yaw_deg, config.roll_deg))
    forward = (math.cos(pitch), 0.0, -math.sin(pitch))
    up = (math.sin(pitch), 0.0, math.cos(pitch))
    # A small roll keeps image columns close enough to vertical for the tall-wall rule in Camera.
    left = (math.sin(roll) * up[0], math.cos(roll), math.sin(roll) * up[2])
    up = (math.cos(roll) * up[0], -math.sin(roll), math.cos(roll) * up[2])
    c, s = math.cos(yaw), math.sin(yaw)  # turned left about z by the yaw
    return tuple((c * x - s * y, s * x + c * y, z) for x, y, z in (forward, left, up))


class Camera:
    """Renders one camera's class image, (N, H, W) uint8, for N robot poses."""

    def __init__(self, config: CameraConfig, robot: RobotConfig, track: Track):
        self.config = config
        self.track = track
        w, h = config.capture_size
        lens = config.intrinsics()
        # pixel centres and half-way rows (OpenCV pixel coordinates), bottom row first: each
        # column's samples run from the nearest floor point outwards
        ys = np.arange(2 * h - 1, -1, -1) / 2
        uu, vv = lens.normalised(np.arange(w, dtype=np.float64)[None, :], ys[:, None])  # right and down on the image, (2H, W) as broadcast
        forward, left, up = _camera_axes(config)
        dx, dy, dz = (forward[k] - uu * left[k] - vv * up[k] for k in range(3))  # each ray, in the robot's frame
        cam_x, cam_h = config.forward_m, config.height_m

        descending = dz < -1e-9
        depth = np.maximum(-dz, 1e-9)  # how fast each ray descends (rising ones: never divided by)
        t_floor = np.where(descending, cam_h / depth, 0.0)
        # A rising ray meets no floor: it is wall unless it clears the walls' top before the
        # farthest wall the column sees; its sample stays under the robot and never blocks.
        # Stored column by column, nearest sample first, so each column's first wall is one argmax;
        # a last sample far off the map reads as wall, so every column has one.
        floor_local = np.full((w, 2 * h + 1, 2), 1e6, np.float32)
        floor_local[:, :-1, 0] = ((cam_x + t_floor * dx) * descending).T
        floor_local[:, :-1, 1] = (t_floor * dy).T
        horizontal = np.sqrt(dx * dx + dy * dy)
        rho = np.full((w, 2 * h + 1), np.inf)
        rho[:, :-1] = np.where(descending, t_floor * horizontal, np.inf).T
        centres = slice(-1, None, -2)  # the pixel centres' rows, top row first
        rising = ~descending[centres]
        if cam_h > robot.body_height_m:  # where each pixel's ray crosses the body's top: inside its outline?
            t_body = np.where(rising, 0.0, (cam_h - robot.body_height_m) / depth[centres])
            body_x, body_y = cam_x + t_body * dx[centres], t_body * dy[centres]
            is_body = ~rising & (body_x * body_x + body_y * body_y <= robot.body_radius_m**2)
        else:
            is_body = np.zeros((h, w), bool)
        self.geometry = Geometry(
            floor_local=floor_local,  # (W, 2H+1, 2)
            is_body=is_body,
            rising=rising,
            any_rising=np.bool_(rising.any()),
            floor_rho=rho,
            rising_slope=(dz / horizontal)[centres],
            wall_top=np.float64(track.config.wall_height_m - cam_h),
        )
        self.sample_index = np.arange(2 * h + 1, dtype=np.int16)

    def render(self, poses: np.ndarray, class_map: np.ndarray | None = None, geometry: Geometry | None = None) -> np.ndarray:
        """(N, H, W) classes at the capture size seen from poses (N, 3), read from ``class_map``
        (the track's by default); ``geometry`` stacks one per pose where the robots' mounts differ."""
        g = self.geometry if geometry is None else geometry
        samples = self.track.classes_at(g.floor_local, poses, class_map)
        blocked = samples == WALL  # (N, W, 2H+1)
        first_wall = blocked.argmax(axis=2).astype(np.int16)
        # Walls are tall: a sample is hidden if it, or anything nearer in its column, is wall.
        np.copyto(samples, WALL, where=self.sample_index >= first_wall[..., None])
        out = samples[:, :, -2::-2].transpose(0, 2, 1).copy()  # pixel centres, image order: (N, H, W)
        np.copyto(out, BODY, where=g.is_body)
        if g.any_rising.ndim:  # mounts differ: only the robots whose cameras see over the horizon
            robots = np.flatnonzero(g.any_rising)
            if len(robots):  # their rays alone: the floor points are not needed here
                seen = out[robots]
                self._paint_over_the_horizon(seen, blocked[robots], g.rising[robots], g.floor_rho[robots], g.rising_slope[robots], g.wall_top[robots])
                out[robots] = seen
        elif g.any_rising:
            self._paint_over_the_horizon(out, blocked, g.rising, g.floor_rho, g.rising_slope, g.wall_top)
        return out

    @staticmethod
    def _paint_over_the_horizon(out: np.ndarray, blocked: np.ndarray, rising: np.ndarray, floor_rho: np.ndarray,
                                rising_slope: np.ndarray, wall_top: np.ndarray) -> None:  # fmt: skip
        """A rising ray sees sky if it clears the walls' top above the nearest wall of its column, else wall
        (the rays' fields of Geometry: one mount's, or one per robot of ``out``)."""
        nearest_wall = np.where(blocked, floor_rho, np.inf).min(axis=2)  # (N, W)
        rising_z = nearest_wall[:, None, :] * rising_slope
        sky = rising & ~(rising_z < np.reshape(wall_top, (-1, 1, 1)))
        out[sky] = SKY
        out[rising & ~sky] = WALL


@dataclass
class Geometry:
    """What a camera's pixels see in the robot's frame, for one mount or stacked for N robots."""

    floor_local: np.ndarray  # (W, 2H+1, 2) float32 floor points, column by column, nearest first
    is_body: np.ndarray  # (H, W) pixels that see the robot's own body
    rising: np.ndarray  # (H, W) rays that never meet the floor
    any_rising: np.ndarray  # () whether any ray rises
    floor_rho: np.ndarray  # (W, 2H+1) horizontal distance to each floor point
    rising_slope: np.ndarray  # (H, W) rise per metre of the rising rays
    wall_top: np.ndarray  # the walls' top above the camera, m

    def stacked(self, num_robots: int) -> Geometry:
        return Geometry(**{name: np.repeat(np.asarray(value)[None], num_robots, axis=0) for name, value in self.__dict__.items()})

    def set(self, robot: int, other: Geometry) -> None:
        for name, value in other.__dict__.items():
            getattr(self, name)[robot] = value

    def take(self, robots: np.ndarray) -> Geometry:
        return Geometry(**{name: value[robots] for name, value in self.__dict__.items()})


class CameraRig:
    """All of a robot's cameras, side by side in one RGB image, left to right as configured.

    Every robot sees through the configured cameras unless ``mount`` gave it cameras of its
    own (a randomised mount), and in the appearance's colours unless ``paint`` gave it its own."""

    def __init__(self, cameras: tuple[CameraConfig, ...], robot: RobotConfig, track: Track,
                 appearance: AppearanceConfig = AppearanceConfig(), textured: bool = False, num_robots: int = 1):  # fmt: skip
        self.robot, self.track, self.num_robots = robot, track, num_robots
        self.cameras = [Camera(c, robot, track) for c in cameras]
        self.mounts: list[Geometry] | None = None  # per camera, every robot's geometry stacked, once one is mounted
        self.mounted = np.zeros(num_robots, bool)
        self.appearance = appearance
        self.class_map = textured_class_map(track, appearance) if textured or appearance.texture > 0 else None
        self.palette = palette(appearance)
        self.palettes: np.ndarray | None = None  # (num_robots, NUM_CLASSES, 3), once a robot is painted

    def mount(self, robot: int, cameras: list[CameraConfig] | None) -> None:
        """Robot ``robot`` sees through ``cameras`` from now on (None: the configured ones again)."""
        if self.mounts is None:
            if cameras is None:
                return
            self.mounts = [camera.geometry.stacked(self.num_robots) for camera in self.cameras]
        for stack, shared, config in zip(self.mounts, self.cameras, cameras or [None] * len(self.cameras)):
            stack.set(robot, shared.geometry if config is None else Camera(config, self.robot, self.track).geometry)
        self.mounted[robot] = cameras is not None

    def paint(self, robot: int | np.ndarray, colours: np.ndarray) -> None:
        """Robot ``robot`` sees in ``colours`` (NUM_CLASSES, 3) from now on; or robots (K,) in theirs, (K, NUM_CLASSES, 3)."""
        if self.class_map is None and (colours[..., TEXTURED_FLOOR:, :] != colours[..., FLOOR : FLOOR + 1, :]).any():  # a floor pattern, from now on
            self.class_map = textured_class_map(self.track, self.appearance)
        if self.palettes is None:
            self.palettes = np.repeat(self.palette[None], self.num_robots, axis=0)
        self.palettes[robot] = colours

    def _views(self, poses: np.ndarray, robots: np.ndarray) -> list[np.ndarray]:
        """Per camera, (N, H, W) classes at its capture size, each robot through its own mount."""
        if self.mounts is None or not self.mounted[robots].any():
            return [camera.render(poses, self.class_map) for camera in self.cameras]
        every = len(robots) == self.num_robots and bool((robots == np.arange(self.num_robots)).all())
        return [camera.render(poses, self.class_map, stack if every else stack.take(robots)) for camera, stack in zip(self.cameras, self.mounts)]

    def classes(self, poses: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W) classes at the capture size, the cameras side by side, seen from poses (N, 3)."""
        views = self._views(poses, np.arange(len(poses)) if robots is None else np.asarray(robots))
        return views[0] if len(views) == 1 else np.concatenate(views, axis=2)

    def render(self, poses: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB of robots ``robots`` (0..N-1 by default) at poses (N, 3), each
        camera's capture shrunk to its observation size as the robot bridge shrinks real frames."""
        robots = np.arange(len(poses)) if robots is None else np.asarray(robots)
        images = []
        for camera, view in zip(self.cameras, self._views(poses, robots)):
            if self.palettes is None:
                rgb = np.take(self.palette, view, axis=0)
            else:  # each robot's classes index its own palette (in the narrowest integers that hold the index: numpy takes them fastest)
                offsets = (robots * NUM_CLASSES).astype(np.min_scalar_type(self.num_robots * NUM_CLASSES - 1))
                rgb = np.take(self.palettes.reshape(-1, 3), view + offsets[:, None, None], axis=0)
            size = (camera.config.width, camera.config.height)
            if camera.config.capture_size != size:
                rgb = np.stack([cv2.resize(one, size, interpolation=cv2.INTER_AREA) for one in rgb])
            images.append(rgb)
        return images[0] if len(images) == 1 else np.concatenate(images, axis=2)
