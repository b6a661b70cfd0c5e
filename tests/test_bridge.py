"""The Raspberry Pi bridge on faked hardware: gpiozero mock pins, a fake I2C bus, a video file."""

import math
import threading
import time

import cv2
import numpy as np
import pytest
from gpiozero.pins.mock import MockFactory, MockPWMPin, MockTriggerPin

from conftest import commander, dqnbot_process, stop_process, wait_until
from robot_bridge import protocol
from robot_bridge.actions import MotionConfig
from robot_bridge.bridge import Bridge, check, open_hardware
from robot_bridge.config import CameraConfig, DriveConfig, MotorConfig, RangeSensorsConfig, RobotConfig
from robot_bridge.drivers import GpioDriveTrain, HcSr04Array, OpenCvCamera, Vl53l0xArray
from robot_bridge.fake import LoopingVideoCamera
from robot_bridge.kinematics import SlewLimiter, duties, twist_to_wheels
from robot_bridge.session import SessionOptions, open_session
from robot_bridge.tomlconfig import ConfigError, from_dict
from sim.sitl.i2c import SimulatedI2CBus, SimulatedVL53L0X

ACTIONS = MotionConfig().table()


@pytest.fixture
def video(tmp_path):
    path = str(tmp_path / "camera.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 5, (320, 240))
    for i in range(40):
        frame = np.zeros((240, 320, 3), np.uint8)
        frame[:, :, 2] = 200  # red in BGR
        frame[120:, :, :] = 90 + i
        writer.write(frame)
    writer.release()
    return path


def test_twist_to_wheel_speeds_for_the_four_actions():
    drive = DriveConfig()
    forward, right, left, back = (twist_to_wheels(v, w, drive) for v, w in ACTIONS)
    assert forward == pytest.approx((0.25, 0.25))
    assert right == pytest.approx((0.35 + 1.152 * 0.065, 0.35 - 1.152 * 0.065), abs=1e-3)  # left wheel faster
    assert left == pytest.approx(right[::-1], abs=1e-9)
    assert back == pytest.approx((-0.25, -0.25))
    fast = twist_to_wheels(5.0, 50.0, drive)  # clamped to the limits, curvature kept
    assert max(map(abs, fast)) == pytest.approx(drive.full_duty_speed_m_s)
    assert duties(0.25, -0.5, drive) == pytest.approx((0.5, -1.0))
    assert duties(0.01, 0.0, DriveConfig(min_duty=0.2)) == pytest.approx((0.2, 0.0))


def test_slew_limit():
    slew = SlewLimiter(DriveConfig(max_acceleration_m_s2=1.0))
    assert slew(0.5, -0.5, 0.1) == pytest.approx((0.1, -0.1))
    assert slew(0.5, -0.5, 0.1) == pytest.approx((0.2, -0.2))


@pytest.mark.parametrize("driver", ["pwm-pair", "phase-enable"])
def test_pwm_duty_and_direction_on_each_pin_for_each_action(driver):
    factory = MockFactory(pin_class=MockPWMPin)
    config = MotorConfig(driver=driver, invert_right=True)
    drive = GpioDriveTrain(config, pin_factory=factory)
    left_a, left_b = (factory.pin(p) for p in config.left_pins)
    right_a, right_b = (factory.pin(p) for p in config.right_pins)
    for (v, w), (expect_left, expect_right) in zip(ACTIONS, [(0.5, 0.5), (0.8498, 0.5502), (0.5502, 0.8498), (-0.5, -0.5)]):
        drive.set(*duties(*twist_to_wheels(v, w, DriveConfig()), DriveConfig()))
        if driver == "pwm-pair":  # forward pin carries the duty going forward, backward pin going back
            assert left_a.state == pytest.approx(max(expect_left, 0), abs=1e-3) and left_b.state == pytest.approx(max(-expect_left, 0), abs=1e-3)
            # the right motor is mounted mirrored: its backward pin drives the robot forward
            assert right_b.state == pytest.approx(max(expect_right, 0), abs=1e-3) and right_a.state == pytest.approx(max(-expect_right, 0), abs=1e-3)
        else:  # phase pin = direction, enable pin = duty
            assert left_b.state == pytest.approx(abs(expect_left), abs=1e-3) and bool(left_a.state) == (expect_left < 0)
            assert right_b.state == pytest.approx(abs(expect_right), abs=1e-3) and bool(right_a.state) == (expect_right > 0)
    drive.stop()
    assert all(p.state == 0 for p in (left_a, left_b, right_a, right_b) if driver == "pwm-pair") or driver == "phase-enable"
    drive.close()


def _hcsr04():
    factory = MockFactory()
    config = RangeSensorsConfig(kind="hcsr04", angles_deg=(0.0, 90.0), trigger_pins=(20, 21), echo_pins=(26, 27))
    for trigger, echo, seconds in ((20, 26, 0.3 / 343.26 * 2), (21, 27, 0.06)):  # 30 cm, and nothing in range
        factory.pin(trigger, pin_class=MockTriggerPin, echo_pin=factory.pin(echo), echo_time=seconds)
    return HcSr04Array(config, pin_factory=factory)


def test_hcsr04_through_mock_trigger_pins():
    sensors = _hcsr04()
    try:
        readings = []
        for _ in range(5):
            readings.append(sensors.read())
            time.sleep(0.1)  # a fresh echo each time (the sensors re-measure continuously)
        readings = np.array(readings)
        # The mock echo pulse is a thread's sleep, which a busy machine can overrun but never
        # cut short: the shortest reading is the one the driver's arithmetic decides.
        assert readings[:, 0].min() == pytest.approx(0.30, abs=0.05)
        assert np.isinf(readings[:, 1]).all()
    finally:
        sensors.close()


def test_hcsr04_closes_without_a_traceback_from_gpiozeros_threads(monkeypatch):
    thread_errors = []
    monkeypatch.setattr(threading, "excepthook", thread_errors.append)
    for _ in range(3):
        sensors = _hcsr04()
        sensors.read()
        sensors.close()  # while gpiozero's threads are still measuring
    time.sleep(0.2)
    assert not thread_errors


def _vl53l0x(factory, distances_mm):
    config = RangeSensorsConfig()
    devices = [SimulatedVL53L0X(factory.pin(pin), mm, ranging_time_s=0.005) for pin, mm in zip(config.xshut_pins, distances_mm)]
    return config, SimulatedI2CBus(devices), devices


def test_vl53l0x_sensors_get_their_own_addresses_and_read_their_distances():
    factory = MockFactory()
    config, bus, devices = _vl53l0x(factory, [150, 300, 8190, 50, 700, 701, 10, 5])
    sensors = Vl53l0xArray(config, bus=bus, pin_factory=factory)
    assert [d.address for d in devices] == [0x30 + i for i in range(8)]
    assert sensors.read().tolist() == pytest.approx([0.15, 0.30, math.inf, 0.05, 0.70, math.inf, 0.01, 0.01])
    sensors.close()


def test_vl53l0x_ranging_goes_on_while_the_bridge_reads_the_newest_measurement():
    factory = MockFactory()
    distance = [200]
    config, bus, devices = _vl53l0x(factory, [lambda: distance[0]] * 8)
    sensors = Vl53l0xArray(config, bus=bus, pin_factory=factory)
    assert sensors.read().tolist() == pytest.approx([0.20] * 8)
    distance[0] = 350
    time.sleep(0.02)
    assert sensors.read().tolist() == pytest.approx([0.35] * 8)
    sensors.close()
    assert all(d.mode == 0 for d in devices)  # ranging stopped


def test_a_vl53l0x_that_stops_answering_reads_nan_and_the_others_carry_on():
    factory = MockFactory()
    config, bus, devices = _vl53l0x(factory, [250] * 8)
    sensors = Vl53l0xArray(config, bus=bus, pin_factory=factory)
    devices[3].answering = False  # a loose wire: the device no longer acknowledges
    readings = sensors.read()
    assert np.isnan(readings[3]) and sensors.silent == [3]
    assert np.delete(readings, 3).tolist() == pytest.approx([0.25] * 7)
    devices[3].answering = True
    time.sleep(0.01)
    assert sensors.read().tolist() == pytest.approx([0.25] * 8) and sensors.silent == []
    sensors.close()


def test_vl53l0x_that_does_not_answer_is_a_clear_error():
    from robot_bridge.drivers import HardwareError

    factory = MockFactory()
    config, bus, devices = _vl53l0x(factory, [100] * 8)
    del bus.devices[3]
    with pytest.raises(HardwareError, match=r"range sensor 3 \(XSHUT GPIO 16\)"):
        Vl53l0xArray(config, bus=bus, pin_factory=factory)


def test_without_gpio_the_bridge_says_so_in_one_line_without_gpiozero_warnings():
    import warnings

    from robot_bridge.drivers import HardwareError

    with warnings.catch_warnings(record=True) as emitted:
        warnings.simplefilter("always")
        with pytest.raises(HardwareError, match="no GPIO here"):
            open_hardware(RobotConfig())  # this machine is no Raspberry Pi: every pin factory fails
    assert [str(w.message) for w in emitted] == []


def test_camera_reads_a_video_file_at_the_protocol_size(video):
    camera = OpenCvCamera(CameraConfig(source=video))
    frame = camera.read()
    assert frame.shape == (30, 50, 3) and frame.dtype == np.uint8
    assert frame[:10, :, 0].mean() > 150 and frame[:10, :, 2].mean() < 50  # RGB order
    camera.close()


class FakePicamera2:
    """picamera2's Picamera2, the lowest layer of the Pi camera: keeps its configuration, gives BGR frames."""

    configured: list = []

    def create_video_configuration(self, main, controls=None):
        return {"main": main, "controls": controls or {}}

    def configure(self, configuration):
        FakePicamera2.configured.append(configuration)
        self.size = configuration["main"]["size"]

    def start(self):
        pass

    def capture_array(self):
        frame = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        frame[..., 2] = 200  # RGB888 arrives in BGR byte order: red
        return frame

    def stop(self):
        pass

    def close(self):
        pass


def test_the_pi_camera_runs_its_auto_exposure_or_locks_it(monkeypatch):
    import sys
    import types

    from robot_bridge.drivers import open_camera

    monkeypatch.setitem(sys.modules, "picamera2", types.SimpleNamespace(Picamera2=FakePicamera2))
    FakePicamera2.configured.clear()
    camera = open_camera(CameraConfig(source="picamera2"))
    frame = camera.read()
    assert frame.shape == (30, 50, 3) and frame[..., 0].mean() == 200 and frame[..., 2].mean() == 0
    camera.close()
    open_camera(from_dict(CameraConfig, {"source": "picamera2", "auto_exposure": False, "exposure_time_us": 8000, "analogue_gain": 2.0})).close()
    assert [c["controls"] for c in FakePicamera2.configured] == [{}, {"AeEnable": False, "ExposureTime": 8000, "AnalogueGain": 2.0}]
    with pytest.raises(ConfigError, match=r"camera.auto_exposure: false locks the exposure of source 'picamera2' only"):
        from_dict(RobotConfig, {"camera": {"source": "0", "auto_exposure": False}})
    with pytest.raises(ConfigError, match=r"camera.analogue_gain: must be at least 1"):
        from_dict(RobotConfig, {"camera": {"source": "picamera2", "analogue_gain": 0.5}})


def test_robot_toml_validation_names_the_field():
    with pytest.raises(ConfigError, match=r"motors.left_pins: GPIO 40"):
        from_dict(RobotConfig, {"motors": {"left_pins": [40, 13]}})
    with pytest.raises(ConfigError, match="GPIO 5 used twice"):
        from_dict(RobotConfig, {"motors": {"left_pins": [5, 13]}})
    with pytest.raises(ConfigError, match="drive.wheel_base_m: must be positive"):
        from_dict(RobotConfig, {"drive": {"wheel_base_m": 0}})


def test_bridge_refuses_low_latency_with_images_it_cannot_carry(tmp_path, endpoint):
    config = tmp_path / "robot.toml"
    config.write_text("[camera]\nwidth = 320\nheight = 240\n")
    bridge = dqnbot_process("bridge", "--config", str(config), "--listen", endpoint, "--low-latency")
    output, _ = bridge.communicate(timeout=60)
    assert bridge.returncode != 0 and "230,452 bytes" in output and "Traceback" not in output, output


def _hardware(video, factory, distances=(300,) * 8):
    config = RobotConfig(camera=CameraConfig(source=video))
    _, bus, _ = _vl53l0x(factory, list(distances))
    return config, open_hardware(config, pin_factory=factory, i2c_bus=bus)


@pytest.fixture
def bridge(endpoint, video):
    factory = MockFactory(pin_class=MockPWMPin)
    config, hardware = _hardware(video, factory)
    hardware.camera = LoopingVideoCamera(config.camera)
    session = open_session(SessionOptions(listen=(endpoint,)))
    node = Bridge(session, protocol.Keys(), config, hardware, status_every_s=0)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, kwargs={"should_stop": stop.is_set})
    thread.start()
    pins = [factory.pin(p) for p in config.motors.left_pins + config.motors.right_pins]
    yield node, pins, stop
    stop.set()
    thread.join(10)
    node.close()
    session.close()
    hardware.close()


