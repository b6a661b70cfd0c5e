"""The simulator's configuration: arena, robot, sensors, cameras, reward, noise."""

from __future__ import annotations

from dataclasses import dataclass, field

from robot_bridge.actions import ACTION_NAMES, MotionConfig
from robot_bridge.config import DriveConfig
from robot_bridge.tomlconfig import check, check_positive


@dataclass(frozen=True)
class TrackConfig:
    """Which track, and the road around its centre line."""

    name: str = "figure8"
    arena_m: float = 3.0
    road_width_m: float = 0.60
    line_width_m: float = 0.03
    wall_height_m: float = 0.30
    map_resolution_m: float = 0.005

    def validate(self, path: str) -> None:
        from sim.track import TRACKS

        check(self.name in TRACKS, f"{path}.name", f"unknown track {self.name!r} (known: {', '.join(sorted(TRACKS))})")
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
        check(self.count >= 1, f"{path}.count", f"must be at least 1, got {self.count}")
        check(self.min_m >= 0, f"{path}.min_m", f"must be zero or positive, got {self.min_m}")
        check(self.max_m > self.min_m, f"{path}.max_m", f"must be greater than min_m ({self.min_m}), got {self.max_m}")


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera on a mast above the robot, pitched down; yaw 0 looks forward."""

    name: str = "front"
    yaw_deg: float = 0.0
    height_m: float = 0.20
    forward_m: float = 0.0
    pitch_deg: float = 30.0
    hfov_deg: float = 70.0
    width: int = 50
    height: int = 30

    def validate(self, path: str) -> None:
        check(bool(self.name), f"{path}.name", "must not be empty")
        check(0 < self.hfov_deg < 170, f"{path}.hfov_deg", f"must be in (0, 170), got {self.hfov_deg}")
        check(-90 < self.pitch_deg < 90, f"{path}.pitch_deg", f"must be in (-90, 90), got {self.pitch_deg}")
        check(self.height_m > 0, f"{path}.height_m", f"must be positive, got {self.height_m}")
        check(self.width >= 1, f"{path}.width", f"must be at least 1, got {self.width}")
        check(self.height >= 1, f"{path}.height", f"must be at least 1, got {self.height}")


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
class SimConfig:
    track: TrackConfig = field(default_factory=TrackConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)  # the robot's limits: robot.toml's [drive] table
    ranges: RangeConfig = field(default_factory=RangeConfig)
    cameras: tuple[CameraConfig, ...] = (CameraConfig(),)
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
