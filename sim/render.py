"""Pictures of the world: the top-down map with robots, rays and trails, and camera views."""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim.camera import PALETTE
from sim.track import Track

ROBOT_COLOR = (40, 110, 220)
RAY_COLOR = (230, 60, 60)
TRAIL_COLOR = (30, 170, 60)


def base_map(track: Track, scale: float = 1.0) -> np.ndarray:
    """RGB map of the track, north up: (n*scale, n*scale, 3) uint8, one cell per pixel at scale 1."""
    image = np.ascontiguousarray(PALETTE[track.class_map][::-1])
    if scale != 1.0:
        size = int(round(image.shape[0] * scale))
        image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return image


def to_pixels(track: Track, image_size: int, xy: np.ndarray) -> np.ndarray:
    """World points (..., 2) to integer pixel coordinates on a north-up map of ``image_size``."""
    k = image_size / track.config.arena_m
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0] * k, image_size - xy[..., 1] * k], axis=-1).round().astype(np.int32)


def draw_robot(
    image: np.ndarray,
    track: Track,
    pose: np.ndarray,
    body_radius: float,
    range_angles: np.ndarray | None = None,
    ranges: np.ndarray | None = None,
    max_range: float = 0.7,
    trail: np.ndarray | None = None,
) -> np.ndarray:
    size = image.shape[0]
    k = size / track.config.arena_m
    x, y, heading = pose
    if trail is not None and len(trail) > 1:
        cv2.polylines(image, [to_pixels(track, size, trail[:, :2])], False, TRAIL_COLOR, 2, cv2.LINE_AA)
    if range_angles is not None and ranges is not None:
        for angle, distance in zip(range_angles, ranges):
            reach = body_radius + (distance if np.isfinite(distance) else max_range)
            start = (x + body_radius * math.cos(heading + angle), y + body_radius * math.sin(heading + angle))
            end = (x + reach * math.cos(heading + angle), y + reach * math.sin(heading + angle))
            color = RAY_COLOR if np.isfinite(distance) else (200, 200, 120)
            a, b = to_pixels(track, size, np.array([start, end]))
            cv2.line(image, tuple(map(int, a)), tuple(map(int, b)), color, 1, cv2.LINE_AA)
    centre = tuple(map(int, to_pixels(track, size, np.array([x, y]))))
    cv2.circle(image, centre, max(2, int(body_radius * k)), ROBOT_COLOR, -1, cv2.LINE_AA)
    nose = to_pixels(track, size, np.array([x + body_radius * math.cos(heading), y + body_radius * math.sin(heading)]))
    cv2.line(image, centre, tuple(map(int, nose)), (255, 255, 255), 2, cv2.LINE_AA)
    return image


def with_camera_view(world: np.ndarray, camera: np.ndarray, zoom: int = 8) -> np.ndarray:
    """The map and, to its right, the camera image enlarged with square pixels (Figures 4 and 5)."""
    view = cv2.resize(camera, (camera.shape[1] * zoom, camera.shape[0] * zoom), interpolation=cv2.INTER_NEAREST)
    height = max(world.shape[0], view.shape[0])
    canvas = np.full((height, world.shape[1] + view.shape[1] + 20, 3), 255, np.uint8)
    canvas[: world.shape[0], : world.shape[1]] = world
    top = (height - view.shape[0]) // 2
    canvas[top : top + view.shape[0], world.shape[1] + 20 :] = view
    return canvas


def side_by_side(*images: np.ndarray, zoom: int = 8, gap: int = 10) -> np.ndarray:
    """Camera images of one size, enlarged with square pixels, left to right on white."""
    views = [cv2.resize(i, (i.shape[1] * zoom, i.shape[0] * zoom), interpolation=cv2.INTER_NEAREST) for i in images]
    height = max(v.shape[0] for v in views)
    canvas = np.full((height, sum(v.shape[1] for v in views) + gap * (len(views) - 1), 3), 255, np.uint8)
    x = 0
    for view in views:
        canvas[: view.shape[0], x : x + view.shape[1]] = view
        x += view.shape[1] + gap
    return canvas


def save_png(path: str, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {path}")
