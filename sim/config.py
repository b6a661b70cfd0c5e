"""The simulator's configuration: arena, robot, sensors, cameras, reward, noise."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from robot_bridge.actions import ACTION_NAMES, MotionConfig
from robot_bridge.config import DriveConfig
from robot_bridge.tomlconfig import ConfigError, check, check_positive


@dataclass(frozen=True)
class TrackConfig:
    """Which track, and the road around its centre line."""

    name: str = "figure8"  # or "oval", or "random": a seeded random road
    arena_m: float = 3.0
    road_width_m: float = 0.60
    line_width_m: float = 0.03
    wall_height_m: float = 0.30
    map_resolution_m: float = 0.005
    seed: int = -1  # the random road's seed; -1: a new road every episode, from a pool of random_roads
    random_roads: int = 32  # roads in the pool that episodes draw from (each built once: 1.8 MB, 20 ms)
    random_width_m: tuple[float, float] = (0.55, 0.70)  # each pooled road's width is drawn from this range
    random_fraction: float = 0.0  # for a named track: the share of episodes on a pooled random road instead

    def validate(self, path: str) -> None:
        from sim.track import RANDOM, TRACKS

        known = ", ".join(sorted([*TRACKS, RANDOM]))
        check(self.name in TRACKS or self.name == RANDOM, f"{path}.name", f"unknown track {self.name!r} (known: {known})")
        check(self.random_roads >= 1, f"{path}.random_roads", f"must be at least 1, got {self.random_roads}")
        low, high = self.random_width_m
        check(0.3 <= low <= high <= 1.0, f"{path}.random_width_m", f"must be a range within [0.3, 1.0] m, got [{low}, {high}]")
        check(0.0 <= self.random_fraction <= 1.0, f"{path}.random_fraction", f"must be in [0, 1], got {self.random_fraction}")
        check_positive(self, path, "arena_m", "road_width_m", "line_width_m", "wall_height_m", "map_resolution_m")
        check(self.line_width_m < self.road_width_m, f"{path}.line_width_m", "must be narrower than the road")
        check(self.map_resolution_m <= 0.02, f"{path}.map_resolution_m", "must be at most 0.02 m to draw the line")


@dataclass(frozen=True)
class RobotConfig:
    """The paper's Table 1: a 16 cm body, 12 cm tall, on 5 cm wheels."""

    body_radius_m: float = 0.08
    body_height_m: float = 0.12
    wheel_radius_m: float = 0.025
    wheel_base_m: float = 0.13
    max_substep_m: float = 0.025

    def validate(self, path: str) -> None:
        check_positive(self, path, "body_radius_m", "body_height_m", "wheel_radius_m", "wheel_base_m", "max_substep_m")
        check(self.wheel_base_m <= 2 * self.body_radius_m, f"{path}.wheel_base_m", "must fit inside the body")
        check(self.max_substep_m <= self.body_radius_m, f"{path}.max_substep_m", "must not exceed the body radius, or walls could be tunnelled")


@dataclass(frozen=True)
class RangeConfig:
    """Range sensors on the body's edge, evenly spaced, the first one pointing forward."""

    count: int = 8
    min_m: float = 0.01
    max_m: float = 0.70

    def validate(self, path: str) -> None:
        check(1 <= self.count <= 360, f"{path}.count", f"must be 1 to 360 (a sensor a degree), got {self.count}")
        check(self.min_m >= 0, f"{path}.min_m", f"must be zero or positive, got {self.min_m}")
        check(self.max_m > self.min_m, f"{path}.max_m", f"must be greater than min_m ({self.min_m}), got {self.max_m}")


