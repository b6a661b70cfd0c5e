"""``dqnbot bridge``: the real robot on the wire, exactly like the simulator.

Every period T it reads the camera and the range sensors and publishes camera, scan and
collision (a bumper, or any range under ``collision_distance_m``); a period without a camera
frame publishes scan and collision alone, and a range sensor that fails reads NaN. Commands on ``cmd_vel``
pass the safety gate (fresh, in order, no e-stop), become wheel speeds within the limits,
and drive the motors as soon as they arrive, ramping each wheel at the acceleration limit
(updated every RAMP_UPDATE_S until it reaches the commanded speed). The motors stop on the watchdog,
on an e-stop, on exit, on signals and on any driver error.

The status line gives the timing a robot lives by, p50/p99 in ms: the camera frame's age when
it is published, when the runtime decided on it and when its duty cycle was set (from the
capture stamp, which a runtime's cmd_vel carries back), and the sensing period's jitter.
"""

from __future__ import annotations

import collections
import math
import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np

from robot_bridge import protocol
from robot_bridge.config import RobotConfig
from robot_bridge.drivers import Camera, DriveTrain, HardwareError, RangeArray
from robot_bridge.kinematics import SlewLimiter, duties, twist_to_wheels
from robot_bridge.node import Node, StatusLine, decode_estop, decode_incoming
from robot_bridge.protocol import Keys
from robot_bridge.safety import CommandGate
from robot_bridge.timing import Latencies

RAMP_UPDATE_S = 0.02  # while the wheels ramp towards a command, the motors are set this often


@dataclass
class Hardware:
    camera: Camera
    ranges: RangeArray
    drive: DriveTrain
    bumper: object | None = None  # a gpiozero Button, pressed on contact

    def close(self) -> None:
        for part in (self.drive, self.ranges, self.camera, self.bumper):
            if part is not None:
                try:
                    part.close()
                except Exception as error:  # closing must not hide what went wrong before
                    print(f"dqnbot bridge: closing {type(part).__name__}: {error}", file=sys.stderr)


HINTS = {  # what to do about a failure whose exception says little, by the exception's type
    "PinPWMUnsupported": "the pin factory must support PWM: on a Raspberry Pi, lgpio (sudo apt install python3-lgpio); "
    "without a Pi, try 'dqnbot bridge --fake-hardware' (gpiozero's default mock pins have no PWM)",
    "PinInvalidPin": "that GPIO does not exist on this board: check robot.toml's pins",
    "GPIOPinInUse": "another process or device holds the pin",
}


def describe(part: str, error: BaseException) -> str:
    """``part: message``, naming the exception's type where its message is empty, with a hint where one is known."""
    kind = type(error).__name__
    text = f"{part}: {error}" if str(error) else f"{part}: {kind}"
    hint = HINTS.get(kind)
    return f"{text} ({hint})" if hint else text


def open_hardware(config: RobotConfig, pin_factory=None, i2c_bus=None, video=None) -> Hardware:
    """The drivers ``robot.toml`` names; ``pin_factory``, ``i2c_bus`` and ``video`` (a
    ``cv2.VideoCapture``'s stand-in) replace the real lowest layers in tests and in SITL."""
    from gpiozero.exc import BadPinFactory

    from robot_bridge.drivers import GpioDriveTrain, HcSr04Array, NoRanges, Vl53l0xArray, open_camera

    with warnings.catch_warnings(record=True) as probing:  # gpiozero warns once per pin factory it tries
        warnings.simplefilter("always")
        try:
            drive = GpioDriveTrain(config.motors, pin_factory)
        except BadPinFactory:  # none worked: one line instead of a warning per factory
            raise HardwareError(
                "no GPIO here: gpiozero found no pin factory (on a Raspberry Pi: sudo apt install python3-lgpio; "
                "elsewhere: dqnbot bridge --fake-hardware)"
            ) from None
        except (HardwareError, ModuleNotFoundError):
            raise
        except Exception as error:  # gpiozero's own errors, some without a message
            raise HardwareError(describe("motors", error)) from None
    for warning in probing:  # a factory was found after others failed: say which failed, as gpiozero would
        warnings.warn(warning.message, warning.category, stacklevel=2)
    try:
        drive.stop()
        if config.ranges.kind == "vl53l0x":
            ranges = Vl53l0xArray(config.ranges, i2c_bus, pin_factory)
        elif config.ranges.kind == "hcsr04":
            ranges = HcSr04Array(config.ranges, pin_factory)
        else:
            ranges = NoRanges(len(config.ranges.angles_deg))
        camera = open_camera(config.camera, video)
        bumper = None
        if config.safety.bumper_pin is not None:
            from gpiozero import Button

            bumper = Button(config.safety.bumper_pin, pull_up=True, pin_factory=pin_factory)
    except BaseException:
        drive.close()
        raise
    return Hardware(camera, ranges, drive, bumper)


