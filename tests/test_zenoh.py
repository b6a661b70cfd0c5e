"""The simulator on the wire, over real zenoh sessions on loopback (no multicast)."""

import threading
import time

import numpy as np
import pytest

from conftest import dqnbot_process, free_port, node_alive, stop_process, wait_until
from robot_bridge import protocol
from robot_bridge.session import SessionOptions, open_session
from sim import RoadEnv, SimConfig
from sim.node import SimNode
from sim.remote_env import RobotNotResponding, ZenohRoadEnv


def _connect_env(endpoint, timeout_s=2.0, low_latency=False):
    return ZenohRoadEnv(SessionOptions(connect=(endpoint,), low_latency=low_latency), timeout_s=timeout_s)


@pytest.mark.slow
@pytest.mark.parametrize("node_low_latency", [True, False], ids=["node-only", "client-only"])
def test_a_low_latency_peer_talks_to_a_default_one(endpoint, node_low_latency):
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0", *(["--low-latency"] if node_low_latency else []))
    try:
        env = _connect_env(endpoint, low_latency=not node_low_latency)
        local = RoadEnv()
        remote_obs, _ = _reset_when_up(env, seed=3)
        local_obs, _ = local.reset(seed=3)
        for step in range(50):
            assert np.array_equal(remote_obs["camera"], local_obs["camera"]), step
            remote_obs, *_ = env.step(step % 4)
            local_obs, *_ = local.step(step % 4)
        env.close()
    finally:
        stop_process(node, timeout=10)


def test_low_latency_refuses_camera_images_it_cannot_carry(tmp_path, endpoint):
    config = tmp_path / "big-camera.toml"
    config.write_text("[sim]\n[[sim.cameras]]\nwidth = 320\nheight = 240\n")
    node = dqnbot_process("sim", "--listen", endpoint, "--config", str(config), "--low-latency")
    output, _ = node.communicate(timeout=60)
    assert node.returncode != 0
    assert "--low-latency carries samples up to 65,000 bytes" in output and "230,452 bytes" in output, output
    assert "Traceback" not in output


def _reset_when_up(env, seed, timeout=20.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return env.reset(seed=seed)
        except RobotNotResponding:
            if time.monotonic() > deadline:
                raise


@pytest.mark.parametrize("low_latency", [False, True], ids=["default-transport", "low-latency-transport"])
def test_over_zenoh_equals_in_process_bit_for_bit(endpoint, low_latency):
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0", *(["--low-latency"] if low_latency else []))
    try:
        env = _connect_env(endpoint, low_latency=low_latency)
        local = RoadEnv()
        rng = np.random.default_rng(0)
        remote_obs, _ = _reset_when_up(env, seed=7)
        local_obs, _ = local.reset(seed=7)
        restarts = 0
        for step in range(500):
            assert np.array_equal(remote_obs["camera"], local_obs["camera"]), step
            assert np.array_equal(remote_obs["range"], local_obs["range"]), step
            action = int(rng.integers(4))
            remote_obs, r1, term1, trunc1, info1 = env.step(action)
            local_obs, r2, term2, trunc2, info2 = local.step(action)
            assert (r1, term1, trunc1) == (r2, term2, trunc2), step
            assert info1["progress_delta"] == info2["progress_delta"]
            assert np.array_equal(info1["pose"][:2], info2["pose"][:2])  # heading travels as a quaternion:
            assert abs(np.angle(np.exp(1j * (info1["pose"][2] - info2["pose"][2])))) < 1e-9  # equal up to a turn
            if term1 or trunc1:
                remote_obs, _ = env.reset()
                local_obs, _ = local.reset()
                restarts += 1
        assert restarts > 3
        env.close()
    finally:
        stop_process(node, timeout=10)


@pytest.fixture
def node_in_thread(endpoint):
    """A lockstep sim node in this process, so the test can read its counters."""
    session = open_session(SessionOptions(listen=(endpoint,)))
    node = SimNode(session, protocol.Keys(), SimConfig(), lockstep=True, seed=0, status_every_s=0)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, kwargs={"should_stop": stop.is_set}, daemon=True)
    thread.start()
    yield node
    stop.set()
    thread.join(5)
    node.close()
    session.close()