def test_bridge_publishes_sensors_and_obeys_fresh_commands_only(endpoint, bridge):
    node, pins, _ = bridge
    session, send = commander(endpoint)
    received = []
    session.declare_subscriber(protocol.Keys().scan, lambda s: received.append(s.payload.to_bytes()))
    try:
        assert wait_until(lambda: len(received) >= 3)
        scan = protocol.decode(received[-1], protocol.encoding_for(protocol.LASER_SCAN), protocol.LASER_SCAN)
        assert scan.ranges_m.tolist() == pytest.approx([0.3] * 8)
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        assert wait_until(lambda: pins[0].state > 0.3)  # forward: left forward pin driven
        send("cmd_vel", protocol.Command(-0.25, 0.0), stamp=protocol.now_ns() - 5_000_000_000)  # stale by 5 s
        assert wait_until(lambda: node.gate.freshness.stale == 1)
        assert pins[0].state > 0.3  # still driving forward: the stale command was not obeyed
        assert wait_until(lambda: max(p.state for p in pins) == 0, timeout=2.0)  # watchdog: 2.5 x 0.2 s
        assert node.gate.watchdog_stops == 1
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        assert wait_until(lambda: pins[0].state > 0.3)
        send("estop", protocol.Flag(True))
        assert wait_until(lambda: max(p.state for p in pins) == 0, timeout=1.0)
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        time.sleep(0.2)
        assert max(p.state for p in pins) == 0  # latched
        send("estop", protocol.Flag(False))
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        assert wait_until(lambda: pins[0].state > 0.3)
    finally:
        session.close()


