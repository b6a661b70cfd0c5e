"""SITL: the bridge's own drivers on a simulated robot, in closed loop over loopback zenoh, and
what happens to it when something fails."""

import math
import signal
import socket
import threading
import time

import numpy as np
import pytest

from conftest import ROOT, commander, dqnbot_process, free_port, stop_process, wait_until
from robot_bridge import protocol
from robot_bridge.config import MotorConfig, RobotConfig
from robot_bridge.session import SessionOptions, open_session
from sim.sitl import SitlConfig, SitlWorld
from sim.sitl.bridge import SitlBridge

ROBUST = f"{ROOT}/models/robust.onnx"
WATCHDOG_S = RobotConfig().safety.watchdog_periods * RobotConfig().period_s


@pytest.fixture
def sitl(endpoint):
    """``start(config, world)``: a SITL bridge listening on ``endpoint``, running in a thread."""
    running = []

    def start(config=RobotConfig(), world=SitlWorld()):
        session = open_session(SessionOptions(listen=(endpoint,)))
        node = SitlBridge(session, protocol.Keys(), config, world, status_every_s=0)
        stop = threading.Event()
        thread = threading.Thread(target=node.run, kwargs={"should_stop": stop.is_set})
        thread.start()
        running.append((session, node, stop, thread))
        return node

    yield start
    for session, node, stop, thread in running:
        stop.set()
        thread.join(10)
        node.close()
        session.close()


def _runtime(endpoint, *extra):
    return dqnbot_process("run", "--model", ROBUST, "--connect", endpoint, "--status-every", "0", *extra)


def _driving(node) -> bool:
    return node.bridge.duty != (0.0, 0.0)


def _seconds_until(condition, timeout: float) -> float:
    """How long ``condition`` took to hold; fails the test if it did not within ``timeout``."""
    started = time.monotonic()
    assert wait_until(condition, timeout=timeout, every=0.01), f"not within {timeout} s"
    return time.monotonic() - started


def test_the_robust_model_drives_the_sitl_robot_along_the_road(endpoint, sitl, tmp_path):
    from agent.wire_score import WireScorer
    from robot_bridge.recording import read_messages
    from sim.track import build_track

    node = sitl()
    runtime = _runtime(endpoint)
    recorder = dqnbot_process("record", "--connect", endpoint, "-o", str(tmp_path / "sitl.mcap"), "--duration", "5")
    try:
        with open_session(SessionOptions(connect=(endpoint,))) as session, WireScorer(session, protocol.Keys(), track_length=build_track(SitlWorld().sim.track).length) as scorer:
            metrics = scorer.run(100, timeout_s=20).metrics  # 20 s of real time
    finally:
        stop_process(runtime)
        output, _ = recorder.communicate(timeout=20)
    messages, _ = read_messages(tmp_path / "sitl.mcap")
    topics = {channel.topic for _, channel, _ in messages}
    assert {"/dqnbot/camera/image_raw", "/dqnbot/scan", "/dqnbot/cmd_vel", "/dqnbot/odom", "/dqnbot/sim/progress"} <= topics, (topics, output)
    assert metrics.collisions == 0 and node.robot.collisions == 0
    assert metrics.far_fraction >= 0.9
    assert metrics.progress_m > 3.0, metrics  # along the centre line: 0.25 m/s at most straight ahead
    assert node.bridge.timing.summary().keys() == {"publish", "decision", "duty", "jitter"}  # the runtime's commands carry the capture stamp back


def test_the_wheels_stop_within_the_watchdog_when_the_runtime_is_killed(endpoint, sitl):
    node = sitl()
    runtime = _runtime(endpoint)
    try:
        assert wait_until(lambda: _driving(node), timeout=20)
        runtime.send_signal(signal.SIGKILL)  # no goodbye: no stop command goes out
        stopped_s = _seconds_until(lambda: not _driving(node), timeout=3)
        _seconds_until(lambda: node.robot.twist == (0.0, 0.0), timeout=1)  # and the wheels come to rest
    finally:
        runtime.wait()
    print(f"runtime killed: wheels stopped in {stopped_s:.2f} s")
    assert stopped_s <= WATCHDOG_S + RobotConfig().period_s + 0.1
    assert "watchdog" in node.bridge.status_text()


def test_frames_that_stop_for_two_seconds_stop_the_robot_and_it_drives_again_when_they_return(endpoint, sitl):
    node = sitl()
    runtime = _runtime(endpoint)
    try:
        assert wait_until(lambda: _driving(node), timeout=20)
        node.robot.video.stalled = True
        stopped_s = _seconds_until(lambda: not _driving(node), timeout=3)  # the runtime's stale-frame stop
        time.sleep(2.0 - stopped_s)
        assert not _driving(node) and node.bridge.camera_misses >= 8
        node.robot.video.stalled = False
        resumed_s = _seconds_until(lambda: _driving(node), timeout=3)
    finally:
        stop_process(runtime)
    print(f"frames stopped: robot stopped in {stopped_s:.2f} s; frames back: driving again in {resumed_s:.2f} s")
    assert stopped_s < 2.5 * RobotConfig().period_s + 0.5 and resumed_s < 1.0
    assert "periods without a frame" in node.bridge.status_text()


