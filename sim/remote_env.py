"""A gymnasium env that drives a robot node over zenoh in lockstep, with RoadEnv's spaces.

``reset`` queries ``<ns>/sim/reset``; ``step`` publishes the action's twist on ``cmd_vel`` with
a sequence number and waits for camera, scan, collision, odom and progress carrying that
number. Rewards are computed here with the simulator's own reward function, so an episode
over the wire scores exactly as in-process. Every wait has a timeout: a node that is gone
raises :class:`RobotNotResponding`, and a restarted node is picked up by the next ``reset``.
"""

from __future__ import annotations

import json
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.node import Node, decode_incoming
from robot_bridge.session import SessionOptions, open_session
from sim.config import SimConfig
from sim.reward import is_backward, is_far, rewards
from sim.env import checked_action, observation_space

REPLY_TOPICS = {protocol.IMAGE: "camera", protocol.LASER_SCAN: "scan", protocol.BOOL: "collision", protocol.ODOMETRY: "odom", protocol.FLOAT64: "progress"}
SENSOR_TOPICS = ("camera", "scan", "collision", "odom", "progress")


class RobotNotResponding(UserError, TimeoutError):
    """No answer from the robot node within the timeout."""


class ZenohRoadEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, options: SessionOptions, config: SimConfig | None = None, timeout_s: float = 2.0):
        self.config = config or SimConfig()
        self.keys = options.keys
        self.timeout_s = timeout_s
        self.observation_space = observation_space(self.config)
        self.action_space = spaces.Discrete(4)
        self.actions = self.config.motion.table()
        self.session = open_session(options)
        self.node = Node(self.session, self.keys)
        self.inbox, self.counters = self.node.inbox, self.node.counters
        self.commands = self.node.publishers("cmd_vel")
        self.node.subscribe(*SENSOR_TOPICS)
        self.node.announce("trainer")
        self.sequencer = protocol.Sequencer()  # the node forgets the command sequence at every reset
        self.stale_samples = 0
        self._progress = 0.0
        self._steps = 0

    @property
    def track_length(self) -> float:
        from sim.track import build_track

        return build_track(self.config.track).length

    def _observation(self, messages: dict) -> dict[str, np.ndarray]:
        camera, scan = messages["camera"].image, messages["scan"].ranges_m
        if camera.shape != self.observation_space["camera"].shape:
            raise UserError(f"the robot's camera sends {camera.shape}, this env expects {self.observation_space['camera'].shape}")
        if scan.shape != self.observation_space["range"].shape:
            raise UserError(f"the robot's scan has {len(scan)} beams, this env expects {self.observation_space['range'].shape[0]}")
        return {"camera": camera, "range": scan.astype(np.float32)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        import zenoh

        super().reset(seed=seed)
        meta = self.sequencer.next()
        replies = self.session.get(
            self.keys.reset, payload=json.dumps({"seed": seed}).encode(), attachment=meta.attachment(), timeout=self.timeout_s,
            consolidation=zenoh.ConsolidationMode.NONE,  # every reply is on the same key: keep them all
        )  # fmt: skip
        messages: dict[str, object] = {}
        for reply in replies:
            if reply.ok is None:
                raise UserError(f"the robot node refused the reset: {reply.err.payload.to_bytes().decode(errors='replace')}")
            sample = reply.ok
            msgtype = str(sample.encoding).partition(";")[2]
            if msgtype in REPLY_TOPICS:
                messages[REPLY_TOPICS[msgtype]] = protocol.decode(sample.payload.to_bytes(), str(sample.encoding), msgtype)
        if not {"camera", "scan", "odom"} <= messages.keys():
            raise RobotNotResponding(f"no robot node answered {self.keys.reset} within {self.timeout_s} s (is 'dqnbot sim' running, with matching --connect/--listen?)")
        self._progress, self._steps = 0.0, 0
        return self._observation(messages), self._info(messages)

    def _info(self, messages: dict, extra: dict | None = None) -> dict:
        odom = messages["odom"]
        return {"pose": np.array([odom.x, odom.y, odom.heading]), "progress": self._progress, **(extra or {})}

    def _await(self, seq: int) -> dict:
        """The five sensor messages carrying ``seq``; older samples are dropped and counted."""
        messages: dict[str, object] = {}
        deadline = time.monotonic() + self.timeout_s
        while len(messages) < len(SENSOR_TOPICS):
            item = self.inbox.get(timeout=deadline - time.monotonic())
            if item is None:
                raise RobotNotResponding(
                    f"the robot node did not answer command {seq} within {self.timeout_s} s (got {sorted(messages) or 'nothing'}); "
                    "it may have stopped: reset() reconnects once it is back"
                )
            decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters)
            if decoded is None:
                continue
            message, meta = decoded
            if meta.seq != seq:
                self.stale_samples += 1
                continue
            messages[item.topic] = message
        return messages

    def step(self, action):
        linear, angular = self.actions[checked_action(self.action_space, action)]
        meta = self.sequencer.next()
        self.commands.put({"cmd_vel": protocol.Command(float(linear), float(angular), meta.stamp_ns)}, meta)
        messages = self._await(meta.seq)
        collided = messages["collision"].value
        delta = messages["progress"].value
        observation = self._observation(messages)
        far = bool(is_far(observation["range"], self.config.reward))
        backward = bool(is_backward(linear))
        reward, paper = rewards(self.config.reward, far, backward, collided, delta)
        self._progress += delta
        self._steps += 1
        truncated = self._steps >= self.config.max_episode_steps and not collided
        info = self._info(messages, {"collision": collided, "far": far, "progress_delta": delta, "paper_reward": float(paper), "backward": backward})
        info["progress"] = self._progress
        return observation, float(reward), collided, truncated, info

    def close(self) -> None:
        if self.session is not None:
            self.node.close()
            self.session.close()
            self.session = None