class Bridge(Node):
    def __init__(self, session, keys: Keys, config: RobotConfig, hardware: Hardware, status_every_s: float = 5.0):
        super().__init__(session, keys)
        self.config, self.hardware = config, hardware
        self.period_s = config.period_s
        self.gate = CommandGate(config.safety.watchdog_periods * config.period_s, config.safety.command_max_age_s)
        self.slew = SlewLimiter(config.drive)
        self.camera = self.publishers("camera")  # on its own, so that a period without a frame still sends the rest
        self.sensors = self.publishers("scan", "collision")
        self.subscribe("cmd_vel", "estop")
        self.sequencer = protocol.Sequencer()
        self.status = StatusLine("dqnbot bridge", status_every_s)
        self.steps = 0
        self.duty = (0.0, 0.0)
        self.ramping = False
        self._last_drive = time.monotonic()
        self.timing = Latencies(("publish", "decision", "duty", "jitter"))
        self._published_stamps: collections.deque[int] = collections.deque(maxlen=8)  # capture stamps of recent frames
        self._last_sense: float | None = None
        self.camera_misses = 0
        self.camera_error = ""
        self.silent_ranges: list[int] = []
        self.announce("bridge")

    def handle(self, item) -> None:
        if item.topic == "estop":
            engaged = decode_estop(item, self.counters)
            if engaged is not None:
                self.gate.set_estop(engaged)
            self.drive()
            return
        decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters)
        if decoded is None:
            return
        message, meta = decoded
        accepted = self.gate.offer(message, meta)
        if not accepted:
            self.counters.out_of_order = self.gate.freshness.out_of_order
            self.counters.stale = self.gate.freshness.stale
        self.drive()
        if accepted and message.stamp_ns in self._published_stamps:  # decided on a frame of ours: how old it was at each stage
            self.timing.add("decision", (meta.stamp_ns - message.stamp_ns) / 1e6)
            self.timing.add("duty", (protocol.now_ns() - message.stamp_ns) / 1e6)

    def drive(self) -> None:
        now = time.monotonic()
        state = self.gate.output()
        left, right = twist_to_wheels(state.linear, state.angular, self.config.drive)
        if state.stopped_by:
            self.slew.reset()
            self.duty = (0.0, 0.0)
            self.ramping = False
            self.hardware.drive.stop()
        else:
            self.slew(left, right, min(now - self._last_drive, RAMP_UPDATE_S))
            self.ramping = not self.slew.settled(left, right)
            self.duty = duties(self.slew.left, self.slew.right, self.config.drive)
            self.hardware.drive.set(*self.duty)
        self._last_drive = now

    def sense(self) -> None:
        started = time.monotonic()
        if self._last_sense is not None:
            self.timing.add("jitter", 1000 * abs(started - self._last_sense - self.period_s))
        self._last_sense = started
        stamp = protocol.now_ns()
        try:
            image = self.hardware.camera.read()
        except HardwareError as error:  # a camera that stalls or drops out: the runtime sees no frame and stops the robot
            image, self.camera_error = None, str(error)
            self.camera_misses += 1
        ranges = self.hardware.ranges.read()
        self.silent_ranges = [int(i) for i in np.flatnonzero(np.isnan(ranges))]
        bumped = bool(self.hardware.bumper.is_pressed) if self.hardware.bumper is not None else False
        collided = bumped or bool((ranges <= self.config.safety.collision_distance_m).any())
        meta = self.sequencer.next(stamp)
        if image is not None:
            self.camera.put({"camera": protocol.CameraFrame(image, stamp)}, meta)
            self._published_stamps.append(stamp)
            self.timing.add("publish", (protocol.now_ns() - stamp) / 1e6)
        scan = protocol.Scan(ranges, self.config.ranges.min_m, self.config.ranges.max_m, stamp)
        self.sensors.put({"scan": scan, "collision": protocol.Flag(collided)}, meta)
        self.steps += 1

    def status_text(self) -> str:
        state, timing = self.gate.output(), self.timing.text()
        return (
            f"{self.steps} steps | duty L {self.duty[0]:+.2f} R {self.duty[1]:+.2f}"
            + (f" | STOPPED: {state.stopped_by}" if state.stopped_by else "")
            + (f" | frame age ms p50/p99: {timing}" if timing else "")
            + (f" | range sensors not answering: {', '.join(map(str, self.silent_ranges))}" if self.silent_ranges else "")
            + (f" | camera: {self.camera_misses} periods without a frame ({self.camera_error})" if self.camera_misses else "")
            + f" | rejected {self.counters.rejected}, out of order {self.counters.out_of_order}, stale {self.counters.stale}"
        )

    def run(self, max_steps: int | None = None, should_stop=lambda: False) -> None:
        next_tick = time.monotonic()
        try:
            while not should_stop() and (max_steps is None or self.steps < max_steps):
                wake = min(next_tick, time.monotonic() + RAMP_UPDATE_S) if self.ramping else next_tick
                item = self.inbox.get(timeout=wake - time.monotonic())
                if item is not None:
                    self.handle(item)
                    continue
                if time.monotonic() < next_tick:
                    self.drive()  # the next step of a ramp
                    continue
                self.sense()
                self.drive()  # the watchdog acts here when commands stop
                if self.status.due():
                    self.status.print(self.status_text())
                next_tick += self.period_s
                if time.monotonic() - next_tick > self.period_s:
                    next_tick = time.monotonic()
        finally:
            self.hardware.drive.stop()

    def close(self) -> None:
        self.hardware.drive.stop()
        super().close()


