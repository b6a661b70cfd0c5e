"""Score a robot from what it publishes: the paper's score over N control steps, on the wire.

Listens to scan, collision and odom (and the simulator's progress, when there is one) and
groups them by sequence number: one complete group is one control step. The reward is the
simulator's own function (``sim.reward``), with "backward" read from the velocity odom reports
(the simulator's wheels', or the bridge's): the wire carries no other record of the command.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from agent.evaluation import EvalMetrics, Tally
from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.node import Node, decode_incoming
from robot_bridge.protocol import Keys
from sim.config import RewardConfig
from sim.reward import is_backward, is_far, rewards

TOPICS = ("scan", "collision", "odom", "progress")
REQUIRED = {"scan", "collision", "odom"}


@dataclass
class WireScore:
    metrics: EvalMetrics
    path: np.ndarray = field(repr=False)  # (steps, 3) x, y, heading from odom


class WireScorer(Node):
    def __init__(self, session, keys: Keys, reward: RewardConfig | None = None, track_length: float | None = None):
        self.reward = reward or RewardConfig()
        self.track_length = track_length
        super().__init__(session, keys)
        self.subscribe(*TOPICS)

    def run(self, steps: int, timeout_s: float = 5.0, progress=None) -> WireScore:
        pending: dict[int, dict] = {}
        tally = Tally()
        path = []
        required = set(REQUIRED)  # the simulator also sends progress: from the first one on, wait for it too
        last_seen = time.monotonic()
        while tally.steps < steps:
            item = self.inbox.get(timeout=0.2)
            if item is None:
                if time.monotonic() - last_seen > timeout_s:
                    raise UserError(f"no complete sensor set for {timeout_s} s after {tally.steps} steps: is the robot publishing?")
                continue
            last_seen = time.monotonic()
            decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters)
            if decoded is None:
                continue
            message, meta = decoded
            if item.topic == "progress" and "progress" not in required:
                required.add("progress")
                pending.clear()  # groups so far could not know they lacked it
                continue
            group = pending.setdefault(meta.seq, {})
            group[item.topic] = message
            if not required <= group.keys():
                continue
            del pending[meta.seq]
            for old in [s for s in pending if s < meta.seq]:  # a group that never completed
                del pending[old]
            scan, collided, odom = group["scan"], group["collision"].value, group["odom"]
            far = bool(is_far(scan.ranges_m, self.reward))
            delta = group["progress"].value if "progress" in group else 0.0
            backward = bool(is_backward(odom.linear))
            reward, paper_reward = rewards(self.reward, far, backward, collided, delta)
            info = {"paper_reward": paper_reward, "collision": collided, "far": far, "backward": backward, "progress_delta": delta}
            tally.add(float(reward), info, self.track_length)
            path.append((odom.x, odom.y, odom.heading))
            if progress is not None:
                progress(tally.steps)
        metrics = tally.metrics()
        return WireScore(metrics, np.array(path))
