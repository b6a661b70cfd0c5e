"""Tracks as data: a closed centre line, the road around it, its walls and raster maps.

The road is every point within half the road width of the centre line (a shapely buffer);
everything else inside the arena is solid wall. The raster maps, drawn with OpenCV, serve the
camera and the restarts: a class map (wall, floor, line) and the clearance to the nearest wall.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2

cv2.setNumThreads(1)  # the maps are small: threads cost more than they save
import numpy as np

from sim.config import TrackConfig

if TYPE_CHECKING:
    from shapely.geometry import Polygon

WALL, FLOOR, LINE = 0, 1, 2
SAMPLE_SPACING_M = 0.01


def _arc(center: tuple[float, float], radius: float, start: float, sweep: float) -> np.ndarray:
    n = max(2, int(abs(sweep) * radius / SAMPLE_SPACING_M) + 1)
    angles = start + np.linspace(0.0, sweep, n)
    return np.stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)], axis=1)


def _segment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(2, int(np.linalg.norm(b - a) / SAMPLE_SPACING_M) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _join(*pieces: np.ndarray) -> np.ndarray:
    """Concatenate polyline pieces that share end points, as one closed loop (last != first)."""
    points = np.concatenate([piece[:-1] for piece in pieces])
    return points


def figure8(loop_radius: float = 0.55, loop_offset: float = 0.75, slant_deg: float = 45.0) -> np.ndarray:
    """The paper's slanted digit 8: two loops joined by straights that cross at the centre.

    Loops of ``loop_radius`` are centred ``loop_offset`` above and below the crossing; the
    straights are their inner common tangents, so the line is smooth (G1) everywhere.
    """
    beta = math.asin(loop_radius / loop_offset)
    top, bottom = (0.0, loop_offset), (0.0, -loop_offset)
    origin = np.zeros(2)
    p1 = loop_offset * math.cos(beta) * np.array([math.sin(beta), math.cos(beta)])
    p3 = p1 * np.array([1.0, -1.0])
    top_arc = _arc(top, loop_radius, -beta, math.pi + 2 * beta)
    bottom_arc = _arc(bottom, loop_radius, beta, -(math.pi + 2 * beta))
    points = _join(
        _segment(origin, p1),
        top_arc,
        _segment(top_arc[-1], origin),
        _segment(origin, p3),
        bottom_arc,
        _segment(bottom_arc[-1], origin),
    )
    slant = math.radians(-slant_deg)
    rotation = np.array([[math.cos(slant), -math.sin(slant)], [math.sin(slant), math.cos(slant)]])
    return points @ rotation.T


def oval(radius: float = 0.6, straight: float = 1.0) -> np.ndarray:
    """A stadium: two half circles joined by straights; no crossing."""
    h = straight / 2
    right = _arc((h, 0.0), radius, -math.pi / 2, math.pi)
    left = _arc((-h, 0.0), radius, math.pi / 2, math.pi)
    return _join(
        _segment(np.array([-h, -radius]), np.array([h, -radius])),
        right,
        _segment(np.array([h, radius]), np.array([-h, radius])),
        left,
    )


def random_road(seed: int, arena: float, width: float) -> np.ndarray:
    """A seeded random closed road that fits the arena: a smooth loop (even seeds) or a figure 8
    crossing itself once (odd seeds), its shape a few random harmonics, tried until it is valid:
    curves no tighter than the robot can follow and no two parts of the road closer than
    a road's width, but at the 8's crossing."""
    rng = np.random.default_rng([seed, 0x40AD])
    crossing = seed % 2 == 1
    margin = width / 2 + 0.04
    for _ in range(200):
        if crossing:  # the paper's 8 with loops of another size, spacing and slant
            radius = rng.uniform(0.42, 0.62)
            points = figure8(radius, radius + rng.uniform(0.12, 0.35), rng.uniform(0.0, 180.0))
        else:
            t = np.linspace(0.0, 2 * math.pi, 1200, endpoint=False)
            radius = 1.0 + sum(rng.uniform(0.0, 0.22 / k) * np.cos(k * t + rng.uniform(0, 2 * math.pi)) for k in (2, 3, 4))
            points = np.stack([radius * np.cos(t), radius * np.sin(t) * rng.uniform(0.65, 1.0)], axis=1)
            angle = rng.uniform(0, math.pi)
            points = points @ np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]).T
        t = np.linspace(0.0, 2 * math.pi, len(points), endpoint=False)
        points = points + sum(rng.uniform(0.0, 0.03) * np.stack([np.cos(k * t + rng.uniform(0, 6.3)), np.sin(k * t + rng.uniform(0, 6.3))], 1) for k in (3, 5))
        span = (points.max(axis=0) - points.min(axis=0)).max()
        fit = (arena - 2 * margin) / span
        points = (points - points.min(axis=0)) * (min(fit, 1.0) if crossing else fit * rng.uniform(0.8, 1.0))
        if _valid_road(_resample(points), width, crossing):
            return points
    raise ValueError(f"random road {seed}: no valid road of width {width} m fits a {arena} m arena")


def _valid_road(points: np.ndarray, width: float, crossing: bool) -> bool:
    step = SAMPLE_SPACING_M
    ahead = np.roll(points, -1, axis=0) - points
    heading = np.unwrap(np.arctan2(ahead[:, 1], ahead[:, 0]))
    turn = np.abs(np.diff(np.concatenate([heading, heading[:1] + 2 * math.pi * round((heading[-1] - heading[0]) / (2 * math.pi))])))
    if turn.max() / step > 1.0 / (width / 2 + 0.10):  # the inner wall would leave no room to turn
        return False
    sub = points[::4]
    n = len(sub)
    apart = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    apart = np.minimum(apart, n - apart) * 4 * step  # metres along the road between two points
    distance = np.hypot(*(sub[:, None, :] - sub[None, :, :]).transpose(2, 0, 1))
    close = (distance < width + 0.15) & (apart > 2.5 * width)
    if not crossing:
        return not close.any()
    # an 8: the only close parts are the two branches passing through one crossing
    where = np.argwhere(close)
    if len(where) == 0:
        return False
    centre = sub[where[np.argmin(distance[close])][0]]
    return bool((np.hypot(*(sub[where[:, 0]] - centre).T) < 1.6 * width).all())


TRACKS: dict[str, Callable[[], np.ndarray]] = {"figure8": figure8, "oval": oval}


def track_overrides(track: str) -> dict:
    """The [sim.track] keys a track's name sets: "figure8", "oval", "random" (a new random road
    every episode) or "random:SEED" (that one road)."""
    name, _, seed = track.partition(":")
    if not seed:
        return {"name": name, "seed": -1} if name == "random" else {"name": name}
    try:
        return {"name": name, "seed": int(seed)}
    except ValueError:
        from robot_bridge.tomlconfig import ConfigError

        raise ConfigError(f"track: {track!r}: a random road's seed is a whole number, e.g. random:7") from None

RANDOM = "random"  # a seeded random road (TrackConfig.seed), or a new one every episode


@dataclass(frozen=True, eq=False)
class Track:
    """A track ready for the simulator; build it with :func:`build_track`."""

    config: TrackConfig
    centerline: np.ndarray  # (M, 2) closed loop, points SAMPLE_SPACING_M apart, last != first
    arc_length: np.ndarray  # (M,) arc length at each centre-line point
    length: float
    tangent_angle: np.ndarray  # (M,) heading of the centre line at each point
    road: Polygon
    walls: tuple[np.ndarray, ...]  # closed rings of the road's boundary, each (K, 2)
    class_map: np.ndarray  # (n, n) uint8: WALL, FLOOR, LINE; row = y / res, column = x / res
    signed_distance: np.ndarray  # (n, n) float32 metres to the road's edge: + on the road, - in walls

    @property
    def resolution(self) -> float:
        return self.config.map_resolution_m

    def map_transforms(self, poses: np.ndarray) -> np.ndarray:
        """(N, 2, 3) float32 affines from each robot's frame (metres) to map pixels (cell centres at integers)."""
        k = 1.0 / self.resolution
        x, y, heading = poses.T
        c, s = np.cos(heading) * k, np.sin(heading) * k
        affines = np.empty((len(poses), 2, 3), np.float32)
        affines[:, 0, 0], affines[:, 0, 1], affines[:, 0, 2] = c, -s, x * k - 0.5
        affines[:, 1, 0], affines[:, 1, 1], affines[:, 1, 2] = s, c, y * k - 0.5
        return affines

    def _pixels(self, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Robot-frame points (rows, cols, 2), or (N, rows, cols, 2) one set per pose, for each
        pose (N, 3), as map pixels (N*rows, cols, 2)."""
        rows, cols = points.shape[-3:-1]
        out = np.empty((len(poses), rows, cols, 2), np.float32)
        for i, affine in enumerate(self.map_transforms(poses)):
            cv2.transform(points if points.ndim == 3 else points[i], affine, dst=out[i])
        return out.reshape(len(poses) * rows, cols, 2)

    def classes_at(self, points: np.ndarray, poses: np.ndarray, class_map: np.ndarray | None = None) -> np.ndarray:
        """Class (N, rows, cols) of robot-frame points (rows, cols, 2) for each pose, read from
        ``class_map`` (this track's by default); off the map is WALL."""
        class_map = self.class_map if class_map is None else class_map
        classes = cv2.remap(class_map, self._pixels(points, poses), None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=WALL)
        return classes.reshape(len(poses), *points.shape[-3:-1])

    def distances_at(self, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Signed distance (bilinear), (N, rows, cols), of robot-frame points for each pose; -1 off the map."""
        values = cv2.remap(self.signed_distance, self._pixels(points, poses), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        return values.reshape(len(poses), *points.shape[:2])

    def clearance(self, x: float, y: float) -> float:
        """Metres from a world point to the nearest wall (negative inside a wall)."""
        n = self.signed_distance.shape[0]
        col, row = int(x / self.resolution), int(y / self.resolution)
        if not (0 <= row < n and 0 <= col < n):
            return -1.0
        return float(self.signed_distance[row, col])

    def classes(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Class of world points (any shape)."""
        points = np.stack([np.asarray(x, np.float32), np.asarray(y, np.float32)], axis=-1)
        shape = points.shape[:-1]
        return self.classes_at(points.reshape(1, -1, 2), np.zeros((1, 3))).reshape(shape)

    def nearest_index(self, x: np.ndarray, y: np.ndarray, around: np.ndarray | None = None, window: int = 20) -> np.ndarray:
        """Index of the nearest centre-line point; with ``around``, only within ``window`` points of it.

        Searching near the last known index keeps the crossing of the 8 from swapping branches.
        """
        if around is None:
            d2 = (self.centerline[None, :, 0] - x[:, None]) ** 2 + (self.centerline[None, :, 1] - y[:, None]) ** 2
            return np.argmin(d2, axis=1)
        m = len(self.centerline)
        candidates = (around[:, None] + _offsets(window)) % m
        points = self.centerline[candidates]
        d2 = (points[..., 0] - x[:, None]) ** 2 + (points[..., 1] - y[:, None]) ** 2
        return candidates[np.arange(len(x)), np.argmin(d2, axis=1)]


@lru_cache(maxsize=4)
def _offsets(window: int) -> np.ndarray:
    offsets = np.arange(-window, window + 1)
    offsets.setflags(write=False)
    return offsets


def _centred(points: np.ndarray, arena: float) -> np.ndarray:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return points - (lo + hi) / 2 + arena / 2


def _resample(points: np.ndarray) -> np.ndarray:
    """Points evenly SAMPLE_SPACING_M apart along the closed loop."""
    closed = np.vstack([points, points[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(round(s[-1] / SAMPLE_SPACING_M))
    targets = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])], axis=1)


def _fill(image: np.ndarray, ring: np.ndarray, value: int, res: float) -> None:
    shift = 4
    pts = np.round((ring / res - 0.5) * (1 << shift)).astype(np.int32)
    cv2.fillPoly(image, [pts], value, lineType=cv2.LINE_8, shift=shift)


@lru_cache(maxsize=72)
def centre_line(config: TrackConfig) -> np.ndarray:
    """The track's closed centre line, (M, 2) points SAMPLE_SPACING_M apart (numpy alone)."""
    if config.name == RANDOM:
        if config.seed < 0:
            from robot_bridge.tomlconfig import ConfigError

            raise ConfigError("track: a random road is one seed's (random:SEED); 'random' alone is a new road every episode, for an env")
        shape = random_road(config.seed, config.arena_m, config.road_width_m)
    else:
        shape = TRACKS[config.name]()
    centerline = _resample(_centred(shape, config.arena_m))
    centerline.setflags(write=False)
    return centerline


def _arc_lengths(centerline: np.ndarray) -> np.ndarray:
    closed = np.vstack([centerline, centerline[:1]])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])