def test_a_command_ramps_each_wheel_at_the_acceleration_limit_from_its_arrival(endpoint, bridge):
    """The motors are set every RAMP_UPDATE_S while a wheel speeds up, as the simulator's
    substeps do, instead of waiting for the next period to finish the change."""
    from robot_bridge.bridge import RAMP_UPDATE_S

    node, pins, _ = bridge
    session, send = commander(endpoint)
    drive = node.config.drive
    try:
        pins[0].clear_states()
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        target = 0.25 / drive.full_duty_speed_m_s
        assert wait_until(lambda: pins[0].state == pytest.approx(target), timeout=2.0)
        duties = [state.state for state in pins[0].states]
        largest_step = max(b - a for a, b in zip(duties, duties[1:]))
        assert largest_step <= drive.max_acceleration_m_s2 * RAMP_UPDATE_S / drive.full_duty_speed_m_s + 1e-9
        assert len([d for d in duties if 0 < d < target]) >= 3
    finally:
        session.close()


def test_motors_stop_on_exit(endpoint, bridge):
    node, pins, stop = bridge
    session, send = commander(endpoint)
    send("cmd_vel", protocol.Command(*ACTIONS[3]))
    assert wait_until(lambda: pins[1].state > 0.3)  # backward: left backward pin
    stop.set()
    assert wait_until(lambda: max(p.state for p in pins) == 0, timeout=2.0)
    session.close()


