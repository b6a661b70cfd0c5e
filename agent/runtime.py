"""``dqnbot run``: drive any robot, simulated or real, with an exported policy. No torch.

A loop of small parts, donkeycar style: **sensors** (the latest camera frame and scan from
zenoh, stale and out-of-order samples dropped), **policy** (the training pipeline's numpy
preprocessing, then onnxruntime), **command** (the action's twist on ``cmd_vel``, with a
sequence number; then the decision itself, its Q-values, action and latency, on
``policy/decision`` for viewers and recordings) and a **supervisor** that ticks every period T: it stops the robot when
frames stop coming (about 2.5 T), warns when the loop overruns its period, and prints a
status line once a second. A decision is made as soon as a new frame arrives, at most one
per frame, so the latency from frame to command is the loop's own work.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.preprocess import ObservationConfig, RobotFrames
from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.modelspec import ModelError, ModelSpec
from robot_bridge.node import Node, StatusLine, decode_incoming
from robot_bridge.protocol import Keys


class OnnxPolicy:
    """An exported model with its own preprocessing: camera image in, action out."""

    def __init__(self, path: str | Path, threads: int = 1):
        import onnxruntime

        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        try:
            self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as error:
            raise ModelError(f"{path}: not a loadable ONNX model ({type(error).__name__})") from None
        self.spec = ModelSpec.from_metadata(self.session.get_modelmeta().custom_metadata_map, str(path))
        self.input_name = self.session.get_inputs()[0].name
        h, w = self.spec.frame_shape
        self.frames = RobotFrames(ObservationConfig(self.spec.frame_stack, h, w, self.spec.equalize), tuple(self.spec.image_shape))
        self.table = np.array([[a["linear"], a["angular"]] for a in self.spec.actions])

    def q_values(self, stacks: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: stacks})[0]

    def reset(self) -> None:
        self.frames.reset()

    def think(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The Q-values, one per action, of the frame stack this observation completes."""
        return self.q_values(self.frames(observation["camera"]))[0]

    def __call__(self, observation: dict[str, np.ndarray]) -> int:
        return int(self.think(observation).argmax())


def decision_latency(policy: OnnxPolicy, repeats: int) -> dict:
    """One decision's time in ms (preprocessing and inference), back to back and, as on a robot,
    after an idle control period with cold caches: ``dqnbot bench-runtime``."""
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (64, *policy.spec.image_shape), dtype=np.uint8)
    for image in images[:10]:
        policy({"camera": image})

    def decisions_ms(count: int, idle_s: float) -> np.ndarray:
        times = np.empty(count)
        for i in range(count):
            time.sleep(idle_s)
            start = time.perf_counter()
            policy({"camera": images[i % len(images)]})
            times[i] = time.perf_counter() - start
        return 1000 * times

    back_to_back = decisions_ms(repeats, 0.0)
    period_s = policy.spec.period_s
    at_period = decisions_ms(max(10, min(repeats, int(5.0 / period_s))), period_s)
    return {
        "decision_ms_p50": round(float(np.percentile(back_to_back, 50)), 4), "decision_ms_p99": round(float(np.percentile(back_to_back, 99)), 4),
        "period_s": period_s, "decision_after_idle_period_ms_p50": round(float(np.percentile(at_period, 50)), 4),
    }  # fmt: skip


def check_sensors(spec: ModelSpec, camera: protocol.CameraFrame | None, scan: protocol.Scan | None) -> None:
    """Refuse to drive a robot whose sensors do not match what the model was trained on."""
    if camera is not None and list(camera.image.shape) != list(spec.image_shape):
        raise ModelError(f"the robot's camera sends {camera.image.shape[1]}x{camera.image.shape[0]} rgb8, the model expects {spec.image_shape[1]}x{spec.image_shape[0]}")
    if scan is not None and len(scan.ranges_m) != spec.range_count:
        raise ModelError(f"the robot's scan has {len(scan.ranges_m)} beams, the model was trained with {spec.range_count}")


def latency_text(latencies_ms) -> str:
    """"latency p50 X ms, p99 Y ms", or "no latency yet" before the first decision."""
    if len(latencies_ms) == 0:
        return "no latency yet"
    p50, p99 = np.percentile(latencies_ms, [50, 99])
    return f"latency p50 {p50:.2f} ms, p99 {p99:.2f} ms"


LATENCY_HISTORY = 100_000  # decisions whose latencies are kept: 5.5 hours at 5 Hz, about 3 MB per history


def _recent() -> deque:
    return deque(maxlen=LATENCY_HISTORY)


class NoFrames(UserError):
    """No camera frame came at all: nothing to drive."""


@dataclass
class RuntimeStats:
    """Counts since the start; latencies of the last LATENCY_HISTORY decisions, so that a robot
    left driving for days does not grow without bound."""

    decisions: int = 0
    stale_stops: int = 0
    overruns: int = 0
    latencies_ms: deque = field(default_factory=_recent)  # camera sample arrival to cmd_vel published
    decision_ms: deque = field(default_factory=_recent)  # of which: preprocessing, inference and publishing