def test_malformed_payloads_are_counted_and_dropped_and_the_node_keeps_answering(endpoint, node_in_thread):
    import zenoh

    env = _connect_env(endpoint)
    _reset_when_up(env, seed=1)
    rng = np.random.default_rng(0)
    good_command = protocol.encode(protocol.Command(0.25, 0.0))[0]
    good_flag = protocol.encode(protocol.Flag(False))[0]
    keys = protocol.Keys()
    with open_session(SessionOptions(connect=(endpoint,))) as attacker:
        for key, good, msgtype in ((keys.cmd_vel, good_command, protocol.TWIST_STAMPED), (keys.estop, good_flag, protocol.BOOL)):
            publisher = attacker.declare_publisher(key)
            for i in range(1000):
                kind = i % 4
                if kind == 0:  # random bytes, proper encoding and attachment
                    payload, encoding = rng.bytes(int(rng.integers(0, 200))), protocol.encoding_for(msgtype)
                elif kind == 1:  # truncated
                    payload, encoding = good[: int(rng.integers(0, len(good) - 1))], protocol.encoding_for(msgtype)
                elif kind == 2:  # wrong type
                    payload, encoding = protocol.encode(protocol.Number(1.0))[0], protocol.encoding_for(protocol.FLOAT64)
                else:  # good payload, no attachment
                    payload, encoding = good, protocol.encoding_for(msgtype)
                attachment = None if kind == 3 else protocol.pack_meta(10**9 + i, protocol.now_ns())
                publisher.put(payload, encoding=zenoh.Encoding(encoding), attachment=attachment)
            publisher.undeclare()
    assert wait_until(lambda: node_in_thread.counters.rejected == 2000, timeout=20), node_in_thread.counters
    assert node_in_thread.counters.by_topic == {"cmd_vel": 1000, "estop": 1000}
    observation, reward, *_ = env.step(0)  # still answering, correctly
    assert observation["camera"].shape == (30, 50, 3) and reward in (10.0, 0.0, -20.0)
    env.close()


def test_out_of_order_commands_are_dropped_and_counted(endpoint, node_in_thread):
    import zenoh

    env = _connect_env(endpoint, timeout_s=1.0)
    _reset_when_up(env, seed=1)
    env.step(0)
    steps = node_in_thread.stats.steps
    with open_session(SessionOptions(connect=(endpoint,))) as other:
        publisher = other.declare_publisher(protocol.Keys().cmd_vel, encoding=zenoh.Encoding(protocol.encoding_for(protocol.TWIST_STAMPED)))
        payload = protocol.encode(protocol.Command(0.25, 0.0))[0]
        publisher.put(payload, attachment=protocol.pack_meta(env.sequencer.seq, protocol.now_ns()))  # a replay of the last one
        publisher.put(payload, attachment=protocol.pack_meta(env.sequencer.seq - 1, protocol.now_ns()))  # older still
        assert wait_until(lambda: node_in_thread.counters.out_of_order == 2)
    assert node_in_thread.stats.steps == steps
    env.step(0)
    assert node_in_thread.stats.steps == steps + 1
    env.close()


def test_a_steps_sensors_go_out_in_order_camera_first(endpoint, node_in_thread):
    """A step's sensors in their declared order (robot_bridge.node.Publishers): the camera first,
    on its own, for a runtime that decides on it, then the rest in one batch."""
    from robot_bridge.node import Inbox, Publishers

    keys = protocol.Keys()
    sensors = {keys.scan: "scan", keys.collision: "collision", keys.odom: "odom", keys.progress: "progress", keys.camera: "camera"}
    inbox = Inbox()
    env = _connect_env(endpoint)
    with open_session(SessionOptions(connect=(endpoint,))) as listener:
        subscriber = listener.declare_subscriber(keys.all, inbox.subscriber(None))
        _reset_when_up(env, seed=2)
        for _ in range(200):  # until the node routes to the listener too
            env.step(0)
            if inbox.get(timeout=0.01) is not None:
                break
        while inbox.get(timeout=0.1) is not None:
            pass
        first = env.sequencer.seq + 1
        for step in range(20):
            env.step(step % 4)
        arrivals: dict[int, list[str]] = {}
        while (item := inbox.get(timeout=1.0)) is not None:
            if item.topic in sensors:
                arrivals.setdefault(protocol.unpack_meta(item.attachment).seq, []).append(sensors[item.topic])
        subscriber.undeclare()
        with pytest.raises(ValueError, match="one message per topic"):
            Publishers(listener, keys, ("scan", "camera")).put({"camera": protocol.Flag(True)}, protocol.Meta(1, 0))
    env.close()
    assert sorted(arrivals) == list(range(first, first + 20))
    assert all(topics == ["camera", "scan", "collision", "odom", "progress"] for topics in arrivals.values()), arrivals