@dataclass(frozen=True)
class CameraConfig:
    """A camera on a mast above the robot (REP 103 axes: x forward, y left, z up).

    It sits ``height_m`` above the floor and ``forward_m`` ahead of the robot's centre, pitched
    down by ``pitch_deg``, turned left by ``yaw_deg`` and rolled by ``roll_deg`` about its
    optical axis. Its lens is an ideal pinhole of ``hfov_deg``, or the calibrated one of
    ``fx, fy, cx, cy`` and plumb_bob ``distortion`` at the capture size; ``calibration`` names a
    CameraInfo YAML (``dqnbot calibrate-camera`` writes one) whose values are copied into those
    fields, so a run's config.json stands on its own. It captures ``capture_width`` x
    ``capture_height`` pixels (0: the observation size), shrunk to ``width`` x ``height`` with
    INTER_AREA, as the robot bridge shrinks real frames.
    """

    name: str = "front"
    yaw_deg: float = 0.0
    height_m: float = 0.20
    forward_m: float = 0.0
    pitch_deg: float = 30.0
    roll_deg: float = 0.0
    hfov_deg: float = 70.0
    width: int = 50
    height: int = 30
    capture_width: int = 0
    capture_height: int = 0
    fx: float = 0.0  # 0: from hfov_deg
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    distortion: tuple[float, ...] = ()  # k1, k2, t1, t2, k3
    calibration: str = ""

    def __post_init__(self) -> None:
        if not self.calibration:
            return
        from sim.calibration import CalibrationError, read_calibration

        try:
            c = read_calibration(self.calibration)
        except CalibrationError as error:
            raise ConfigError(f"calibration: {error}") from None
        for name, value in (("capture_width", c.width), ("capture_height", c.height), ("fx", c.fx), ("fy", c.fy),
                            ("cx", c.cx), ("cy", c.cy), ("distortion", c.distortion), ("calibration", "")):  # fmt: skip
            object.__setattr__(self, name, value)

    def validate(self, path: str) -> None:
        check(bool(self.name), f"{path}.name", "must not be empty")
        check(0 < self.hfov_deg < 170, f"{path}.hfov_deg", f"must be in (0, 170), got {self.hfov_deg}")
        check(-90 < self.pitch_deg < 90, f"{path}.pitch_deg", f"must be in (-90, 90), got {self.pitch_deg}")
        check(-45 <= self.roll_deg <= 45, f"{path}.roll_deg", f"must be in [-45, 45], got {self.roll_deg}")
        check(self.height_m > 0, f"{path}.height_m", f"must be positive, got {self.height_m}")
        check(self.width >= 1, f"{path}.width", f"must be at least 1, got {self.width}")
        check(self.height >= 1, f"{path}.height", f"must be at least 1, got {self.height}")
        check((self.capture_width == 0) == (self.capture_height == 0), f"{path}.capture_width", "set both capture_width and capture_height, or neither")
        check(self.capture_width >= 0 and self.capture_height >= 0, f"{path}.capture_width", "capture sizes must be zero (the observation size) or positive")
        check((self.fx > 0) == (self.fy > 0) and self.fx >= 0, f"{path}.fx", "set both focal lengths fx and fy (pixels), or neither")
        check(len(self.distortion) in (0, 4, 5), f"{path}.distortion", f"plumb_bob takes 4 or 5 coefficients, got {len(self.distortion)}")

    @property
    def capture_size(self) -> tuple[int, int]:
        """(width, height) of the rendered frame, before it is shrunk to the observation."""
        return (self.capture_width, self.capture_height) if self.capture_width else (self.width, self.height)

    def intrinsics(self):
        """The lens at the capture size: calibrated, or the ideal pinhole of hfov_deg."""
        from sim.calibration import Intrinsics

        w, h = self.capture_size
        if self.fx <= 0:
            return Intrinsics.from_hfov(w, h, self.hfov_deg)
        return Intrinsics(w, h, self.fx, self.fy, self.cx, self.cy, tuple(self.distortion) + (0.0,) * (5 - len(self.distortion)))


def _rgb(path: str, value: tuple[int, int, int]) -> None:
    check(all(0 <= c <= 255 for c in value), path, f"each of R, G, B must be in [0, 255], got {list(value)}")


