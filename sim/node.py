"""``dqnbot sim``: the simulator as a robot node on the wire, like the robot bridge.

Lockstep mode steps one control period per ``cmd_vel`` and publishes the sensors with that
command's sequence number; a queryable ``<ns>/sim/reset`` starts an episode (seed in, first
sensors out). Real-time mode runs at 1/T (times ``speedup``), holding the last command until
the watchdog (``watchdog_periods`` x T without a fresh command) stops the robot, and restarts
the robot after a collision. Both publish camera, scan, collision, odom and, simulator only,
the step's progress along the centre line.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

from robot_bridge import protocol
from robot_bridge.kinematics import wheels_to_twist
from robot_bridge.node import Node, StatusLine, decode_estop, decode_incoming
from robot_bridge.protocol import Keys, Meta
from robot_bridge.safety import CommandGate
from sim.config import SimConfig
from sim.env import RoadEnv

SENSOR_TOPICS = ("camera", "scan", "collision", "odom", "progress")  # the order they go out in (Publishers)


@dataclass
class NodeStats:
    steps: int = 0
    resets: int = 0
    overruns: int = 0


class SimNode(Node):
    def __init__(self, session, keys: Keys, config: SimConfig, lockstep: bool = True, seed: int | None = None,
                 speedup: float = 1.0, watchdog_periods: float = 2.5, status_every_s: float = 5.0):  # fmt: skip
        super().__init__(session, keys)
        self.config = config
        self.lockstep, self.speedup, self.seed = lockstep, speedup, seed
        self.period_s = config.motion.period_s / speedup
        self.env = RoadEnv(config)
        self.stats = NodeStats()
        self.gate = CommandGate(watchdog_periods * self.period_s, max_age_s=None)  # the bridge's own safety gate
        self.sensors = self.publishers(*SENSOR_TOPICS)
        self.subscribe("cmd_vel", "estop")
        self.serve("reset")
        self.status = StatusLine("dqnbot sim", status_every_s)
        self.sequencer = protocol.Sequencer()
        self._observation, _ = self.env.reset(seed=seed)
        self._bytes_out = 0
        self.announce("sim")

    # --- wire -------------------------------------------------------------------------
    def _messages(self, observation: dict, info: dict, collided: bool, progress_delta: float, stamp: int) -> dict:
        x, y, heading = info["pose"]
        return {
            "camera": protocol.CameraFrame(observation["camera"], stamp),
            "scan": protocol.Scan(observation["range"], self.config.ranges.min_m, self.config.ranges.max_m, stamp),
            "collision": protocol.Flag(collided),
            "odom": protocol.Odometry(x, y, heading, *self._wheel_twist(), stamp),
            "progress": protocol.Number(progress_delta),
        }

    def _reply_reset(self, item) -> None:
        seed = None
        try:
            request = json.loads(item.payload.decode() or "{}")
            seed = request.get("seed")
            if seed is not None and not isinstance(seed, int):
                raise ValueError("seed must be an integer")
        except (ValueError, UnicodeDecodeError, AttributeError) as error:
            self.counters.reject("reset", error)
            item.query.reply_err(f"bad reset request: {error}")
            item.query.drop()
            return
        self._observation, info = self.env.reset(seed=seed)
        self.gate.freshness.restart()
        self.stats.resets += 1
        try:
            meta = protocol.unpack_meta(item.attachment)
        except protocol.ProtocolError:
            meta = Meta(0, protocol.now_ns())
        for message in self._messages(self._observation, info, False, 0.0, meta.stamp_ns).values():
            payload, encoding = protocol.encode(message)
            item.query.reply(self.keys.reset, payload, encoding=encoding, attachment=meta.attachment())
        item.query.drop()  # the query is complete: the asker stops waiting now, not at its timeout

    def _handle(self, item) -> Meta | None:
        """Process one inbox item; returns the command's meta when a command was accepted."""
        if item.topic == "reset":
            self._reply_reset(item)
            return None
        if item.topic == "estop":
            engaged = decode_estop(item, self.counters)
            if engaged is not None:
                self.gate.set_estop(engaged)
            return None
        decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters)
        if decoded is None:
            return None
        message, meta = decoded
        if not self.gate.offer(message, meta):
            self.counters.out_of_order = self.gate.freshness.out_of_order
            return None
        return meta

    def _twist(self) -> tuple[float, float]:
        """What the robot does now: the last command in lockstep, the gate's output in real time."""
        if self.lockstep:
            return (0.0, 0.0) if self.gate.estopped else (self.gate.command.linear, self.gate.command.angular)
        state = self.gate.output()
        return state.linear, state.angular

    def _wheel_twist(self) -> tuple[float, float]:
        """What the robot's wheels do now, within its limits: the odometry's twist."""
        wheels = self.env.sim.wheels
        linear, angular = wheels_to_twist(wheels.left[0], wheels.right[0], self.config.drive)
        return float(linear), float(angular)

    # --- simulation ---------------------------------------------------------------------
    def _step(self, meta: Meta) -> None:
        self._observation, _, collided, truncated, info = self.env.step_twist(*self._twist())
        self.stats.steps += 1  # before the reply, so that whoever has the reply also sees the count
        self._bytes_out += self.sensors.put(self._messages(self._observation, info, collided, info["progress_delta"], meta.stamp_ns), meta)
        if (collided or truncated) and not self.lockstep:  # like a robot put back on the road
            self._observation, _ = self.env.reset()

    def _status(self, started: float) -> None:
        rate = self.stats.steps / max(1e-9, time.monotonic() - started)
        c = self.counters
        self.status.print(
            f"{'lockstep' if self.lockstep else 'real-time'} | {self.stats.steps} steps ({rate:.1f}/s), {self.stats.resets} resets | "
            f"rejected {c.rejected}, out of order {c.out_of_order}, inbox overflow {self.inbox.overflow}, "
            f"clamped to the robot's limits {int(self.env.sim.clamped.sum())}"
            + (f", overruns {self.stats.overruns}" if not self.lockstep else "")
            + (f", watchdog stops {self.gate.watchdog_stops}" if not self.lockstep else "")
            + (" | E-STOP" if self.gate.estopped else "")
        )

    def run(self, max_steps: int | None = None, should_stop=lambda: False) -> NodeStats:
        started = time.monotonic()
        next_tick = started + self.period_s
        while not should_stop() and (max_steps is None or self.stats.steps < max_steps):
            if self.status.due():
                self._status(started)
            if self.lockstep:
                item = self.inbox.get(timeout=0.1)
                if item is not None and (meta := self._handle(item)) is not None:
                    self._step(meta)
                continue
            item = self.inbox.get(timeout=next_tick - time.monotonic())
            if item is not None:
                self._handle(item)
                continue
            now = time.monotonic()
            self._step(self.sequencer.next())
            next_tick += self.period_s
            if now - next_tick > self.period_s:
                self.stats.overruns += 1
                next_tick = now + self.period_s
        self._status(started)
        return self.stats
