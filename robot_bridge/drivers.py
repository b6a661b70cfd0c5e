"""Hardware drivers behind three small interfaces: a camera, a range-sensor array, a drive train.

Each driver takes its lowest layer as a parameter (gpiozero's pin factory, an SMBus, an OpenCV
source), which is all the tests replace.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import cv2
import numpy as np

from robot_bridge.config import CameraConfig, MotorConfig, RangeSensorsConfig
from robot_bridge.errors import UserError


class Camera(Protocol):
    def read(self) -> np.ndarray: ...  # (height, width, 3) uint8 RGB at the protocol size

    def capture(self) -> np.ndarray: ...  # uint8 RGB as the sensor delivers it, before the shrink (for calibration and fitting)

    def close(self) -> None: ...


class RangeArray(Protocol):
    def read(self) -> np.ndarray: ...  # (count,) float32 metres from the body's edge, inf if nothing, NaN if the sensor failed

    def close(self) -> None: ...


class DriveTrain(Protocol):
    def set(self, left: float, right: float) -> None: ...  # signed duty cycles in [-1, 1]

    def stop(self) -> None: ...

    def close(self) -> None: ...


class HardwareError(UserError):
    """A device that is missing or not answering."""


# --- camera ------------------------------------------------------------------------------

QUEUED_FRAMES = 4  # V4L2's default queue


def shrunk(frame: np.ndarray, config: CameraConfig) -> np.ndarray:
    """A captured frame at the protocol size: INTER_AREA, as the simulator shrinks its capture."""
    return cv2.resize(frame, (config.width, config.height), interpolation=cv2.INTER_AREA)


class OpenCvCamera:
    """A V4L2 device index, a video file or a stream URL, shrunk to the protocol size with INTER_AREA.

    ``video`` replaces the ``cv2.VideoCapture`` it opens (anything with the same ``read``)."""

    def __init__(self, config: CameraConfig, video=None):
        self.config = config
        source: int | str = int(config.source) if config.source.isdigit() else config.source
        self.video = cv2.VideoCapture(source) if video is None else video
        if not self.video.isOpened():
            raise HardwareError(f"camera: cannot open {config.source!r}")
        self.live = isinstance(source, int)  # a device, whose driver keeps a few frames queued
        if self.live:
            self.video.set(cv2.CAP_PROP_FRAME_WIDTH, config.capture_width)
            self.video.set(cv2.CAP_PROP_FRAME_HEIGHT, config.capture_height)

    def _bgr(self) -> np.ndarray:
        ok, frame = self.video.read()
        if not ok:
            raise HardwareError(f"camera: no frame from {self.config.source!r}")
        return frame

    def read(self) -> np.ndarray:
        return cv2.cvtColor(shrunk(self._bgr(), self.config), cv2.COLOR_BGR2RGB)

    def capture(self) -> np.ndarray:
        for _ in range(QUEUED_FRAMES if self.live else 0):  # a still of now, not of when the queue filled
            self.video.grab()
        return cv2.cvtColor(self._bgr(), cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.video.release()


class Picamera2Camera:
    """The Raspberry Pi camera through picamera2 (installed with Raspberry Pi OS)."""

    def __init__(self, config: CameraConfig):
        from picamera2 import Picamera2

        self.config = config
        self.camera = Picamera2()
        size = (config.capture_width, config.capture_height)
        locked = {"AeEnable": False, "ExposureTime": config.exposure_time_us, "AnalogueGain": config.analogue_gain}
        controls = {} if config.auto_exposure else locked
        self.camera.configure(self.camera.create_video_configuration(main={"size": size, "format": "RGB888"}, controls=controls))
        self.camera.start()

    def read(self) -> np.ndarray:
        return cv2.cvtColor(shrunk(self.camera.capture_array(), self.config), cv2.COLOR_BGR2RGB)  # RGB888 arrives in BGR byte order

    def capture(self) -> np.ndarray:
        return cv2.cvtColor(self.camera.capture_array(), cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.camera.stop()
        self.camera.close()


def open_camera(config: CameraConfig, video=None) -> Camera:
    if video is not None:
        return OpenCvCamera(config, video)
    if config.source == "picamera2":
        try:
            return Picamera2Camera(config)
        except ImportError:
            raise HardwareError("camera: source 'picamera2' but picamera2 is not installed (sudo apt install python3-picamera2)") from None
    return OpenCvCamera(config)


# --- range sensors -----------------------------------------------------------------------


class HcSr04Array:
    """HC-SR04 ultrasonic sensors through gpiozero's DistanceSensor, read one after another."""

    def __init__(self, config: RangeSensorsConfig, pin_factory=None):
        from gpiozero import DistanceSensor

        self.config = config
        self.sensors = [
            DistanceSensor(echo=echo, trigger=trigger, max_distance=config.max_m, queue_len=1, pin_factory=pin_factory)
            for trigger, echo in zip(config.trigger_pins, config.echo_pins)
        ]

    def read(self) -> np.ndarray:
        readings = np.array([sensor.distance for sensor in self.sensors], dtype=np.float32)
        readings[readings >= self.config.max_m] = np.inf
        return np.maximum(readings, self.config.min_m)

    def close(self) -> None:
        for sensor in self.sensors:
            # DistanceSensor.close() drops its trigger pin before it stops the thread that
            # reads through it, which then dies with a traceback; stop that thread first.
            if sensor._queue is not None:
                sensor._queue.stop()
            sensor.close()