@dataclass(frozen=True)
class AppearanceConfig:
    """What the camera sees: each surface's colour (RGB, 0-255) and an optional floor texture.

    ``texture`` is the contrast (gray levels either side of the floor colour) of a seeded
    pattern of blotches about ``texture_scale_m`` across, as a concrete or wooden floor has."""

    wall_rgb: tuple[int, int, int] = (0, 0, 0)
    floor_rgb: tuple[int, int, int] = (128, 128, 128)
    line_rgb: tuple[int, int, int] = (255, 255, 255)
    body_rgb: tuple[int, int, int] = (64, 64, 64)
    sky_rgb: tuple[int, int, int] = (190, 210, 235)  # only seen by rays that rise over the walls
    texture: float = 0.0
    texture_scale_m: float = 0.05
    texture_seed: int = 0

    def validate(self, path: str) -> None:
        for name in ("wall_rgb", "floor_rgb", "line_rgb", "body_rgb", "sky_rgb"):
            _rgb(f"{path}.{name}", getattr(self, name))
        check(0 <= self.texture <= 128, f"{path}.texture", f"must be in [0, 128], got {self.texture}")
        check(self.texture_scale_m > 0, f"{path}.texture_scale_m", f"must be positive, got {self.texture_scale_m}")


@dataclass(frozen=True)
class ExposureConfig:
    """The camera's auto exposure, which a Raspberry Pi camera runs unless it is locked: after
    each frame the exposure moves ``speed`` of the way (of its logarithm) towards the one that
    brings the frame's mean luma to ``target_gray``, within ``min_gain``..``max_gain`` of the
    nominal exposure. A frame of dark walls is exposed longer than one of bright floor, and
    more light is met with a shorter exposure, until the limits; each episode starts with the
    exposure settled for its light. ``speed = 0`` locks the exposure at the nominal one, as in
    the paper's world."""

    speed: float = 0.0
    target_gray: float = 100.0  # the paper's world averages about 100 while the robot drives
    min_gain: float = 0.125
    max_gain: float = 8.0

    def validate(self, path: str) -> None:
        check(0.0 <= self.speed <= 1.0, f"{path}.speed", f"must be in [0, 1] (0: exposure locked), got {self.speed}")
        check(0.0 < self.target_gray < 255.0, f"{path}.target_gray", f"must be a gray level in (0, 255), got {self.target_gray}")
        check(0.0 < self.min_gain <= 1.0 <= self.max_gain, f"{path}.min_gain",
              f"the gain limits must hold the nominal exposure: 0 < min_gain <= 1 <= max_gain, got {self.min_gain}, {self.max_gain}")  # fmt: skip


@dataclass(frozen=True)
class RewardConfig:
    """The paper's reward, plus an optional payment per metre of progress along the road."""

    far: float = 10.0
    backward: float = -1.0
    collision: float = -20.0
    otherwise: float = 0.0
    far_distance_m: float = 0.15
    progress_per_m: float = 0.0

    def validate(self, path: str) -> None:
        check(self.far_distance_m > 0, f"{path}.far_distance_m", f"must be positive, got {self.far_distance_m}")


@dataclass(frozen=True)
class NoiseConfig:
    """Optional noise, off by default: wheel speed scale, range and pixel gaussians."""

    wheel_speed_std: float = 0.0
    range_std_m: float = 0.0
    pixel_std: float = 0.0

    def validate(self, path: str) -> None:
        check_positive(self, path, "wheel_speed_std", "range_std_m", "pixel_std", zero_ok=True)