def test_motors_stop_on_a_driver_error(endpoint, video):
    factory = MockFactory(pin_class=MockPWMPin)
    config, hardware = _hardware(video, factory)

    def broken():
        raise OSError("camera unplugged")

    with open_session(SessionOptions(listen=(endpoint,))) as session:
        node = Bridge(session, protocol.Keys(), config, hardware, status_every_s=0)
        hardware.drive.set(0.5, 0.5)
        hardware.camera.read = broken
        with pytest.raises(OSError, match="unplugged"):
            node.run()
        assert all(factory.pin(p).state == 0 for p in config.motors.left_pins + config.motors.right_pins)
        node.close()
    hardware.close()


def test_end_to_end_the_runtime_moves_the_motors_and_they_stop_when_it_dies(endpoint, bridge):
    from test_runtime import MODEL

    node, pins, _ = bridge
    runtime = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint, "--status-every", "0")
    try:
        assert wait_until(lambda: max(p.state for p in pins) > 0.2, timeout=30)
        runtime.kill()
        killed = time.monotonic()
        assert wait_until(lambda: max(p.state for p in pins) == 0, timeout=2.0)
        assert time.monotonic() - killed <= 2.5 * 0.2 + 0.3
    finally:
        runtime.kill()


def test_check_lists_the_hardware(video, capsys):
    import io

    factory = MockFactory(pin_class=MockPWMPin)
    config = RobotConfig(camera=CameraConfig(source=video))
    _, bus, _ = _vl53l0x(factory, [120] * 8)
    out = io.StringIO()
    assert check(config, lambda c: open_hardware(c, pin_factory=factory, i2c_bus=bus), out=out)
    text = out.getvalue()
    assert "camera: 50x30 rgb8" in text and "ranges (vl53l0x) cm: 12.0, 12.0" in text and "all hardware answered" in text