class VL53L0X:
    """One ST VL53L0X time-of-flight sensor: identification, address change, back-to-back ranging.

    A deliberately small driver: it runs the sensor with its power-on tuning (no SPAD or
    reference calibration), which ranges to about 1.2 m in the default mode, one measurement
    per timing budget (about 33 ms). It ranges continuously, so that reading the newest
    measurement never waits for one (eight sensors read one shot after another would take
    eight budgets, longer than a control period).
    """

    DEFAULT_ADDRESS = 0x29
    MODEL_ID, EXPECTED_MODEL = 0xC0, 0xEE
    SYSRANGE_START = 0x00
    SINGLE_SHOT, BACK_TO_BACK = 0x01, 0x02
    SYSTEM_INTERRUPT_CLEAR = 0x0B
    RESULT_INTERRUPT_STATUS = 0x13
    RESULT_RANGE_MM = 0x1E  # RESULT_RANGE_STATUS + 10, big-endian 16 bits
    I2C_ADDRESS = 0x8A
    I2C_MODE = 0x88
    STOP_VARIABLE = 0x91
    OUT_OF_RANGE_MM = 8190

    def __init__(self, bus, address: int = DEFAULT_ADDRESS):
        self.bus, self.address = bus, address
        model = self._read(self.MODEL_ID)
        if model != self.EXPECTED_MODEL:
            raise HardwareError(f"VL53L0X at 0x{address:02x}: model id 0x{model:02x}, expected 0x{self.EXPECTED_MODEL:02x}")
        self._write(self.I2C_MODE, 0x00)  # standard I2C mode
        for register, value in ((0x80, 0x01), (0xFF, 0x01), (0x00, 0x00)):
            self._write(register, value)
        self.stop_variable = self._read(self.STOP_VARIABLE)
        for register, value in ((0x00, 0x01), (0xFF, 0x00), (0x80, 0x00)):
            self._write(register, value)

    def _read(self, register: int) -> int:
        return self.bus.read_byte_data(self.address, register)

    def _write(self, register: int, value: int) -> None:
        self.bus.write_byte_data(self.address, register, value)

    def set_address(self, address: int) -> None:
        self._write(self.I2C_ADDRESS, address & 0x7F)
        self.address = address

    def start_ranging(self) -> None:
        for register, value in ((0x80, 0x01), (0xFF, 0x01), (0x00, 0x00), (self.STOP_VARIABLE, self.stop_variable), (0x00, 0x01), (0xFF, 0x00), (0x80, 0x00)):
            self._write(register, value)
        self._write(self.SYSRANGE_START, self.BACK_TO_BACK)

    def stop_ranging(self) -> None:
        self._write(self.SYSRANGE_START, self.SINGLE_SHOT)
        for register, value in ((0xFF, 0x01), (0x00, 0x00), (self.STOP_VARIABLE, 0x00), (0x00, 0x01), (0xFF, 0x00)):
            self._write(register, value)

    def newest_mm(self) -> int | None:
        """The measurement finished since the last call, or None if none has."""
        if not self._read(self.RESULT_INTERRUPT_STATUS) & 0x07:
            return None
        high, low = self.bus.read_i2c_block_data(self.address, self.RESULT_RANGE_MM, 2)
        self._write(self.SYSTEM_INTERRUPT_CLEAR, 0x01)
        return (high << 8) | low