def test_the_inbox_hands_over_every_sample_in_order_from_several_threads():
    """Two writers with pauses, so that the reader often waits: each sample arrives, in order,
    and a wait ends when a sample comes, not at its timeout (a lost wake-up)."""
    from robot_bridge.node import Inbox, Incoming

    per_thread = 5000
    inbox = Inbox(maxsize=2 * per_thread)

    def produce(name):
        for i in range(per_thread):
            inbox.put(Incoming(name, i.to_bytes(4, "little"), "", None))
            if i % 10 == 0:
                time.sleep(0.0005)

    producers = [threading.Thread(target=produce, args=(name,)) for name in ("a", "b")]
    for producer in producers:
        producer.start()
    received, slowest_hand_over = {"a": [], "b": []}, 0.0
    while True:
        started = time.monotonic()
        item = inbox.get(timeout=2.0)
        if item is None:
            break
        slowest_hand_over = max(slowest_hand_over, time.monotonic() - started)
        received[item.topic].append(int.from_bytes(item.payload, "little"))
    for producer in producers:
        producer.join()
    assert received == {"a": list(range(per_thread)), "b": list(range(per_thread))}
    assert inbox.overflow == 0
    assert slowest_hand_over < 1.0, slowest_hand_over


def test_a_full_inbox_counts_what_it_drops_and_an_empty_one_waits_for_its_timeout():
    from robot_bridge.node import Inbox, Incoming

    inbox = Inbox(maxsize=3)
    for i in range(5):
        inbox.put(Incoming(str(i), b"", "", None))
    assert [inbox.get(timeout=0).topic for _ in range(3)] == ["0", "1", "2"] and inbox.overflow == 2
    started = time.monotonic()
    assert inbox.get(timeout=0.05) is None
    assert 0.05 <= time.monotonic() - started < 1.0
    assert inbox.get(timeout=-1.0) is None  # a deadline already passed


def test_a_signal_handler_that_outlasts_the_inbox_wait_does_not_make_it_endless():
    """Every node loop waits on its inbox with a timeout. A signal handler that runs during the
    wait and ends after the deadline once left queue.SimpleQueue waiting for the next message,
    however long: a node stopped by SIGTERM between messages never exited."""
    import signal

    from robot_bridge.node import Inbox, Incoming

    inbox = Inbox()
    handled = threading.Event()

    def slow_handler(*_):
        time.sleep(0.5)  # past the wait's 0.2 s deadline
        handled.set()

    previous = signal.signal(signal.SIGUSR2, slow_handler)
    interrupt = threading.Timer(0.02, signal.pthread_kill, (threading.main_thread().ident, signal.SIGUSR2))
    rescue = threading.Timer(5.0, inbox.put, (Incoming("rescue", b"", "", None),))  # ends an endless wait
    try:
        interrupt.start()
        rescue.start()
        started = time.monotonic()
        item = inbox.get(timeout=0.2)
        waited = time.monotonic() - started
    finally:
        rescue.cancel()
        signal.signal(signal.SIGUSR2, previous)
    assert handled.is_set()
    assert item is None and waited < 2.0, (item, waited)


@pytest.mark.slow
def test_a_killed_node_raises_one_clear_error_and_a_restarted_one_is_picked_up(endpoint):
    env = _connect_env(endpoint, timeout_s=1.0)  # a late joiner: the env exists before the node
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0")
    try:
        _reset_when_up(env, seed=3)
        env.step(0)
        node.kill()
        node.wait(10)
        started = time.monotonic()
        with pytest.raises(RobotNotResponding, match="did not answer"):
            env.step(0)
        assert time.monotonic() - started < 3.0
        with pytest.raises(RobotNotResponding, match="no robot node answered"):
            env.reset()
        node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0")
        observation, _ = _reset_when_up(env, seed=3)
        assert observation["camera"].shape == (30, 50, 3)
        env.step(0)
    finally:
        node.kill()
        node.wait(10)
        env.close()


def test_nodes_announce_themselves_with_liveliness_tokens(endpoint, node_in_thread):
    assert node_alive(endpoint)


