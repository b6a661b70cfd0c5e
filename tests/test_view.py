"""``dqnbot view``: a Foxglove WebSocket client, speaking foxglove.websocket.v1, watches the
simulator and the runtime on loopback and decodes every channel it is offered.

foxglove-sdk names the protocol ``foxglove.sdk.v1`` in the handshake (the same protocol as
foxglove.websocket.v1 under its new name); the client offers both, as Foxglove's app does."""

import base64
import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, dqnbot_process, free_port, node_alive, stop_process, wait_until
from test_runtime import MODEL

websockets = pytest.importorskip("websockets.sync.client")


def _protobuf_class(schema_name: str, schema_b64: str):
    """The message class of a channel whose schema is a base64 FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _watch(port: int, seconds: float) -> tuple[dict, dict[str, list]]:
    """Connect, subscribe to every advertised channel, and collect (stamp, message) per topic."""
    channels, received = {}, {}
    with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10) as ws:
        subscriptions, decoders = {}, {}
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "advertise":
                    new = []
                    for channel in message["channels"]:
                        channels[channel["id"]] = channel
                        sub_id = len(subscriptions) + 1
                        subscriptions[sub_id] = channel
                        if channel["encoding"] == "protobuf":
                            decoders[sub_id] = _protobuf_class(channel["schemaName"], channel["schema"]).FromString
                        else:
                            decoders[sub_id] = json.loads
                        new.append({"id": sub_id, "channelId": channel["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            assert frame[0] == 0x01  # message data: subscription id, log time, payload
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = subscriptions[sub_id]["topic"]
            received.setdefault(topic, []).append((log_time, decoders[sub_id](frame[13:])))
    return channels, received


@pytest.mark.slow
def test_a_foxglove_client_sees_camera_scan_path_commands_and_q_values_at_the_control_rate(endpoint, tmp_path):
    port = free_port()
    sim = dqnbot_process("sim", "--realtime", "--listen", endpoint, "--seed", "0", "--status-every", "0")
    runtime = view = recorder = None
    try:
        assert node_alive(endpoint, "sim", timeout=30)
        runtime = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint, "--status-every", "0")
        view = dqnbot_process("view", "--connect", endpoint, "--port", str(port))
        recorder = dqnbot_process("record", "--connect", endpoint, "-o", str(tmp_path / "drive.mcap"))
        assert wait_until(lambda: _port_open(port), timeout=30), "the view's WebSocket server did not start"
        time.sleep(1.0)  # the runtime is deciding
        channels, received = _watch(port, seconds=4.0)
    finally:
        for process in (recorder, view, runtime, sim):
            if process is not None:
                stop_process(process)
    topics = {c["topic"]: c for c in channels.values()}
    assert set(topics) >= {"/camera/image_raw", "/policy/view", "/scan", "/tf", "/scene", "/cmd_vel", "/policy/decision"}
    assert set(received) == set(topics), f"nothing on {set(topics) - set(received)}"

    camera = received["/camera/image_raw"][-1][1]
    assert (camera.width, camera.height, camera.encoding, len(camera.data)) == (50, 30, "rgb8", 50 * 30 * 3)
    view_image = received["/policy/view"][-1][1]
    assert (view_image.width, view_image.height, view_image.encoding, len(view_image.data)) == (400, 240, "mono8", 400 * 240)
    assert len(received["/scan"][-1][1].ranges) == 8
    assert received["/tf"][-1][1].child_frame_id == "base_link"
    scene_ids = {entity.id for _, update in received["/scene"] for entity in update.entities}
    assert {"track", "path", "robot"} <= scene_ids  # a simulator is alive: its track is drawn
    assert {"linear", "angular"} <= set(received["/cmd_vel"][-1][1])

    decisions = [message for _, message in received["/policy/decision"]]
    assert all(len(d["q_values"]) == 4 and np.isfinite(d["q_values"]).all() and d["action"] == int(np.argmax(d["q_values"])) for d in decisions)
    assert all(d["latency_ms"] > 0 for d in decisions)
    stamps = np.array([stamp for stamp, _ in received["/policy/decision"]]) / 1e9
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 4.0 < rate < 6.0, f"decisions at {rate:.1f} Hz, the control rate is 5 Hz"  # every decision, at the control rate
    frames = [d["frame_seq"] for d in decisions]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)

    # The recording holds the decisions too, and its replay feeds the same view.
    replayed_at, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    view = dqnbot_process("view", "--listen", replayed_at, "--port", str(port), "--track", "figure8")
    replay = None
    try:
        assert wait_until(lambda: _port_open(port), timeout=30)
        replay = dqnbot_process("replay", str(tmp_path / "drive.mcap"), "--connect", replayed_at)
        _, replayed = _watch(port, seconds=4.0)
    finally:
        for process in (replay, view):
            if process is not None:
                stop_process(process)
    assert {"/camera/image_raw", "/scan", "/cmd_vel", "/policy/decision"} <= set(replayed)
    assert all(len(message["q_values"]) == 4 for _, message in replayed["/policy/decision"])


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_decisions_are_recorded_and_decoded_like_any_topic(tmp_path):
    from robot_bridge import protocol

    decision = protocol.Decision(np.array([0.5, 2.0, -1.0, 0.0], np.float32), 1, 41, 1.5, 7)
    payload, encoding = protocol.encode(decision)
    back = protocol.decode(payload, encoding, protocol.DECISION)
    assert back.q_values.tolist() == [0.5, 2.0, -1.0, 0.0] and (back.action, back.frame_seq, back.latency_ms, back.stamp_ns) == (1, 41, 1.5, 7)
    bad, _ = protocol.encode(protocol.Decision(np.array([np.nan, 1, 2, 3], np.float32), 0, 1, 1.0))
    with pytest.raises(protocol.ProtocolError):
        protocol.decode(bad, encoding, protocol.DECISION)
    text, _ = protocol.typestore().generate_msgdef(protocol.DECISION, ros_version=2)
    assert "float32[] q_values" in text and "MSG: std_msgs/Header" in text  # what a recording carries for Foxglove


def test_the_layout_in_docs_is_the_one_the_code_describes():
    from agent.view import layout

    committed = json.loads((Path(ROOT) / "docs" / "foxglove-layout.json").read_text())
    assert committed == json.loads(layout().to_json()), "regenerate docs/foxglove-layout.json from agent.view.layout()"
    text = json.dumps(committed)
    for topic in ("/policy/view", "/camera/image_raw", "/scene", "/scan", "/policy/decision.q_values[0]", "/cmd_vel.linear"):
        assert topic in text


def test_a_port_in_use_is_one_line_naming_it(endpoint):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process = dqnbot_process("view", "--listen", endpoint, "--port", str(port))
        output, _ = process.communicate(timeout=60)
    assert process.returncode == 2 and f"cannot serve Foxglove on 127.0.0.1:{port}" in output and "Traceback" not in output, output
