"""Runtime latency: camera sample arrival to cmd_vel published, p50 and p99, on loopback; and
inference alone, onnxruntime against torch eager on the same network and weights (one thread each).

A fake robot in its own process publishes camera and scan at ``--rate`` Hz; ``agent.runtime.Runtime``
runs in this process and times each decision from the moment zenoh's receive thread handed the
camera sample over to the moment its command was published: on zenoh's default transport, on
its low-latency one (``low_latency``), and on the default one with two onnxruntime threads
(``onnxruntime_threads_2``, as ``dqnbot run --threads 2``), and on the default one with
``dqnbot view`` watching the namespace and a Foxglove client subscribed to all it serves
(``viewer_attached``: the viewer must not slow the runtime). ``decision_in_loop_ms_p50`` is the
part spent preprocessing, inferring and publishing; compare it with ``onnxruntime_ms_p50``,
measured back to back: between frames the CPU goes idle, and the same work then runs two to
three times slower.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpus_kept_awake, describe  # noqa: E402

MODEL = Path(__file__).parent.parent / "models" / "fast.onnx"


def inference_times(model: Path, repeats: int) -> dict:
    import onnxruntime
    import torch

    from agent.network import QNetwork

    torch.set_num_threads(1)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    session = onnxruntime.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    frames = np.random.default_rng(0).integers(0, 256, (1, 4, 30, 50), dtype=np.uint8)
    import onnx
    from onnx import numpy_helper

    network = QNetwork(4, 30, 50).eval()  # the same weights, read back from the ONNX file
    weights = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in onnx.load(str(model)).graph.initializer}
    network.load_state_dict({k: weights[k] for k in network.state_dict()})
    tensor = torch.from_numpy(frames)
    with torch.inference_mode():
        assert np.allclose(network(tensor).numpy(), session.run(None, {"frames": frames})[0], atol=1e-3)

    def timed(fn) -> np.ndarray:
        for _ in range(50):
            fn()
        out = np.empty(repeats)
        for i in range(repeats):
            start = time.perf_counter()
            fn()
            out[i] = time.perf_counter() - start
        return out * 1000

    ort_ms = timed(lambda: session.run(None, {"frames": frames}))
    with torch.inference_mode():
        torch_ms = timed(lambda: network(tensor))
    return {
        "onnxruntime_ms_p50": round(float(np.median(ort_ms)), 4),
        "torch_eager_ms_p50": round(float(np.median(torch_ms)), 4),
        "torch_over_onnxruntime": round(float(np.median(torch_ms) / np.median(ort_ms)), 2),
    }


ROBOT = """
import sys, time, numpy as np, zenoh
from robot_bridge import protocol
from robot_bridge.session import SessionOptions, open_session
endpoint, frames, rate, low_latency = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4] == "1"
keys = protocol.Keys()
with open_session(SessionOptions(listen=(endpoint,), low_latency=low_latency)) as robot:
    pubs = {t: robot.declare_publisher(getattr(keys, t), encoding=zenoh.Encoding(protocol.encoding_for(protocol.TOPIC_TYPES[t])), express=True)
            for t in ("camera", "scan")}
    time.sleep(2.0)
    rng, sequencer = np.random.default_rng(0), protocol.Sequencer()
    scan = protocol.encode(protocol.Scan(np.full(8, 0.3, np.float32)))[0]
    for _ in range(frames):
        meta = sequencer.next().attachment()
        pubs["scan"].put(scan, attachment=meta)
        pubs["camera"].put(protocol.encode(protocol.CameraFrame(rng.integers(0, 256, (30, 50, 3), dtype=np.uint8)))[0], attachment=meta)
        time.sleep(1.0 / rate)
    time.sleep(0.5)
"""


def _foxglove_client(port: int, stop) -> None:
    """Subscribe to every channel ``dqnbot view`` serves on ``port``, and read until ``stop``."""
    from websockets.sync.client import connect

    deadline = time.monotonic() + 30
    while True:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=2)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    with ws:
        subscribed = 0
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                channels = json.loads(frame)["channels"]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": subscribed + i + 1, "channelId": c["id"]} for i, c in enumerate(channels)]}))
                subscribed += len(channels)


def loop_latency(model: Path, frames: int, rate_hz: float, low_latency: bool, threads: int = 1, viewer: bool = False) -> dict:
    """A fake robot in its own process publishes camera and scan; the runtime runs here; with
    ``viewer``, ``dqnbot view`` runs in a third process, a Foxglove client attached to it."""
    import subprocess

    from agent.runtime import OnnxPolicy, Runtime
    from robot_bridge import protocol
    from robot_bridge.session import SessionOptions, open_session

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    robot = subprocess.Popen([sys.executable, "-c", ROBOT, endpoint, str(frames), str(rate_hz), str(int(low_latency))])
    view = client = None
    stop_client = multiprocessing.Event()
    if viewer:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        view = subprocess.Popen([sys.executable, "-m", "agent.cli", "view", "--connect", endpoint, "--port", str(port)], stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        client = multiprocessing.Process(target=_foxglove_client, args=(port, stop_client))  # as Foxglove's app is: another process
        client.start()
    time.sleep(0.5)
    with open_session(SessionOptions(connect=(endpoint,), low_latency=low_latency)) as brain, open(os.devnull, "w") as quiet:
        runtime = Runtime(brain, protocol.Keys(), OnnxPolicy(model, threads), status_every_s=0, out=quiet)
        thread = threading.Thread(target=runtime.run, kwargs={"should_stop": lambda: robot.poll() is not None})
        thread.start()
        robot.wait()
        thread.join(10)
        runtime.close()
    if view is not None:
        stop_client.set()
        client.join(10)
        view.terminate()
        view.wait(20)
    latencies = np.array(runtime.stats.latencies_ms)[10:]
    return {
        "decisions": runtime.stats.decisions,
        "arrival_to_cmd_vel_ms_p50": round(float(np.percentile(latencies, 50)), 4),
        "arrival_to_cmd_vel_ms_p99": round(float(np.percentile(latencies, 99)), 4),
        "decision_in_loop_ms_p50": round(float(np.percentile(np.array(runtime.stats.decision_ms)[10:], 50)), 4),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=50.0, help="camera frames per second")
    parser.add_argument("--repeats", type=int, default=2000)
    args = parser.parse_args()
    result = {"bench": "runtime_latency", **describe(), "model": MODEL.name, "frames": args.frames, "rate_hz": args.rate}
    result.update(loop_latency(MODEL, args.frames, args.rate, low_latency=False))
    result["low_latency"] = loop_latency(MODEL, args.frames, args.rate, low_latency=True)
    result["onnxruntime_threads_2"] = loop_latency(MODEL, args.frames, args.rate, low_latency=False, threads=2)
    result["viewer_attached"] = loop_latency(MODEL, args.frames, args.rate, low_latency=False, viewer=True)
    awake = cpus_kept_awake()
    if isinstance(awake, str):
        result["cpus_awake"] = {"unavailable": awake}
    else:
        with awake:
            result["cpus_awake"] = loop_latency(MODEL, args.frames, args.rate, low_latency=False)
    result.update(inference_times(MODEL, args.repeats))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
