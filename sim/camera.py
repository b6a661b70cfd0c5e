"""A perspective camera on the robot, rendered for a batch of robots with numpy, OpenCV and
two compiled loops (sim.kernels).

Everything that depends only on the camera's mount is computed once per mount: each pixel's
ray, where it meets the floor, which pixels see the robot's own body. Per step, those floor
points are moved to the robot's pose and read from the track's class map in one
``cv2.transform`` and one ``cv2.remap``. Off the road is solid wall at least ``wall_height_m``
tall, so along an image column, from the bottom row up, everything past the first wall point is
wall. Floor points are also taken half-way between rows so that no wall slips between two rows.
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
        self.geometry = Geometry(
            floor_local=np.empty((w, 2 * h + 1, 2), np.float32),
            is_body=np.empty((h, w), bool),
            rising=np.empty((h, w), bool),
            any_rising=np.zeros((), bool),
            floor_rho=np.empty((w, 2 * h + 1)),
            rising_slope=np.empty((h, w)),
            wall_top=np.zeros(()),
        )
        self.geometry.trace(config, robot, track)
        self.sample_index = np.arange(2 * h + 1, dtype=np.int16)

    def render(self, poses: np.ndarray, class_map: np.ndarray | None = None, geometry: Geometry | None = None, mounts: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W) classes at the capture size seen from poses (N, 3), read from ``class_map``
        (the track's by default); where the robots' mounts differ, pose n through row ``mounts[n]``
        (n by default) of ``geometry``, which stacks one per robot."""
        from sim.kernels import paint_over_the_horizon  # compiled on first use (numba), cached on disk after

        g = self.geometry if geometry is None else geometry
        if geometry is None:  # one mount for all: the rays' fields as a stack of one
            floor_local, is_body, mounts = g.floor_local, g.is_body, np.zeros(len(poses), np.intp)
            rays = (g.any_rising.reshape(1), g.rising[None], g.floor_rho[None], g.rising_slope[None], g.wall_top.reshape(1))
        else:
            floor_local, is_body = (g.floor_local, g.is_body) if mounts is None else (g.floor_local[mounts], g.is_body[mounts])
            mounts = np.arange(len(poses)) if mounts is None else mounts
            rays = (g.any_rising, g.rising, g.floor_rho, g.rising_slope, g.wall_top)
        samples = self.track.classes_at(floor_local, poses, class_map)
        blocked = samples == WALL  # (N, W, 2H+1)
        first_wall = blocked.argmax(axis=2).astype(np.int16)
        # Walls are tall: a sample is hidden if it, or anything nearer in its column, is wall.
        np.copyto(samples, WALL, where=self.sample_index >= first_wall[..., None])
        out = samples[:, :, -2::-2].transpose(0, 2, 1).copy()  # pixel centres, image order: (N, H, W)
        np.copyto(out, BODY, where=is_body)
        paint_over_the_horizon(out, blocked, mounts, *rays, SKY, WALL)
        return out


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

    def trace(self, config: CameraConfig, robot: RobotConfig, track: Track, index: int | tuple = ()) -> None:
        """Fill this geometry (or, where it stacks one per robot, robot ``index``'s) with the rays
        of a camera mounted as ``config``: where each meets the floor (a rising ray meets none: its
        sample stays under the robot and never blocks), how far that is, whether it sees the
        robot's body, and how steeply it rises (sim.kernels.camera_geometry)."""
        from sim.kernels import camera_geometry  # compiled on first use (numba), cached on disk after

        w, h = config.capture_size
        ys = np.arange(2 * h - 1, -1, -1) / 2  # the half-way rows and the pixel centres, bottom row first
        uu, vv = config.intrinsics().normalised(np.arange(w, dtype=np.float64)[None, :], ys[:, None])
        axes = (np.array(axis) for axis in _camera_axes(config))
        self.any_rising[index] = camera_geometry(uu, vv, *axes, config.forward_m, config.height_m, robot.body_height_m, robot.body_radius_m,
                                                 self.floor_local[index], self.floor_rho[index], self.is_body[index], self.rising[index], self.rising_slope[index])  # fmt: skip
        self.wall_top[index] = track.config.wall_height_m - config.height_m

    def stacked(self, num_robots: int) -> Geometry:
        return Geometry(**{name: np.repeat(np.asarray(value)[None], num_robots, axis=0) for name, value in self.__dict__.items()})

    def set(self, robot: int, other: Geometry) -> None:
        for name, value in other.__dict__.items():
            getattr(self, name)[robot] = value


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
            if config is None:
                stack.set(robot, shared.geometry)
            else:
                stack.trace(config, self.robot, self.track, robot)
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
        return [camera.render(poses, self.class_map, stack, None if every else robots) for camera, stack in zip(self.cameras, self.mounts)]

    def classes(self, poses: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W) classes at the capture size, the cameras side by side, seen from poses (N, 3)."""
        views = self._views(poses, np.arange(len(poses)) if robots is None else np.asarray(robots))
        return views[0] if len(views) == 1 else np.concatenate(views, axis=2)

    def captures(self, poses: np.ndarray, robots: np.ndarray | None = None) -> list[np.ndarray]:
        """Per camera, (N, capture H, capture W, 3) uint8 RGB of robots ``robots`` (0..N-1 by
        default) at poses (N, 3), as the camera's sensor delivers it, before any shrink."""
        robots = np.arange(len(poses)) if robots is None else np.asarray(robots)
        images = []
        for view in self._views(poses, robots):
            if self.palettes is None:
                images.append(np.take(self.palette, view, axis=0))
            else:  # each robot's classes index its own palette (in the narrowest integers that hold the index: numpy takes them fastest)
                offsets = (robots * NUM_CLASSES).astype(np.min_scalar_type(self.num_robots * NUM_CLASSES - 1))
                images.append(np.take(self.palettes.reshape(-1, 3), view + offsets[:, None, None], axis=0))
        return images

    def render(self, poses: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB of robots ``robots`` (0..N-1 by default) at poses (N, 3), each
        camera's capture shrunk to its observation size as the robot bridge shrinks real frames."""
        images = []
        for camera, rgb in zip(self.cameras, self.captures(poses, robots)):
            size = (camera.config.width, camera.config.height)
            if camera.config.capture_size != size:
                rgb = np.stack([cv2.resize(one, size, interpolation=cv2.INTER_AREA) for one in rgb])
            images.append(rgb)
        return images[0] if len(images) == 1 else np.concatenate(images, axis=2)