@dataclass(frozen=True)
class RestartConfig:
    """Where an episode starts: on the centre line, facing along it, far from the walls."""

    lateral_m: float = 0.05
    heading_deg: float = 15.0
    min_clearance_m: float = 0.20

    def validate(self, path: str) -> None:
        check(self.lateral_m >= 0, f"{path}.lateral_m", f"must be zero or positive, got {self.lateral_m}")
        check(self.heading_deg >= 0, f"{path}.heading_deg", f"must be zero or positive, got {self.heading_deg}")


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges drawn per episode; ``(x, x)`` is a constant, the identity (the defaults) is off."""

    # what the camera's exposure and lens do to the image
    brightness: tuple[float, float] = (1.0, 1.0)  # gain on every pixel
    contrast: tuple[float, float] = (1.0, 1.0)  # gain on each pixel's distance from mid-gray
    gamma: tuple[float, float] = (1.0, 1.0)  # out = 255 (in / 255) ** gamma
    channel_gain: tuple[float, float] = (1.0, 1.0)  # each of R, G, B on its own: white balance
    exposure_speed: tuple[float, float] = (0.0, 0.0)  # added to [sim.exposure] speed (0: locked), within [0, 1]
    noise_std: tuple[float, float] = (0.0, 0.0)  # gray levels; fresh noise every frame
    blur_px: tuple[float, float] = (0.0, 0.0)  # gaussian sigma in observation pixels
    vignette: tuple[float, float] = (0.0, 0.0)  # fraction of light lost in the image's corners
    # what the world looks like
    colour_shift: tuple[float, float] = (0.0, 0.0)  # each surface's R, G, B moved by up to this many levels
    texture: tuple[float, float] = (0.0, 0.0)  # contrast of a floor pattern, gray levels either side
    # how the camera is mounted: added to each camera's configured pose
    camera_height_m: tuple[float, float] = (0.0, 0.0)
    camera_forward_m: tuple[float, float] = (0.0, 0.0)
    camera_pitch_deg: tuple[float, float] = (0.0, 0.0)
    camera_yaw_deg: tuple[float, float] = (0.0, 0.0)
    camera_roll_deg: tuple[float, float] = (0.0, 0.0)
    hfov_scale: tuple[float, float] = (1.0, 1.0)
    # how the motors, the link and the sensors behave
    wheel_gain: tuple[float, float] = (1.0, 1.0)  # each wheel's speed multiplier
    wheel_bias_m_s: tuple[float, float] = (0.0, 0.0)  # each wheel's offset while it turns
    action_delay_steps: tuple[int, int] = (0, 0)  # control periods between a command and its effect
    latency_s: tuple[float, float] = (0.0, 0.0)  # within a period, how long the wheels keep to the command before (at most a period)
    frame_repeat: tuple[float, float] = (0.0, 0.0)  # probability that a step delivers the previous frame again
    range_noise_m: tuple[float, float] = (0.0, 0.0)
    range_dropout: tuple[float, float] = (0.0, 0.0)  # probability that a beam reads nothing
    # each parameter's chance, per episode, of being drawn from its range rather than left at its identity
    chance: float = 1.0

    LIMITS = {  # what each range may span: beyond, the simulated robot would be a different robot
        "brightness": (0.05, 10.0), "contrast": (0.0, 5.0), "gamma": (0.1, 10.0), "channel_gain": (0.0, 5.0),
        "exposure_speed": (0.0, 1.0), "noise_std": (0.0, 128.0), "blur_px": (0.0, 10.0), "vignette": (0.0, 1.0), "colour_shift": (0.0, 255.0),
        "texture": (0.0, 128.0), "camera_height_m": (-1.0, 1.0), "camera_forward_m": (-0.5, 0.5),
        "camera_pitch_deg": (-60.0, 60.0), "camera_yaw_deg": (-90.0, 90.0), "camera_roll_deg": (-45.0, 45.0),
        "hfov_scale": (0.2, 2.0), "wheel_gain": (0.0, 3.0), "wheel_bias_m_s": (-0.5, 0.5),
        "action_delay_steps": (0, 10), "latency_s": (0.0, 1.0), "frame_repeat": (0.0, 1.0), "range_noise_m": (0.0, 1.0), "range_dropout": (0.0, 1.0),
    }  # fmt: skip

    def validate(self, path: str) -> None:
        for name, (lowest, highest) in self.LIMITS.items():
            low, high = getattr(self, name)
            check(low <= high, f"{path}.{name}", f"the range's low end must not exceed its high end, got [{low}, {high}]")
            check(lowest <= low and high <= highest, f"{path}.{name}", f"must lie within [{lowest}, {highest}], got [{low}, {high}]")
        check(0.0 <= self.chance <= 1.0, f"{path}.chance", f"must be in [0, 1], got {self.chance}")

    @property
    def enabled(self) -> bool:
        return self.chance > 0 and any(getattr(self, name) != getattr(RandomizationConfig, name) for name in self.LIMITS)

    @property
    def moves_cameras(self) -> bool:
        return any(getattr(self, name) != getattr(RandomizationConfig, name) for name in CAMERA_KEYS)

    def narrowed(self, scale: float) -> RandomizationConfig:
        """Every range shrunk towards its identity by ``scale`` (1: as configured, 0: off)."""
        if scale >= 1.0:
            return self
        out = {}
        for name in self.LIMITS:
            identity = getattr(RandomizationConfig, name)[0]
            low, high = getattr(self, name)
            out[name] = (identity + scale * (low - identity), identity + scale * (high - identity))
            if name == "action_delay_steps":
                out[name] = (int(math.floor(out[name][0])), int(math.floor(out[name][1])))
        return RandomizationConfig(**out, chance=self.chance)


CAMERA_KEYS = ("camera_height_m", "camera_forward_m", "camera_pitch_deg", "camera_yaw_deg", "camera_roll_deg", "hfov_scale")


@dataclass(frozen=True)
class SimConfig:
    track: TrackConfig = field(default_factory=TrackConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)  # the robot's limits: robot.toml's [drive] table
    ranges: RangeConfig = field(default_factory=RangeConfig)
    cameras: tuple[CameraConfig, ...] = (CameraConfig(),)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    exposure: ExposureConfig = field(default_factory=ExposureConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    restart: RestartConfig = field(default_factory=RestartConfig)
    max_episode_steps: int = 2000

    def validate(self, path: str) -> None:
        check(len(self.cameras) >= 1, f"{path}.cameras", "needs at least one camera")
        names = [c.name for c in self.cameras]
        check(len(set(names)) == len(names), f"{path}.cameras", f"names must be unique, got {names}")
        sizes = {(c.height) for c in self.cameras}
        check(len(sizes) == 1, f"{path}.cameras", "all cameras must have the same height in pixels")
        check(self.max_episode_steps >= 1, f"{path}.max_episode_steps", f"must be at least 1, got {self.max_episode_steps}")
        check(
            self.drive.wheel_base_m == self.robot.wheel_base_m,
            f"{path}.drive.wheel_base_m",
            f"must equal {path}.robot.wheel_base_m ({self.robot.wheel_base_m}): one robot, one wheel base",
        )
        self._check_actions_within_limits(path)
        check(
            self.randomization.latency_s[1] <= self.motion.period_s,
            f"{path}.randomization.latency_s",
            f"must not exceed one control period ({path}.motion.period_s = {self.motion.period_s} s), got {list(self.randomization.latency_s)}; "
            "a longer latency is whole periods of action_delay_steps plus the rest here",
        )
        check(
            self.restart.min_clearance_m > self.robot.body_radius_m,
            f"{path}.restart.min_clearance_m",
            "must exceed the body radius, or restarts would touch a wall",
        )

    def _check_actions_within_limits(self, path: str) -> None:
        """A primitive the robot would clamp would not mean what the motion table says."""
        from robot_bridge.kinematics import twist_to_wheels, wheels_to_twist

        for name, (linear, angular) in zip(ACTION_NAMES, self.motion.table()):
            clamped_linear, clamped_angular = wheels_to_twist(*twist_to_wheels(linear, angular, self.drive), self.drive)
            check(
                abs(clamped_linear - linear) < 1e-9 and abs(clamped_angular - angular) < 1e-9,
                f"{path}.motion",
                f"action {name} ({linear:.3f} m/s, {angular:.3f} rad/s) exceeds the robot's limits in {path}.drive "
                f"(max_linear_m_s {self.drive.max_linear_m_s}, max_angular_rad_s {self.drive.max_angular_rad_s}, "
                f"full_duty_speed_m_s {self.drive.full_duty_speed_m_s})",
            )

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """(H, W, 3) of the observation image: the cameras side by side, left to right as listed."""
        return (self.cameras[0].height, sum(c.width for c in self.cameras), 3)


def drive_overrides(drive: DriveConfig) -> dict:
    """The [sim] overrides that give the simulated robot a real one's limits and wheels: robot.toml's [drive]."""
    from robot_bridge.tomlconfig import to_dict

    return {"drive": to_dict(drive), "robot": {"wheel_base_m": drive.wheel_base_m, "wheel_radius_m": drive.wheel_radius_m}}