class Vl53l0xArray:
    """Several VL53L0X on one bus: all held in reset by their XSHUT pins, then woken one by one,
    each moved to its own address, and all set ranging.

    ``read`` takes each sensor's newest measurement. A sensor that does not answer on the bus,
    or has measured nothing for ``STALE_S``, reads NaN (REP 117: an invalid measurement) and
    the others carry on; ``silent`` lists such sensors, and it clears when they answer again."""

    STALE_S = 0.25  # several timing budgets: a sensor this long without a measurement is not ranging

    def __init__(self, config: RangeSensorsConfig, bus=None, pin_factory=None, clock=time.monotonic):
        from gpiozero import DigitalOutputDevice

        self.config, self.clock = config, clock
        if bus is None:
            from smbus2 import SMBus

            try:
                bus = SMBus(config.i2c_bus)
            except (FileNotFoundError, PermissionError) as error:
                raise HardwareError(f"range sensors: cannot open I2C bus {config.i2c_bus} ({error}); enable I2C with raspi-config") from None
        self.bus = bus
        self.xshut = [DigitalOutputDevice(pin, initial_value=False, pin_factory=pin_factory) for pin in config.xshut_pins]
        time.sleep(0.01)
        self.sensors = []
        for i, pin in enumerate(self.xshut):
            pin.on()
            time.sleep(0.002)
            try:
                sensor = VL53L0X(bus)
                sensor.set_address(config.first_address + i)
            except OSError as error:
                raise HardwareError(f"range sensor {i} (XSHUT GPIO {config.xshut_pins[i]}): no VL53L0X answers at 0x29 ({error})") from None
            self.sensors.append(sensor)
        for i, sensor in enumerate(self.sensors):
            try:
                sensor.start_ranging()
            except OSError as error:
                raise HardwareError(f"range sensor {i} at 0x{sensor.address:02x}: does not start ranging ({error})") from None
        self.newest = np.full(len(self.sensors), np.nan, np.float32)  # mm
        self.measured_at = np.full(len(self.sensors), -np.inf)
        self.silent: list[int] = []
        deadline = clock() + self.STALE_S
        while np.isnan(self.newest).any() and clock() < deadline:  # the first measurements, so the first scan is whole
            time.sleep(0.005)
            self._poll()

    def _poll(self) -> None:
        now = self.clock()
        self.silent = []
        for i, sensor in enumerate(self.sensors):
            try:
                mm = sensor.newest_mm()
            except OSError:
                self.silent.append(i)
                continue
            if mm is not None:
                self.newest[i], self.measured_at[i] = mm, now
            elif now - self.measured_at[i] > self.STALE_S:
                self.silent.append(i)

    def read(self) -> np.ndarray:
        self._poll()
        mm = self.newest.copy()
        mm[self.silent] = np.nan
        metres = mm / 1000.0  # the sensors sit on the body's edge, where ranges are measured from
        metres[(mm >= VL53L0X.OUT_OF_RANGE_MM) | (metres > self.config.max_m)] = np.inf
        return np.maximum(metres, self.config.min_m)  # NaN stays NaN

    def close(self) -> None:
        for sensor in self.sensors:
            try:
                sensor.stop_ranging()
            except OSError:  # a sensor that stopped answering: its XSHUT powers it down anyway
                pass
        for pin in self.xshut:
            pin.off()
            pin.close()


class NoRanges:
    def __init__(self, count: int):
        self.count = count

    def read(self) -> np.ndarray:
        return np.full(self.count, np.inf, np.float32)

    def close(self) -> None:
        pass


# --- motors ------------------------------------------------------------------------------


class GpioDriveTrain:
    """Two DC motors through gpiozero: ``Motor`` (forward/backward PWM pins) or ``PhaseEnableMotor``."""

    def __init__(self, config: MotorConfig, pin_factory=None):
        from gpiozero import Motor, PhaseEnableMotor

        self.config = config

        def motor(pins):
            if config.driver == "phase-enable":
                return PhaseEnableMotor(pins[0], pins[1], pwm=True, pin_factory=pin_factory)
            return Motor(pins[0], pins[1], pwm=True, pin_factory=pin_factory)

        self.left, self.right = motor(config.left_pins), motor(config.right_pins)
        for device in self._pwm_devices():
            device.frequency = config.pwm_frequency_hz

    def _pwm_devices(self):
        for motor in (self.left, self.right):
            for name in ("forward_device", "backward_device", "enable_device"):
                device = getattr(motor, name, None)
                if device is not None and hasattr(device, "frequency"):
                    yield device

    def set(self, left: float, right: float) -> None:
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError("motor duty cycles must be finite")
        self.left.value = -left if self.config.invert_left else left
        self.right.value = -right if self.config.invert_right else right

    def stop(self) -> None:
        self.left.stop()
        self.right.stop()

    def close(self) -> None:
        self.stop()
        self.left.close()
        self.right.close()