def check(config: RobotConfig, hardware_factory=open_hardware, out=None) -> bool:
    """``dqnbot bridge --check``: what is connected, and a few live readings. Motors do not move."""
    out = sys.stdout if out is None else out
    ok = True
    try:
        hardware = hardware_factory(config)
    except ModuleNotFoundError:  # the pi extra is not installed: the command says which to install
        raise
    except HardwareError as error:
        print(f"FAILED: {error}", file=out)
        return False
    except Exception as error:
        print(f"FAILED: {describe('hardware', error)}", file=out)
        return False
    try:
        print(f"motors: {config.motors.driver} on GPIO {config.motors.left_pins} (left), {config.motors.right_pins} (right): found, stopped", file=out)
        for name, read in (("camera", hardware.camera.read), ("ranges", hardware.ranges.read)):
            try:
                for _ in range(3):
                    value = read()
                    if name == "camera":
                        print(f"camera: {value.shape[1]}x{value.shape[0]} rgb8, mean {value.mean():.0f}", file=out)
                    else:
                        text = ", ".join("no answer" if math.isnan(v) else "inf" if math.isinf(v) else f"{100 * v:.1f}" for v in value)
                        print(f"ranges ({config.ranges.kind}) cm: {text}", file=out)
                    time.sleep(0.05)
            except Exception as error:
                ok = False
                print(f"FAILED: {describe(name, error)}", file=out)
        if hardware.bumper is not None:
            print(f"bumper: {'pressed' if hardware.bumper.is_pressed else 'released'}", file=out)
    finally:
        hardware.close()
    print("all hardware answered" if ok else "some hardware did not answer: see above", file=out)
    return ok


__all__ = ["Bridge", "Hardware", "check", "open_hardware"]