def test_a_range_sensor_that_stops_answering_reads_nan_and_the_robot_drives_on(endpoint, sitl):
    node = sitl()
    runtime = _runtime(endpoint)
    scans = []
    try:
        with open_session(SessionOptions(connect=(endpoint,))) as session:
            session.declare_subscriber(protocol.Keys().scan, lambda s: scans.append(s.payload.to_bytes()))
            assert wait_until(lambda: _driving(node), timeout=20)
            node.robot.range_devices[2].answering = False

            def beam_2_is_nan():
                return bool(scans) and math.isnan(protocol.decode(scans[-1], protocol.encoding_for(protocol.LASER_SCAN), protocol.LASER_SCAN).ranges_m[2])

            assert wait_until(beam_2_is_nan, timeout=2)
            assert node.bridge.silent_ranges == [2] and "range sensors not answering: 2" in node.bridge.status_text()
            time.sleep(1.0)
            assert _driving(node) and runtime.poll() is None  # marked and carried on: the policy drives from the camera
            node.robot.range_devices[2].answering = True
            assert wait_until(lambda: not beam_2_is_nan(), timeout=2) and node.bridge.silent_ranges == []
    finally:
        stop_process(runtime)


class Relay:
    """A TCP relay from a port of its own to ``target_port`` on loopback: ``cut()`` drops every
    connection and refuses new ones, ``restore()`` accepts them again (a Wi-Fi link that drops)."""

    def __init__(self, target_port: int):
        self.port, self.target_port = free_port(), target_port
        self.connections: list[socket.socket] = []
        self.listener = None
        self.restore()

    def restore(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", self.port), reuse_port=False)
        threading.Thread(target=self._accept, args=(self.listener,), daemon=True).start()

    def _accept(self, listener) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            server = socket.create_connection(("127.0.0.1", self.target_port))
            self.connections += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source, sink) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        for s in (source, sink):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> None:
        try:
            self.listener.shutdown(socket.SHUT_RDWR)  # wakes the accept under way (close alone would leave it accepting)
        except OSError:
            pass  # cut already
        self.listener.close()
        for connection in self.connections:
            try:
                connection.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            connection.close()
        self.connections = []


def test_a_cut_zenoh_link_stops_the_robot_and_the_restored_one_drives_it_again(endpoint, sitl, tmp_path):
    node = sitl()
    relay = Relay(int(endpoint.rsplit(":", 1)[1]))
    one_link = tmp_path / "one-link.json5"  # without gossip, the runtime would learn the bridge's own endpoint and go round the relay
    one_link.write_text("{ scouting: { gossip: { enabled: false } } }")
    runtime = _runtime(f"tcp/127.0.0.1:{relay.port}", "--zenoh-config", str(one_link))
    try:
        assert wait_until(lambda: _driving(node), timeout=20)
        relay.cut()
        stopped_s = _seconds_until(lambda: not _driving(node), timeout=3)
        time.sleep(2.0)
        assert not _driving(node)
        relay.restore()
        resumed_s = _seconds_until(lambda: _driving(node), timeout=20)  # zenoh's own reconnection
    finally:
        stop_process(runtime)
        relay.cut()
    assert stopped_s <= WATCHDOG_S + RobotConfig().period_s + 0.1
    print(f"link cut: stopped in {stopped_s:.2f} s; restored: driving again in {resumed_s:.2f} s")


def _drive_forward(endpoint, node, seconds: float):
    """Command straight ahead for ``seconds``; how far the robot went and how much it turned."""
    session, send = commander(endpoint)
    try:
        start, _, _ = node.robot.truth()
        until = time.monotonic() + seconds
        while time.monotonic() < until:
            send("cmd_vel", protocol.Command(0.2, 0.0))
            time.sleep(0.1)
        end, _, _ = node.robot.truth()
        duty = node.bridge.duty
    finally:
        session.close()
    turned = (end[2] - start[2] + math.pi) % (2 * math.pi) - math.pi
    return float(np.hypot(*(end[:2] - start[:2]))), abs(turned), duty


def test_a_motor_wired_backwards_spins_the_robot_on_a_forward_command(endpoint, sitl):
    """robot.toml says the right motor is not mirrored; on the robot it is. The bridge shows both
    duties forward while the robot turns on the spot (docs/hardware.md: finding a backward motor)."""
    node = sitl(RobotConfig(motors=MotorConfig(invert_right=False)), SitlWorld(sitl=SitlConfig(right_mirrored=True)))
    moved_m, turned_rad, duty = _drive_forward(endpoint, node, 1.0)
    assert duty[0] > 0 and duty[1] > 0  # what the status line shows
    assert moved_m < 0.05 and turned_rad > 1.0


def test_a_motor_wired_as_configured_drives_straight(endpoint, sitl):
    node = sitl()
    moved_m, turned_rad, _ = _drive_forward(endpoint, node, 1.0)
    assert moved_m > 0.12 and turned_rad < 0.05


def test_a_world_file_with_a_table_sitl_does_not_read_is_refused_by_name(tmp_path):
    from robot_bridge.tomlconfig import ConfigError
    from sim.sitl import load_world

    world = tmp_path / "world.toml"
    world.write_text("[simm.appearance]\nfloor_rgb = [120, 100, 80]\n")
    with pytest.raises(ConfigError, match="simm: unknown key"):
        load_world(world)
    world.write_text("[sitl]\ndead_band = 1.5\n")
    with pytest.raises(ConfigError, match=r"sitl.dead_band: must be in \[0, 1\)"):
        load_world(world)
