"""The SITL world file: the simulated world (``[sim]``, as every other command reads it) and the
simulated robot's physics under the bridge's drivers (``[sitl]``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from robot_bridge.config import RobotConfig
from robot_bridge.tomlconfig import check, check_positive, from_dict, read_toml, replace, to_dict
from sim.config import SimConfig, drive_overrides


@dataclass(frozen=True)
class SitlConfig:
    """The motors, sensors and contacts of the simulated robot.

    The motor defaults are assumptions for docs/hardware.md's 6 V N20 gear motors on a 2S
    battery through a DRV8833, not measurements: a wheel does not turn below ``dead_band``
    duty (stiction), above it rolls at robot.toml's ``full_duty_speed_m_s`` times the duty
    (times its gain, plus its bias), and reaches a new speed with a first-order lag of
    ``motor_time_constant_s`` (small gear motors: 20-60 ms)."""

    physics_rate_hz: float = 200.0  # the world's own rate, independent of the bridge's period
    motor_time_constant_s: float = 0.04
    dead_band: float = 0.10
    left_gain: float = 1.0
    right_gain: float = 1.0
    left_bias_m_s: float = 0.0  # added to the wheel's speed while it turns
    right_bias_m_s: float = 0.0
    # How each motor is really mounted: true turns the wheel backward for a forward duty. Unset:
    # as robot.toml's invert_left / invert_right say, a robot wired as configured.
    left_mirrored: bool | None = None
    right_mirrored: bool | None = None
    ranging_time_s: float = 0.033  # each VL53L0X's measurement (its default timing budget)
    contact_hold_s: float = 0.5  # a robot that touched a wall stays there this long, then is put back on the road
    seed: int = 0  # the restarts' poses and the randomised worlds' draws

    def validate(self, path: str) -> None:
        check_positive(self, path, "physics_rate_hz", "motor_time_constant_s", "left_gain", "right_gain", "ranging_time_s", "contact_hold_s")
        check(0 <= self.dead_band < 1, f"{path}.dead_band", f"must be in [0, 1), got {self.dead_band}")


@dataclass(frozen=True)
class SitlWorld:
    sim: SimConfig = field(default_factory=SimConfig)
    sitl: SitlConfig = field(default_factory=SitlConfig)


def load_world(file: str | Path | None) -> SitlWorld:
    """A world file's ``[sim]`` and ``[sitl]`` tables (any other table is refused); defaults without a file."""
    return SitlWorld() if file is None else from_dict(SitlWorld, read_toml(file))


def world_for_robot(world: SimConfig, robot: RobotConfig) -> SimConfig:
    """The world as the robot meets it: its limits and wheel base, its camera's resolutions, its range sensors' reach."""
    check(len(world.cameras) == 1, "sim.cameras", f"the bridge drives one camera; the world has {len(world.cameras)}")
    camera, lens = robot.camera, world.cameras[0]
    check(lens.fx <= 0 or lens.capture_size == (camera.capture_width, camera.capture_height), "sim.cameras[0].fx",
          f"the world's lens is calibrated at {lens.capture_size[0]}x{lens.capture_size[1]}, robot.toml's camera captures at "
          f"{camera.capture_width}x{camera.capture_height}: set [camera] capture_width and capture_height to the calibration's")  # fmt: skip
    sizes = {"width": camera.width, "height": camera.height, "capture_width": camera.capture_width, "capture_height": camera.capture_height}
    return replace(world, {
        **drive_overrides(robot.drive),
        "ranges": {"count": len(robot.ranges.angles_deg), "min_m": robot.ranges.min_m, "max_m": robot.ranges.max_m},
        "cameras": [{**to_dict(world.cameras[0]), **sizes}],
        "motion": {"period_s": robot.period_s},
    }, "sim")  # fmt: skip
