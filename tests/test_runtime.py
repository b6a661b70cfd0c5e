"""Export and the torch-free runtime: metadata, verification, validation, staleness, signals."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, dqnbot_process, stop_process, wait_until
from robot_bridge import protocol
from robot_bridge.session import SessionOptions, open_session

MODEL = Path(ROOT) / "models" / "fast.onnx"


def _blocked_env(tmp_path, *modules):
    """Environment in which importing each of ``modules`` fails, as on a Pi without them."""
    blocker = tmp_path / "blocked"
    for name in modules:
        (blocker / name).mkdir(parents=True, exist_ok=True)
        (blocker / name / "__init__.py").write_text(f"raise ImportError('{name} is not installed here')\n")
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(blocker), ROOT])}


def _python(code, env, timeout=60):
    import subprocess

    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)


def test_the_runtime_works_where_torch_cannot_be_imported(tmp_path):
    import subprocess

    env = _blocked_env(tmp_path, "torch", "pymunk", "gymnasium", "shapely")
    result = subprocess.run([sys.executable, "-m", "agent.cli", "run", "--help"], capture_output=True, text=True, env=env, cwd=ROOT)
    assert result.returncode == 0 and "--model" in result.stdout, result.stderr
    result = _python(
        f"""
        import numpy as np, sys
        from agent.runtime import OnnxPolicy
        policy = OnnxPolicy({str(MODEL)!r})
        image = np.full(policy.spec.image_shape, 128, np.uint8)
        actions = [policy({{"camera": image}}) for _ in range(5)]
        assert all(a in (0, 1, 2, 3) for a in actions)
        assert "torch" not in sys.modules or sys.modules["torch"] is None
        print("ok", actions)
        """,
        env,
    )
    assert result.returncode == 0 and result.stdout.startswith("ok"), result.stderr


def test_dependency_rule(tmp_path):
    bridge = _python("import robot_bridge.protocol, robot_bridge.session, robot_bridge.node, robot_bridge.recording, robot_bridge.modelspec, robot_bridge.actions", _blocked_env(tmp_path / "a", "torch", "pymunk"))
    assert bridge.returncode == 0, bridge.stderr
    simulator = _python("import sim, sim.node, sim.remote_env, sim.render, sim.scripted", _blocked_env(tmp_path / "b", "torch"))
    assert simulator.returncode == 0, simulator.stderr
    runtime = _python("import agent.runtime, agent.cli", _blocked_env(tmp_path / "c", "torch", "pymunk", "gymnasium", "shapely"))
    assert runtime.returncode == 0, runtime.stderr


@pytest.mark.parametrize("name, preset", [("fast.onnx", "fast"), ("robust.onnx", "robust")])
def test_shipped_model_describes_itself(name, preset):
    import onnx

    from robot_bridge.modelspec import ModelSpec

    model = onnx.load(str(MODEL.parent / name))
    onnx.checker.check_model(model)
    spec = ModelSpec.from_metadata({p.key: p.value for p in model.metadata_props})
    assert spec.image_shape == [30, 50, 3] and spec.frame_stack == 4 and spec.frame_shape == [30, 50]
    assert [a["name"] for a in spec.actions] == ["forward", "turn_right", "turn_left", "backward"]
    assert spec.actions[0]["linear"] == pytest.approx(0.25) and spec.actions[1]["angular"] == pytest.approx(-1.152, abs=1e-3)
    assert spec.period_s == 0.2 and spec.preset == preset and spec.equalize is False
    graph_input = model.graph.input[0].type.tensor_type
    assert graph_input.elem_type == onnx.TensorProto.UINT8 and graph_input.shape.dim[0].dim_param  # dynamic batch
    assert not any(node.metadata_props for node in model.graph.node)  # no exporter stack traces, no paths


def test_bench_runtime_measures_decisions_back_to_back_and_after_an_idle_period():
    result = subprocess.run([sys.executable, "-m", "agent.cli", "bench-runtime", "--model", str(MODEL), "--repeats", "12"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert figures["period_s"] == 0.2 and figures["repeats"] == 12
    assert 0 < figures["decision_ms_p50"] <= figures["decision_ms_p99"]
    assert figures["decision_after_idle_period_ms_p50"] > 0


@pytest.mark.slow
def test_export_verifies_onnxruntime_against_torch(tmp_path):
    from agent.config import preset
    from agent.export import export
    from agent.train import train

    train(preset("fast", {"total_steps": 200, "num_envs": 2, "dqn": {"buffer_size": 1000, "learning_starts": 64}, "evaluation": {"interval": 30, "steps": 20}}),
          tmp_path / "run", device="cpu", show_progress=False)  # fmt: skip
    report = export(tmp_path / "run", tmp_path / "m.onnx", samples=1000)
    assert report.samples == 1000 and report.max_abs_diff <= 1e-4 and report.argmax_agreement == 1.0
    import onnxruntime

    session = onnxruntime.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    for batch in (1, 7):
        assert session.run(None, {"frames": np.zeros((batch, 4, 30, 50), np.uint8)})[0].shape == (batch, 4)
    assert json.loads(session.get_modelmeta().custom_metadata_map["dqnbot"])["steps"] > 0
    assert ROOT.encode() not in (tmp_path / "m.onnx").read_bytes()  # no stack traces of this machine


def test_a_model_without_metadata_is_refused_with_one_line(tmp_path):
    import onnx

    model = onnx.load(str(MODEL))
    del model.metadata_props[:]
    onnx.save(model, tmp_path / "bare.onnx")
    process = dqnbot_process("run", "--model", str(tmp_path / "bare.onnx"), "--connect", "tcp/127.0.0.1:9")
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 2 and "no dqnbot metadata" in output and "Traceback" not in output
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    process = dqnbot_process("run", "--model", str(tmp_path / "junk.onnx"))
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 2 and "not a loadable ONNX model" in output


class FakeRobot:
    """Publishes camera frames and scans like a robot, and records the commands it receives."""

    def __init__(self, endpoint, shape=(30, 50, 3), beams=8):
        self.session = open_session(SessionOptions(listen=(endpoint,)))
        self.keys = protocol.Keys()
        self.shape, self.beams = shape, beams
        self.commands = []
        self.publishers = {t: self.session.declare_publisher(getattr(self.keys, t)) for t in ("camera", "scan")}
        self.subscriber = self.session.declare_subscriber(self.keys.cmd_vel, self._on_command)
        self.seq = 0

    def _on_command(self, sample):
        self.commands.append(protocol.decode(sample.payload.to_bytes(), str(sample.encoding), protocol.TWIST_STAMPED))

    def publish(self):
        import zenoh

        self.seq += 1
        meta = protocol.pack_meta(self.seq, protocol.now_ns())
        image = np.random.default_rng(self.seq).integers(0, 256, self.shape, dtype=np.uint8)
        for topic, message in (("camera", protocol.CameraFrame(image)), ("scan", protocol.Scan(np.full(self.beams, 0.3, np.float32)))):
            payload, encoding = protocol.encode(message)
            self.publishers[topic].put(payload, encoding=zenoh.Encoding(encoding), attachment=meta)

    def close(self):
        self.session.close()


def test_camera_of_the_wrong_size_stops_the_runtime_with_one_error_line(endpoint):
    robot = FakeRobot(endpoint, shape=(60, 80, 3))
    process = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint)
    try:
        assert wait_until(lambda: (robot.publish() or True) and process.poll() is not None, timeout=30, every=0.1)
        output = process.stdout.read()
        assert process.returncode == 2, output
        assert "camera sends 80x60 rgb8, the model expects 50x30" in output and "Traceback" not in output
    finally:
        process.kill()
        robot.close()


def test_stale_frames_stop_the_robot_and_fresh_ones_resume_it(endpoint):
    import io

    from agent.runtime import OnnxPolicy, Runtime

    robot = FakeRobot(endpoint)
    log = io.StringIO()
    with open_session(SessionOptions(connect=(endpoint,))) as session:
        runtime = Runtime(session, protocol.Keys(), OnnxPolicy(MODEL), status_every_s=0, out=log)
        stop = threading.Event()
        thread = threading.Thread(target=runtime.run, kwargs={"should_stop": stop.is_set})
        thread.start()
        try:
            for _ in range(10):
                robot.publish()
                time.sleep(0.2)
            assert wait_until(lambda: runtime.stats.decisions >= 8)
            moving = [c for c in robot.commands if c.linear != 0.0 or c.angular != 0.0]
            assert moving
            count = len(robot.commands)
            time.sleep(1.2)  # no frames for 6 periods: over the 2.5-period limit
            assert "stopping the robot until frames return" in log.getvalue()
            assert all(c.linear == 0.0 and c.angular == 0.0 for c in robot.commands[count + 1 :])
            decisions = runtime.stats.decisions
            for _ in range(5):
                robot.publish()
                time.sleep(0.2)
            assert wait_until(lambda: runtime.stats.decisions >= decisions + 4)
            assert "frames are back" in log.getvalue()
        finally:
            stop.set()
            thread.join(10)
            runtime.close()
    assert robot.commands[-1].linear == 0.0 and robot.commands[-1].angular == 0.0  # stopped on exit
    robot.close()


def test_the_runtime_keeps_only_recent_latencies(endpoint, monkeypatch):
    """A robot left driving for days must not grow: counts go on, latencies are a window."""
    from agent import runtime as runtime_module

    monkeypatch.setattr(runtime_module, "LATENCY_HISTORY", 5)
    robot = FakeRobot(endpoint)
    with open_session(SessionOptions(connect=(endpoint,))) as session:
        runtime = runtime_module.Runtime(session, protocol.Keys(), runtime_module.OnnxPolicy(MODEL), status_every_s=0)
        thread = threading.Thread(target=runtime.run, kwargs={"max_steps": 12})
        thread.start()
        try:
            deadline = time.monotonic() + 20  # the first frames may come before the sessions meet
            while thread.is_alive() and time.monotonic() < deadline:
                robot.publish()
                time.sleep(0.05)
        finally:
            thread.join(10)
            runtime.close()
    robot.close()
    assert runtime.stats.decisions == 12
    assert len(runtime.stats.latencies_ms) == len(runtime.stats.decision_ms) == len(runtime._window) == 5  # no status lines: no clearing


def test_sigterm_and_sigint_publish_a_stop_and_exit_cleanly(endpoint):
    for sig in (signal.SIGINT, signal.SIGTERM):
        robot = FakeRobot(endpoint)
        process = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint, "--status-every", "0")
        try:
            assert wait_until(lambda: (robot.publish() or True) and len(robot.commands) > 3, timeout=30, every=0.1)
            process.send_signal(sig)
            process.wait(20)
            assert process.returncode == (130 if sig == signal.SIGINT else 0), process.stdout.read()  # Ctrl-C: interrupted, as every command
            assert wait_until(lambda: robot.commands[-1].linear == 0.0 and robot.commands[-1].angular == 0.0, timeout=5)
        finally:
            process.kill()
            robot.close()


@pytest.mark.slow
def test_end_to_end_over_zenoh_scores_within_10_percent_of_in_process(endpoint):
    from agent.evaluation import evaluate
    from agent.runtime import OnnxPolicy
    from agent.wire_score import WireScorer
    from sim import RoadEnv

    steps = 250
    in_process = evaluate(RoadEnv(), OnnxPolicy(MODEL), steps, seed=0)
    sim = dqnbot_process("sim", "--realtime", "--speedup", "5", "--listen", endpoint, "--seed", "0", "--status-every", "0")
    runtime = dqnbot_process("run", "--model", str(MODEL), "--connect", endpoint, "--status-every", "0")
    try:
        with open_session(SessionOptions(connect=(endpoint,))) as session:
            scorer = WireScorer(session, protocol.Keys(), track_length=RoadEnv().track_length)
            time.sleep(1.0)
            wire = scorer.run(steps, timeout_s=20).metrics
            scorer.close()
    finally:
        for process in (runtime, sim):
            stop_process(process)
    assert in_process.paper_score > 0.8 * 10 * steps  # the shipped policy drives well
    assert abs(wire.paper_score - in_process.paper_score) <= 0.1 * abs(in_process.paper_score)
    assert wire.progress_m > 0.5 * in_process.progress_m


def test_the_status_says_no_latency_before_the_first_decision():
    from agent.runtime import latency_text

    assert latency_text([]) == "no latency yet"
    assert latency_text([1.0, 2.0, 3.0]) == "latency p50 2.00 ms, p99 2.98 ms"