class Runtime(Node):
    def __init__(self, session, keys: Keys, policy: OnnxPolicy, stale_periods: float = 2.5, status_every_s: float = 1.0, out=None):
        super().__init__(session, keys)
        self.policy = policy
        self.out = sys.stderr if out is None else out  # looked up now, not when the module was imported
        self.period_s = policy.spec.period_s
        self.stale_s = stale_periods * self.period_s
        self.camera_order = protocol.Freshness()
        self.stats = RuntimeStats()
        self.sequencer = protocol.Sequencer()
        self.commands = self.publishers("cmd_vel")
        self.decisions = self.publishers("decision")  # its own, so that cmd_vel leaves alone and at once
        self.decision_sequencer = protocol.Sequencer()
        self.subscribe("camera", "scan", "collision")
        self.status = StatusLine("dqnbot run", status_every_s, out)
        self.last_frame_at = -np.inf
        self.stopped_for_staleness = False
        self._checks = {"camera": lambda frame: check_sensors(policy.spec, frame, None), "scan": lambda scan: check_sensors(policy.spec, None, scan)}
        self._window = _recent()  # latencies since the last status line (bounded: status lines may be off)
        self.announce("runtime")

    # --- parts ----------------------------------------------------------------------------
    def publish(self, linear: float, angular: float, frame_stamp_ns: int | None = None) -> None:
        """cmd_vel, its header stamped with the capture stamp of the frame it was decided on
        (so the robot can time capture to duty cycle), or with now for a stop."""
        meta = self.sequencer.next()
        self.commands.put({"cmd_vel": protocol.Command(linear, angular, meta.stamp_ns if frame_stamp_ns is None else frame_stamp_ns)}, meta)

    def stop_robot(self) -> None:
        self.publish(0.0, 0.0)

    def decide(self, frame: protocol.CameraFrame, arrived: float, frame_seq: int) -> None:
        started = time.perf_counter()
        q_values = self.policy.think({"camera": frame.image})
        action = int(q_values.argmax())
        linear, angular = self.policy.table[action]
        self.publish(float(linear), float(angular), frame.stamp_ns)
        published = time.perf_counter()
        latency_ms = 1000 * (published - arrived)
        self.stats.decisions += 1
        self.stats.latencies_ms.append(latency_ms)
        self.stats.decision_ms.append(1000 * (published - started))
        self._window.append(latency_ms)
        meta = self.decision_sequencer.next()
        self.decisions.put({"decision": protocol.Decision(q_values, action, frame_seq, latency_ms, meta.stamp_ns)}, meta)

    def handle(self, item) -> None:
        # A sample the model cannot use is dropped like a malformed one; a robot that sends only such stops the runtime.
        decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters, self._checks.get(item.topic))
        if decoded is None:
            if item.topic == "camera" and self.stats.decisions == 0 and self.counters.by_topic["camera"] >= 5:
                raise ModelError(f"the robot's camera samples cannot be used ({self.counters.last_reject})")
            return
        message, meta = decoded
        if item.topic == "scan":
            return  # checked against the model above; the policy drives from the camera alone
        if item.topic == "collision":
            if message.value:  # the episode ended: the next frame starts a new stack
                self.policy.reset()
        elif self.camera_order.accept(meta):
            self.last_frame_at = time.monotonic()
            if self.stopped_for_staleness:
                print("dqnbot run: camera frames are back, driving again", file=self.out, flush=True)
                self.stopped_for_staleness = False
                self.policy.reset()
            self.decide(message, item.arrived, meta.seq)
        else:
            self.counters.out_of_order = self.camera_order.out_of_order

    def supervise(self, now: float) -> None:
        if now - self.last_frame_at > self.stale_s:
            if not self.stopped_for_staleness:
                waited = "no camera frame yet" if not np.isfinite(self.last_frame_at) else f"no camera frame for {now - self.last_frame_at:.1f} s"
                print(f"dqnbot run: {waited}: stopping the robot until frames return", file=self.out, flush=True)
                self.stats.stale_stops += 1
                self.stopped_for_staleness = True
            self.stop_robot()
        if self.status.due():
            self.status.print(
                f"{len(self._window) / self.status.every_s:.1f} decisions/s | {latency_text(self._window)} | dropped: {self.counters.rejected} malformed, "
                f"{self.counters.out_of_order} out of order | overruns {self.stats.overruns}" + (" | STOPPED (stale)" if self.stopped_for_staleness else "")
            )
            self._window.clear()

    def run(self, max_steps: int | None = None, should_stop=lambda: False, first_frame_timeout_s: float | None = None) -> RuntimeStats:
        """Decide on each camera frame until stopped; raises NoFrames if none has come ``first_frame_timeout_s`` after the start."""
        started = time.monotonic()
        next_tick = started + self.period_s
        try:
            while not should_stop() and (max_steps is None or self.stats.decisions < max_steps):
                item = self.inbox.get(timeout=next_tick - time.monotonic())
                if item is not None:
                    self.handle(item)
                now = time.monotonic()
                if now >= next_tick:
                    if first_frame_timeout_s is not None and not np.isfinite(self.last_frame_at) and now - started > first_frame_timeout_s:
                        raise NoFrames(f"no camera frame in {first_frame_timeout_s:g} s")
                    self.supervise(now)
                    late = now - next_tick
                    if late > self.period_s:
                        self.stats.overruns += 1
                        print(f"dqnbot run: the loop overran its {1000 * self.period_s:.0f} ms period by {1000 * late:.0f} ms", file=self.out, flush=True)
                        next_tick = now
                    next_tick += self.period_s
        finally:
            self.stop_robot()
        return self.stats
