"""The robot's hardware, faked at its lowest layer, to try the bridge before wiring anything.

The motors are the real drive train on gpiozero's MockFactory with PWM-capable mock pins, so
every duty cycle goes through the same code as on the robot; the camera reads a video file, a
folder of images or a synthetic road; the range sensors read fixed distances, or a script of
them, one reading per period.
"""

from __future__ import annotations

from itertools import cycle
from pathlib import Path

import cv2
import numpy as np

from robot_bridge.config import CameraConfig, RobotConfig
from robot_bridge.drivers import GpioDriveTrain, HardwareError, OpenCvCamera, shrunk

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


class SyntheticCamera:
    """A road seen from the robot: black walls, a gray floor, a white line that sways slowly."""

    def __init__(self, config: CameraConfig):
        self.config, self.frame = config, 0

    def read(self) -> np.ndarray:
        return self._draw(self.config.width, self.config.height)

    def capture(self) -> np.ndarray:
        return self._draw(self.config.capture_width, self.config.capture_height)

    def _draw(self, w: int, h: int) -> np.ndarray:
        image = np.zeros((h, w, 3), np.uint8)
        image[h // 3 :] = 128
        centre = w / 2 + 0.15 * w * np.sin(self.frame / 20)
        rows = np.arange(h // 3, h)
        half = np.maximum(1, (rows - h // 3) * 0.05 * w / h)
        for row, width in zip(rows, half):
            image[row, int(max(0, centre - width)) : int(min(w, centre + width + 1))] = 255
        self.frame += 1
        return image

    def close(self) -> None:
        pass


class FolderCamera:
    """The images of a folder, in name order, over and over, shrunk as a real frame is."""

    def __init__(self, config: CameraConfig, folder: Path):
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise HardwareError(f"camera: no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
        self.config = config
        self.frames = cycle([cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files])

    def read(self) -> np.ndarray:
        return shrunk(next(self.frames), self.config)

    def capture(self) -> np.ndarray:
        return next(self.frames).copy()

    def close(self) -> None:
        pass


class LoopingVideoCamera(OpenCvCamera):
    """A video file that starts over at its end."""

    def _bgr(self) -> np.ndarray:
        try:
            return super()._bgr()
        except HardwareError:
            self.video.set(cv2.CAP_PROP_POS_FRAMES, 0)
            return super()._bgr()


class ScriptedRanges:
    """Every sensor reads the next distance of ``script`` (metres, cycled) each period."""

    def __init__(self, count: int, script: list[float], max_m: float):
        self.count, self.max_m = count, max_m
        self.script = cycle(script)

    def read(self) -> np.ndarray:
        value = next(self.script)
        return np.full(self.count, np.inf if value > self.max_m else value, np.float32)

    def close(self) -> None:
        pass


def fake_camera(config: CameraConfig, source: str | None):
    if source is None:
        return SyntheticCamera(config)
    path = Path(source)
    if path.is_dir():
        return FolderCamera(config, path)
    if not path.is_file():
        raise HardwareError(f"camera: {source}: no such video file or image folder")
    return LoopingVideoCamera(CameraConfig(source=str(path), width=config.width, height=config.height))


def open_fake_hardware(config: RobotConfig, camera_source: str | None = None, ranges_m: tuple[float, ...] = (0.30,)):
    """The Hardware of ``config`` with gpiozero mock pins that do PWM, a fake camera and ranges."""
    from gpiozero.pins.mock import MockFactory, MockPWMPin

    from robot_bridge.bridge import Hardware

    factory = MockFactory(pin_class=MockPWMPin)
    drive = GpioDriveTrain(config.motors, factory)
    drive.stop()
    ranges = ScriptedRanges(len(config.ranges.angles_deg), list(ranges_m), config.ranges.max_m)
    return Hardware(fake_camera(config.camera, camera_source), ranges, drive)