def track_length(config: TrackConfig) -> float:
    """Metres once round the centre line, without building the track's geometry and maps."""
    return float(_arc_lengths(centre_line(config))[-1])


@lru_cache(maxsize=72)  # the tracks of a run and, for random roads, its pool of them
def build_track(config: TrackConfig) -> Track:
    """Geometry (shapely) and raster maps (OpenCV) for ``config``; cached, tracks are immutable."""
    import shapely
    from shapely.geometry import LineString, Polygon

    centerline = centre_line(config)
    closed = np.vstack([centerline, centerline[:1]])
    arc_length = _arc_lengths(centerline)
    length = float(arc_length[-1])
    arc_length = arc_length[:-1]
    ahead = np.roll(centerline, -1, axis=0) - np.roll(centerline, 1, axis=0)
    tangent_angle = np.arctan2(ahead[:, 1], ahead[:, 0])

    arena = shapely.box(0.0, 0.0, config.arena_m, config.arena_m)
    road = LineString(closed).buffer(config.road_width_m / 2, quad_segs=32).intersection(arena)
    if not isinstance(road, Polygon):
        raise ValueError(f"track {config.name!r}: the road is not one connected region")
    if config.name == RANDOM:  # walls of fewer segments (within 2 mm): a pool of roads builds fast
        road = road.simplify(0.002)
    walls = (np.asarray(road.exterior.coords), *(np.asarray(r.coords) for r in road.interiors))

    n = int(round(config.arena_m / config.map_resolution_m))
    res = config.map_resolution_m
    road_mask = np.zeros((n, n), np.uint8)
    _fill(road_mask, walls[0], 1, res)
    for hole in walls[1:]:
        _fill(road_mask, hole, 0, res)
    line_image = np.full((n, n), 255, np.uint8)
    pts = np.round((closed / res - 0.5) * 16).astype(np.int32)
    cv2.polylines(line_image, [pts], False, 0, thickness=1, lineType=cv2.LINE_8, shift=4)
    to_line = cv2.distanceTransform(line_image, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
    class_map = np.where(road_mask > 0, np.where(to_line <= config.line_width_m / 2, LINE, FLOOR), WALL).astype(np.uint8)
    # Distances between cell centres, less half a cell, approximate the distance to the edge itself.
    to_wall = cv2.distanceTransform(road_mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    to_road = cv2.distanceTransform(1 - road_mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    signed = (np.where(road_mask > 0, to_wall - 0.5, 0.5 - to_road) * res).astype(np.float32)
    for array in (centerline, arc_length, tangent_angle, class_map, signed):
        array.setflags(write=False)
    return Track(config, centerline, arc_length, length, tangent_angle, road, walls, class_map, signed)