def _zenoh_file(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.slow
def test_only_the_runtimes_credentials_may_drive(endpoint, video, tmp_path):
    """The documented ACL config (docs/examples): the runtime drives, an observer cannot, and a
    session without credentials is refused."""
    import zenoh

    from conftest import ROOT

    examples = f"{ROOT}/docs/examples"
    dictionary = _zenoh_file(tmp_path, "credentials.txt", open(f"{examples}/credentials.txt").read())
    bridge_config = _zenoh_file(tmp_path, "bridge.json5", open(f"{examples}/bridge-acl.json5").read().replace('"credentials.txt"', f'"{dictionary}"'))
    runtime_config = f"{examples}/runtime.json5"
    observer_config = _zenoh_file(tmp_path, "observer.json5", open(runtime_config).read().replace('"runtime"', '"observer"').replace("change-me-runtime", "change-me-observer"))

    factory = MockFactory(pin_class=MockPWMPin)
    config, hardware = _hardware(video, factory)
    hardware.camera = LoopingVideoCamera(config.camera)
    pins = [factory.pin(p) for p in config.motors.left_pins + config.motors.right_pins]
    session = open_session(SessionOptions(listen=(endpoint,), zenoh_config=bridge_config))
    node = Bridge(session, protocol.Keys(), config, hardware, status_every_s=0)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, kwargs={"should_stop": stop.is_set})
    thread.start()
    try:
        def drive_as(zenoh_config):
            with open_session(SessionOptions(connect=(endpoint,), zenoh_config=zenoh_config)) as client:
                publisher = client.declare_publisher(protocol.Keys().cmd_vel, encoding=zenoh.Encoding(protocol.encoding_for(protocol.TWIST_STAMPED)))
                sequencer = protocol.Sequencer(start=int(time.time() * 1e6))
                seen_scan = []
                client.declare_subscriber(protocol.Keys().scan, lambda s: seen_scan.append(1))
                wait_until(lambda: len(seen_scan) > 2, timeout=5)
                for _ in range(10):
                    publisher.put(protocol.encode(protocol.Command(0.25, 0.0))[0], attachment=sequencer.next().attachment())
                    time.sleep(0.05)
                moved = max(p.state for p in pins) > 0.3
                return moved, len(seen_scan) > 2

        moved, connected = drive_as(observer_config)
        assert connected and not moved  # an observer sees the robot but cannot drive it
        moved, connected = drive_as(None)
        assert not connected and not moved  # no credentials: no session with the robot
        moved, connected = drive_as(runtime_config)
        assert connected and moved
    finally:
        stop.set()
        thread.join(10)
        node.close()
        session.close()
        hardware.close()


@pytest.mark.slow
def test_the_runtime_drives_a_bridge_on_fake_hardware_and_the_motors_stop_when_it_dies(endpoint):
    """dqnbot bridge --fake-hardware runs the whole robot side on gpiozero's mock pins; the duty
    cycles on its status line are the commanded actions through the kinematics and the limits."""
    import re

    from test_runtime import MODEL

    bridge = dqnbot_process("bridge", "--fake-hardware", "--listen", endpoint, "--status-every", "0.1")
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: [lines.append((time.monotonic(), line)) for line in bridge.stdout], daemon=True)
    reader.start()
    runtime = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint, "--status-every", "0")
    pattern = re.compile(r"duty L ([+-]\d\.\d\d) R ([+-]\d\.\d\d)")
    drive = DriveConfig()
    expected = {tuple(round(d, 2) for d in duties(*twist_to_wheels(v, w, drive), drive)) for v, w in ACTIONS}
    try:
        assert wait_until(lambda: sum(1 for _, line in lines if (m := pattern.search(line)) and m.groups() != ("+0.00", "+0.00")) >= 10, timeout=40)
        seen = [tuple(float(g) for g in m.groups()) for _, line in lines if (m := pattern.search(line))]
        assert all(abs(d) <= 1.0 for pair in seen for d in pair)
        assert sum(pair in expected for pair in seen) >= 5  # settled on an action's duties, through twist_to_wheels and duties
        runtime.kill()
        killed = time.monotonic()
        assert wait_until(lambda: any(t > killed and "STOPPED: no fresh command (watchdog)" in line and "duty L +0.00 R +0.00" in line for t, line in lines), timeout=5)
        stopped = next(t for t, line in lines if t > killed and "STOPPED: no fresh command" in line)
        assert stopped - killed <= 2.5 * 0.2 + 0.3  # the watchdog, plus a status period and scheduling
    finally:
        runtime.kill()
        stop_process(bridge)