def test_a_node_leaving_its_with_block_is_gone_from_the_wire(endpoint):
    keys = protocol.Keys()
    with open_session(SessionOptions(listen=(endpoint,))) as session, open_session(SessionOptions(connect=(endpoint,))) as watcher:

        def alive() -> list[str]:
            return [str(reply.ok.key_expr) for reply in watcher.liveliness().get(keys.alive("*"), timeout=1.0) if reply.ok]

        with SimNode(session, keys, SimConfig(), seed=0, status_every_s=0) as node:
            assert wait_until(lambda: keys.alive("sim") in alive(), timeout=10)
            list(watcher.get(keys.reset, payload=b"{}", timeout=1.0))  # times out: the node's loop is not running to answer
            assert node.inbox.get(timeout=2.0).topic == "reset"  # but its queryable took the query
        assert wait_until(lambda: keys.alive("sim") not in alive(), timeout=10)
        assert node._declared == [] and node._token is None
        list(watcher.get(keys.reset, payload=b"{}", timeout=0.5))
        watcher.put(keys.cmd_vel, protocol.encode(protocol.Command(0.1, 0.0))[0])
        assert node.inbox.get(timeout=1.0) is None  # no queryable, no subscriber left to feed it


def test_record_then_read_back_with_the_mcap_readers(endpoint, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from robot_bridge.recording import Recorder, read_messages, replay

    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0")
    try:
        env = _connect_env(endpoint)
        _reset_when_up(env, seed=2)
        with open_session(SessionOptions(connect=(endpoint,))) as session:
            recorder = Recorder(session, protocol.Keys(), tmp_path / "run.mcap")
            # The node takes this session's messages in order: once it answers a query sent after
            # the recorder's subscription, it routes to the recorder. (The same seed: the same start.)
            replies = session.get(protocol.Keys().reset, payload=b'{"seed": 2}', timeout=5.0)
            assert any(reply.ok is not None for reply in replies)
            frames = []
            for _ in range(20):
                observation, *_ = env.step(0)
                frames.append(observation["camera"])
            deadline = time.monotonic() + 5
            while recorder.stats.messages < 120 and time.monotonic() < deadline:
                recorder.drain(0.1)
            recorder.close()
        env.close()
    finally:
        stop_process(node, timeout=10)
    assert recorder.stats.messages == 120  # 20 steps: a command and five sensor messages each
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        schemas = {s.name for s in reader.get_summary().schemas.values()}
    assert schemas == {protocol.IMAGE, protocol.LASER_SCAN, protocol.BOOL, protocol.ODOMETRY, protocol.FLOAT64, protocol.TWIST_STAMPED}
    with open(tmp_path / "run.mcap", "rb") as f:
        decoded = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/dqnbot/camera/image_raw"])
        images = [ros_msg for _, _, _, ros_msg in decoded]
    assert [bytes(image.data) for image in images] == [frame.tobytes() for frame in frames]
    assert [image.encoding for image in images] == ["rgb8"] * 20

    # Replay: the same CDR bytes come out again, in order.
    with open_session(SessionOptions(listen=(endpoint,))) as publisher_side, open_session(SessionOptions(connect=(endpoint,))) as listener:
        received = []
        subscriber = listener.declare_subscriber("dqnbot/camera/image_raw", lambda s: received.append(s.payload.to_bytes()))
        probe = publisher_side.declare_publisher("dqnbot/camera/image_raw")
        assert wait_until(lambda: probe.matching_status.matching)  # the subscription reached the replaying session
        probe.undeclare()
        messages, closed = read_messages(tmp_path / "run.mcap")
        assert closed
        assert replay(publisher_side, messages, speed=20.0) == 120
        assert wait_until(lambda: len(received) == 20)
        subscriber.undeclare()
    cameras = [protocol.decode(payload, protocol.encoding_for(protocol.IMAGE), protocol.IMAGE).image for payload in received]
    assert all(np.array_equal(a, b) for a, b in zip(cameras, frames))


@pytest.mark.slow
def test_a_killed_recorder_loses_at_most_its_last_second(endpoint, tmp_path, capsys):
    from agent.cli import main
    from robot_bridge.recording import read_messages

    recording = tmp_path / "killed.mcap"
    with open_session(SessionOptions(listen=(endpoint,))) as robot:
        publisher = robot.declare_publisher("dqnbot/collision", encoding=protocol.encoding_for(protocol.BOOL))
        recorder = dqnbot_process("record", "--connect", endpoint, "-o", str(recording))
        try:
            assert wait_until(lambda: publisher.matching_status.matching, timeout=20)  # the recorder subscribed
            sequencer = protocol.Sequencer()
            for i in range(30):
                publisher.put(protocol.encode(protocol.Flag(i % 2 == 0))[0], attachment=sequencer.next().attachment())
                time.sleep(0.02)
            time.sleep(2.5)  # over a second after the last sample: its chunk is on disk
        finally:
            recorder.kill()  # SIGKILL: no chance to close the file
            recorder.wait(10)
    messages, closed = read_messages(recording)
    assert not closed
    flags = [protocol.decode(m.data, protocol.encoding_for(protocol.BOOL), protocol.BOOL).value for _, _, m in messages]
    assert flags == [i % 2 == 0 for i in range(30)]
    assert main(["replay", str(recording), "--listen", f"tcp/127.0.0.1:{free_port()}", "--speed", "50"]) == 0
    captured = capsys.readouterr()
    assert "was not closed" in captured.err and "replayed 30 messages" in captured.out


@pytest.mark.slow
def test_training_through_a_sim_node_over_zenoh(endpoint, tmp_path):
    import csv

    config = tmp_path / "tiny.toml"
    config.write_text("[dqn]\nbuffer_size = 1000\nlearning_starts = 64\nupdates_per_step = 1.0\n[evaluation]\ninterval = 40\nsteps = 30\n")
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0")
    try:
        assert node_alive(endpoint, timeout=30)
        trainer = dqnbot_process("train", "--env", "zenoh", "--connect", endpoint, "--preset", "fast", "--steps", "200",
                                 "--config", str(config), "--out", str(tmp_path / "run"), "--quiet", "--device", "cpu")  # fmt: skip
        output, _ = trainer.communicate(timeout=120)
        assert trainer.returncode == 0, output
        assert "200 env steps" in output
        with open(tmp_path / "run" / "evals.csv") as f:
            assert len(list(csv.DictReader(f))) >= 1
    finally:
        stop_process(node, timeout=10)


@pytest.mark.parametrize("linear, angular", [(1e308, 0.0), (50.0, 0.0), (-1e308, 1e308), (0.3, -1e300)])
def test_extreme_commands_are_clamped_as_the_bridge_clamps_them_and_stay_in_the_arena(endpoint, node_in_thread, linear, angular):
    import zenoh

    from robot_bridge.config import DriveConfig
    from robot_bridge.kinematics import twist_to_wheels, wheels_to_twist

    env = _connect_env(endpoint)
    _reset_when_up(env, seed=1)
    drive = DriveConfig()
    expected = wheels_to_twist(*twist_to_wheels(linear, angular, drive), drive)
    odometry = []
    keys = protocol.Keys()
    with open_session(SessionOptions(connect=(endpoint,))) as client:
        client.declare_subscriber(keys.odom, lambda s: odometry.append(protocol.decode(s.payload.to_bytes(), str(s.encoding), protocol.ODOMETRY)))
        publisher = client.declare_publisher(keys.cmd_vel, encoding=zenoh.Encoding(protocol.encoding_for(protocol.TWIST_STAMPED)))
        payload = protocol.encode(protocol.Command(linear, angular))[0]
        steps = node_in_thread.stats.steps
        for k in range(30):
            publisher.put(payload, attachment=protocol.pack_meta(env.sequencer.seq + 1 + k, protocol.now_ns()))
            assert wait_until(lambda: node_in_thread.stats.steps == steps + k + 1, timeout=5)
            x, y, _ = node_in_thread.env.sim.poses()[0]
            assert 0 < x < 3 and 0 < y < 3 and node_in_thread.env.sim.track.clearance(x, y) > 0
        assert wait_until(lambda: len(odometry) == 30)
    # Once the wheels are at speed and before any wall, the odometry's twist is the clamped one.
    assert (odometry[1].linear, odometry[1].angular) == pytest.approx(expected)
    assert node_in_thread.env.sim.clamped[0] == 30
    env.close()


def test_record_reports_the_size_of_the_file_it_wrote(endpoint, tmp_path, capsys):
    from agent.cli import main, size_text

    recording = tmp_path / "small.mcap"
    with open_session(SessionOptions(listen=(endpoint,))) as robot:
        publisher = robot.declare_publisher("dqnbot/collision", encoding=protocol.encoding_for(protocol.BOOL))
        sequencer = protocol.Sequencer()

        def publish_until_recorded():
            assert wait_until(lambda: publisher.matching_status.matching, timeout=20)
            for i in range(20):
                publisher.put(protocol.encode(protocol.Flag(True))[0], attachment=sequencer.next().attachment())
                time.sleep(0.01)

        thread = threading.Thread(target=publish_until_recorded)
        thread.start()
        assert main(["record", "--connect", endpoint, "-o", str(recording), "--duration", "3"]) == 0
        thread.join()
    size = recording.stat().st_size
    assert f"20 messages, {size_text(size)} on disk" in capsys.readouterr().out
    assert size_text(21_300) == "21.3 kB" and size_text(4_200_000) == "4.20 MB" and size_text(512) == "512 bytes"
