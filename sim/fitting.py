"""The simulator fitted to a robot: its floor, line and wall colours and its camera's mount,
from frames that camera took at known poses on the real track.

For a candidate mount the simulator renders each frame's classes (wall, floor, line, the
robot's body, sky) from its pose; each class's colour is then the mean of the real pixels it
covers, and what is left, the real pixels' spread about their class's colour (RMS, in levels
of 0-255), is the mount's error. A pattern search (Hooke and Jeeves's), started again from
jumps either way of each value, moves the mount to lower it, so the colours need no first guess and the mount only a rough one:
the configured one, within a few centimetres and degrees.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from robot_bridge.errors import UserError
from sim.camera import BODY, NUM_CLASSES, SKY, TEXTURE_OFFSETS, Camera, CameraRig
from sim.config import CameraConfig, SimConfig
from sim.core import LUMA
from sim.track import FLOOR, LINE, WALL, build_track


class FitError(UserError, ValueError):
    """Frames, poses or a choice of values that a fit cannot use; the message says why."""


@dataclass(frozen=True)
class MountValue:
    field: str  # of CameraConfig
    first_step: float  # the search's first step
    tolerance: float  # it stops when every step is below its tolerance
    reach: float  # at most this far from the configured value


# What can be fitted, by the name ``--fit`` takes.
MOUNT_VALUES = {
    "height": MountValue("height_m", 0.01, 0.0005, 0.10),
    "forward": MountValue("forward_m", 0.01, 0.0005, 0.10),
    "pitch": MountValue("pitch_deg", 2.0, 0.05, 20.0),
    "yaw": MountValue("yaw_deg", 2.0, 0.05, 20.0),
    "roll": MountValue("roll_deg", 2.0, 0.05, 20.0),
    "hfov": MountValue("hfov_deg", 3.0, 0.05, 25.0),
}
LATE_VALUES = ("forward", "hfov")
HOP = 2.0  # first steps, either way of each value, that the search starts again from
DEFAULT_FIT = ("height", "pitch", "yaw", "roll")  # and hfov where the lens is not calibrated: its field of view is a guess
COLOUR_FIELDS = {WALL: "wall_rgb", FLOOR: "floor_rgb", LINE: "line_rgb", BODY: "body_rgb", SKY: "sky_rgb"}
MIN_SHARE = 0.005  # a class seen in fewer of the pixels keeps its configured colour
MIN_INTERIOR = 20  # pixels away from a class's edges to take its colour from
WORKING_WIDTH = 160  # the fit's rendering width: 0.44 deg a pixel for a 70 deg lens
TEXTURE_RMS = float(np.sqrt(np.mean(TEXTURE_OFFSETS**2)))  # a texture's RMS per unit of its contrast


@dataclass(frozen=True)
class WorldFit:
    """What ``fit_world`` found, and how well the frames fit it."""

    mount: dict[str, float]  # the fitted CameraConfig fields
    colours: dict[str, tuple[int, int, int]]  # the AppearanceConfig colours of the classes the frames show
    shares: dict[str, float]  # each of those classes' share of the frames' pixels
    rms_before: float  # levels: the configured mount, each class at its mean colour
    rms_after: float  # the fitted mount
    mean_gray: float  # the frames' mean luma: an auto exposure's target_gray
    floor_spread: float  # RMS of the floor's gray levels about their mean: its pattern, and the camera's noise
    floor_grays: tuple[float, ...]  # each frame's mean gray over its floor
    evaluations: int  # renders of every frame the search made


def working_camera(camera: CameraConfig, frame_size: tuple[int, int], max_width: int = WORKING_WIDTH) -> CameraConfig:
    """``camera`` rendering at most ``max_width`` pixels wide (the frames' width if smaller), its
    lens scaled to match; refuses frames whose shape is not the camera's capture shape."""
    capture_w, capture_h = camera.capture_size
    frame_w, frame_h = frame_size
    if abs(frame_w * capture_h - frame_h * capture_w) > 0.01 * frame_h * capture_w:
        raise FitError(
            f"the frames are {frame_w}x{frame_h} but the camera captures {capture_w}x{capture_h}, another shape: set "
            f"capture_width = {frame_w} and capture_height = {frame_h} in [[sim.cameras]] (the bridge shrinks the frames to "
            f"{camera.width}x{camera.height}), or use frames of the capture shape"
        )
    width = min(max_width, frame_w)
    height = max(1, round(width * capture_h / capture_w))
    if camera.fx <= 0:  # an ideal pinhole keeps its field of view at any size
        return dataclasses.replace(camera, capture_width=width, capture_height=height)
    sx, sy = width / capture_w, height / capture_h
    return dataclasses.replace(camera, capture_width=width, capture_height=height, fx=camera.fx * sx, fy=camera.fy * sy,
                               cx=(camera.cx + 0.5) * sx - 0.5, cy=(camera.cy + 0.5) * sy - 0.5)  # fmt: skip


class _Frames:
    """The real frames at the working size and their poses, and the spread of their pixels about
    the classes a camera sees from those poses."""

    def __init__(self, frames: list[np.ndarray], poses: np.ndarray, size: tuple[int, int]):
        self.poses = poses
        resized = [cv2.resize(f, size, interpolation=cv2.INTER_AREA if f.shape[1] >= size[0] else cv2.INTER_LINEAR) for f in frames]
        self.pixels = np.concatenate([r.reshape(-1, 3) for r in resized]).astype(np.float64)
        self.squares = float((self.pixels**2).sum())
        self.gray = self.pixels @ LUMA
        self.mean_gray = float(self.gray.mean())

    def spread(self, classes: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """RMS of the pixels about their class's mean colour, each class's mean colour and its pixel count."""
        flat = classes.ravel()
        counts = np.bincount(flat, minlength=NUM_CLASSES).astype(np.float64)
        sums = np.stack([np.bincount(flat, self.pixels[:, c], minlength=NUM_CLASSES) for c in range(3)], axis=1)
        means = sums / np.maximum(counts, 1.0)[:, None]
        residual = self.squares - float((counts[:, None] * means**2).sum())
        return math.sqrt(max(residual, 0.0) / self.pixels.size), means, counts

    def colours(self, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(NUM_CLASSES, 3) each class's mean colour away from its edges, where a blurred frame
        mixes it with its neighbours (over all its pixels where it has too few such), and
        (NUM_CLASSES,) the spread of its gray levels there (RMS)."""
        padded = np.pad(classes, ((0, 0), (1, 1), (1, 1)), mode="edge")
        interior = np.ones(classes.shape, bool)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            interior &= padded[:, dy : dy + classes.shape[1], dx : dx + classes.shape[2]] == classes
        flat, inner = classes.ravel(), interior.ravel()
        means, spreads = self.spread(classes)[1], np.zeros(NUM_CLASSES)
        for k in range(NUM_CLASSES):
            own = flat == k
            if np.count_nonzero(own & inner) >= MIN_INTERIOR:
                own &= inner
            if own.any():
                means[k], spreads[k] = self.pixels[own].mean(axis=0), self.gray[own].std()
        return means, spreads

    def floor_grays(self, classes: np.ndarray) -> list[float]:
        """Each frame's mean gray level over its floor: they differ where the exposure changed between frames."""
        gray = self.gray.reshape(classes.shape)
        return [float(g[c == FLOOR].mean()) if (c == FLOOR).any() else math.nan for g, c in zip(gray, classes)]


def fit_world(config: SimConfig, frames: list[np.ndarray], poses: np.ndarray, fit: tuple[str, ...] | None = None) -> WorldFit:
    """Fit ``config``'s camera mount (the values named in ``fit``, of MOUNT_VALUES; by default
    DEFAULT_FIT) and colours to RGB ``frames`` (H, W, 3 uint8, all one size) taken at ``poses``
    (N, 3: x m, y m, heading rad) on ``config``'s track."""
    if len(config.cameras) != 1:
        raise FitError(f"a fit is for one camera; this config has {len(config.cameras)}")
    camera = config.cameras[0]
    if fit is None:
        fit = DEFAULT_FIT + (("hfov",) if camera.fx <= 0 else ())
    if not frames or len(frames) != len(poses):
        raise FitError(f"one pose per frame: got {len(frames)} frames and {len(poses)} poses")
    unknown = [name for name in fit if name not in MOUNT_VALUES]
    if unknown:
        raise FitError(f"cannot fit {', '.join(unknown)}: choose from {', '.join(MOUNT_VALUES)}")
    if "hfov" in fit and camera.fx > 0:
        raise FitError("the camera's lens is calibrated (fx, fy): its field of view is not fitted; leave hfov out")
    shapes = {f.shape for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
        raise FitError(f"the frames must be RGB images of one size, got shapes {sorted(shapes)}")
    track = build_track(config.track)
    for x, y, _ in poses:
        if track.clearance(x, y) < config.robot.body_radius_m:
            raise FitError(f"pose {x:g}, {y:g}: the robot does not fit on the road there (the arena is {config.track.arena_m} m square)")
    h, w = frames[0].shape[:2]
    working = working_camera(camera, (w, h))
    real = _Frames(frames, np.asarray(poses, np.float64), working.capture_size)
    start = {MOUNT_VALUES[name].field: float(getattr(camera, MOUNT_VALUES[name].field)) for name in fit}
    limits = {MOUNT_VALUES[name].field: _limits(MOUNT_VALUES[name], start[MOUNT_VALUES[name].field]) for name in fit}
    evaluations = 0

    def classes(mount: dict[str, float]) -> np.ndarray:
        nonlocal evaluations
        evaluations += 1
        return Camera(dataclasses.replace(working, **mount), config.robot, track).render(real.poses)

    def error(mount: dict[str, float]) -> float:
        return real.spread(classes(mount))[0]

    rms_before = error(start)
    mount = _fit_mount(error, start, fit, limits, rms_before)
    fitted = classes(mount)
    rms_after, _, counts = real.spread(fitted)
    means, spreads = real.colours(fitted)
    shares = counts / counts.sum()
    seen = [k for k in COLOUR_FIELDS if shares[k] >= MIN_SHARE]
    return WorldFit(
        mount={k: round(v, 4) for k, v in mount.items()},
        colours={COLOUR_FIELDS[k]: tuple(int(c) for c in np.clip(np.rint(means[k]), 0, 255)) for k in seen},
        shares={COLOUR_FIELDS[k]: float(shares[k]) for k in seen},
        rms_before=rms_before,
        rms_after=rms_after,
        mean_gray=real.mean_gray,
        floor_spread=float(spreads[FLOOR]),
        floor_grays=tuple(real.floor_grays(fitted)),
        evaluations=evaluations,
    )


def _limits(value: MountValue, start: float) -> tuple[float, float]:
    low, high = start - value.reach, start + value.reach
    valid = {"height_m": (0.01, math.inf), "pitch_deg": (-89.0, 89.0), "roll_deg": (-45.0, 45.0), "hfov_deg": (1.0, 169.0)}
    floor, ceiling = valid.get(value.field, (-math.inf, math.inf))
    return max(low, floor), min(high, ceiling)


def _fit_mount(error, start: dict[str, float], fit: tuple[str, ...], limits: dict[str, tuple[float, float]], value: float) -> dict[str, float]:
    """The mount, from ``start`` (whose error is ``value``), that lowers ``error`` most."""
    values = {MOUNT_VALUES[n].field: MOUNT_VALUES[n] for n in fit}
    # The field of view and the forward offset trade against the angles and the height: they
    # join the search once those are close.
    first = {MOUNT_VALUES[n].field: MOUNT_VALUES[n] for n in fit if n not in LATE_VALUES}
    mount = start
    for stage in (first, values) if first and len(first) < len(values) else (values,):
        mount, value = _pattern_search(error, mount, stage, limits, value)
    # Out of the search's traps (a pitch and a height that make up for a field of view, say):
    # search again from HOP first steps either way of each value, and keep where that lands lower.
    hopped = True
    while hopped:
        hopped = False
        for k, v in values.items():
            for sign in (1.0, -1.0):
                jump = {**mount, k: min(max(mount[k] + sign * HOP * v.first_step, limits[k][0]), limits[k][1])}
                landed, landed_value = _pattern_search(error, jump, values, limits, error(jump))
                if landed_value < value:
                    mount, value, hopped = landed, landed_value, True
    return mount


def _pattern_search(error, start: dict[str, float], values: dict[str, MountValue], limits: dict[str, tuple[float, float]],
                    value: float) -> tuple[dict[str, float], float]:  # fmt: skip
    """Hooke and Jeeves's pattern search for the values that lower ``error``: explore each value
    a step either way, then, while that helped, jump on in the direction it went; halve the steps
    when nothing helps, until each is below its tolerance. It starts over from its result with
    the first steps until that finds nothing better (the error is flat between pixel edges and
    height, pitch and forward trade against each other, which traps a single descent)."""

    def clipped(point: dict[str, float]) -> dict[str, float]:
        return {k: min(max(v, limits[k][0]), limits[k][1]) for k, v in point.items()}

    def explore(point: dict[str, float], point_value: float, steps: dict[str, float]) -> tuple[dict[str, float], float]:
        for k, step in steps.items():
            for sign in (1.0, -1.0):
                trial = clipped({**point, k: point[k] + sign * step})
                if trial[k] != point[k] and (trial_value := error(trial)) < point_value:
                    point, point_value = trial, trial_value
                    break
        return point, point_value

    base = dict(start)
    while True:
        started_at = value
        steps = {k: v.first_step for k, v in values.items()}
        while any(steps[k] >= values[k].tolerance for k in steps):
            point, point_value = explore(base, value, steps)
            if point_value >= value:
                steps = {k: s / 2 for k, s in steps.items()}
                continue
            while point_value < value:
                jump = clipped({k: 2 * point[k] - base[k] for k in point})
                base, value = point, point_value
                point, point_value = explore(jump, error(jump), steps)
        if value >= started_at:
            return base, value


def apply_fit(data: dict, fit: WorldFit) -> dict:
    """A config file's data (as ``read_toml`` gives it, or {}) with the fit's colours and mount in
    its ``[sim.appearance]`` and first ``[[sim.cameras]]``; everything else as it was."""
    data = {**data}
    sim = {**data.get("sim", {})}
    sim["appearance"] = {**sim.get("appearance", {}), **{k: list(v) for k, v in fit.colours.items()}}
    cameras = [dict(c) for c in sim.get("cameras", [{}])]
    cameras[0].update(fit.mount)
    sim["cameras"] = cameras
    data["sim"] = sim
    return data


def simulated_frames(config: SimConfig, poses: np.ndarray, blur_px: float = 1.0, noise: float = 5.0, seed: int = 0) -> list[np.ndarray]:
    """What ``config``'s camera captures from ``poses`` (N, 3: x m, y m, heading rad), at its
    capture size, blurred by ``blur_px`` and with gaussian pixel noise of ``noise`` levels: frames
    of a known world, to try a fit on (the tests and bench/fit_world.py)."""
    track = build_track(config.track)
    rig = CameraRig(config.cameras, config.robot, track, config.appearance)
    rng = np.random.default_rng(seed)
    frames = []
    for rgb in rig.palette[rig.classes(np.asarray(poses, np.float64))]:
        taken = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), blur_px) + rng.normal(0.0, noise, rgb.shape)
        frames.append(np.clip(np.rint(taken), 0, 255).astype(np.uint8))
    return frames


def centre_line_poses(config: SimConfig, places) -> np.ndarray:
    """(N, 3) poses on the track's centre line at points ``places`` (indices), facing along it."""
    track = build_track(config.track)
    return np.array([[*track.centerline[k], track.tangent_angle[k]] for k in places])