def test_a_failure_names_its_part_and_the_exception_with_a_hint():
    import io

    from gpiozero.pins.mock import MockFactory as DefaultMock

    from robot_bridge.bridge import check, describe

    out = io.StringIO()
    assert check(RobotConfig(), lambda config: open_hardware(config, pin_factory=DefaultMock()), out=out) is False  # no PWM on its pins
    printed = out.getvalue()
    assert "FAILED: motors: PinPWMUnsupported" in printed and "--fake-hardware" in printed and "lgpio" in printed
    assert describe("camera", OSError("unplugged")) == "camera: unplugged"


def test_fake_hardware_reads_a_folder_of_images_and_scripted_ranges(tmp_path):
    from robot_bridge.fake import open_fake_hardware

    for k, value in enumerate((40, 200)):
        cv2.imwrite(str(tmp_path / f"{k}.png"), np.full((240, 320, 3), value, np.uint8))
    hardware = open_fake_hardware(RobotConfig(), str(tmp_path), (0.3, 0.1, 0.9))
    try:
        assert [int(hardware.camera.read().mean()) for _ in range(3)] == [40, 200, 40]
        assert [float(hardware.ranges.read()[0]) for _ in range(4)] == pytest.approx([0.3, 0.1, math.inf, 0.3])
        hardware.drive.set(0.5, -0.25)
    finally:
        hardware.close()


def test_a_camera_captures_at_its_own_size_and_reads_at_the_protocol_size(video, monkeypatch):
    import sys
    import types

    from robot_bridge.drivers import open_camera

    camera = OpenCvCamera(CameraConfig(source=video))
    assert camera.capture().shape == (240, 320, 3) and camera.read().shape == (30, 50, 3)
    assert camera.capture()[:10, :, 0].mean() > 150  # RGB order, as read gives
    camera.close()
    monkeypatch.setitem(sys.modules, "picamera2", types.SimpleNamespace(Picamera2=FakePicamera2))
    camera = open_camera(CameraConfig(source="picamera2", capture_width=640, capture_height=480))
    frame = camera.capture()
    assert frame.shape == (480, 640, 3) and frame[..., 0].mean() == 200 and frame[..., 2].mean() == 0
    camera.close()


def test_snapshots_save_captured_frames_numbered_on_and_print_the_fit_world_command(tmp_path, monkeypatch, capsys):
    import io

    from agent.cli import main

    source = tmp_path / "camera"
    source.mkdir()
    for k, value in enumerate((40, 200)):
        cv2.imwrite(str(source / f"{k}.png"), np.full((240, 320, 3), value, np.uint8))
    out = tmp_path / "frames"
    argv = ["bridge", "--fake-hardware", "--camera-source", str(source), "--snapshot", str(out)]
    monkeypatch.setattr("sys.stdin", io.StringIO("\n1.5,1.5,45\n1.5,north\nq\n\n"))
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["frame-000.png", "frame-001.png"]
    assert [int(cv2.imread(str(out / f"frame-00{k}.png")).mean()) for k in (0, 1)] == [40, 200]
    assert cv2.imread(str(out / "frame-000.png")).shape == (240, 320, 3)  # as captured, not shrunk
    assert "expected X,Y,HEADING (metres, metres, degrees), got '1.5,north'; no frame saved" in printed and "saved 2 frames" in printed
    assert f"dqnbot fit-world --config world.toml -o world.toml --frame {out / 'frame-001.png'} 1.5,1.5,45" in printed
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))  # again: numbered on, nothing overwritten
    assert main(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == ["frame-000.png", "frame-001.png", "frame-002.png"]
