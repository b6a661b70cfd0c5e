"""The simulator as a gymnasium environment: one robot, raw sensors, the paper's four actions."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from robot_bridge.tomlconfig import replace
from sim.config import SimConfig
from sim.core import Simulation
from sim.render import base_map, draw_robot
from sim.track import track_overrides


def observation_space(config: SimConfig) -> spaces.Dict:
    """Dict(camera: uint8 (H, W, 3), range: float32 metres, +inf where nothing is in range)."""
    return spaces.Dict(
        {
            "camera": spaces.Box(0, 255, config.image_shape, np.uint8),
            "range": spaces.Box(0.0, np.inf, (config.ranges.count,), np.float32),
        }
    )


def checked_action(space: spaces.Discrete, action) -> int:
    """``action`` as an index into the action table; ValueError if ``space`` does not hold it.
    A plain int is checked by hand: gymnasium's general test costs 20 times as much."""
    if not (type(action) is int and 0 <= action < space.n or space.contains(action)):
        raise ValueError(f"action must be 0, 1, 2 or 3, got {action!r}")
    return int(action)


def resolve_config(config: SimConfig | None, track: str | None) -> SimConfig:
    config = config or SimConfig()
    if track is not None and track != config.track.name:
        config = replace(config, {"track": track_overrides(track)})
    return config


class RoadEnv(gym.Env):
    """A two-wheeled robot on a road; terminated on touching a wall, truncated at max_episode_steps.

    ``info`` carries ``collision``, ``far``, ``pose`` (x, y, heading), ``progress`` (metres
    along the centre line this episode, signed), ``progress_delta`` and ``laps``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, config: SimConfig | None = None, render_mode: str | None = None, track: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.config = resolve_config(config, track)
        self.render_mode = render_mode
        self.sim = Simulation(self.config, 1)
        self.observation_space = observation_space(self.config)
        self.action_space = spaces.Discrete(4)
        self._trail: list[np.ndarray] = []
        self._map: np.ndarray | None = None

    @property
    def track_length(self) -> float:
        return self.sim.track.length

    def observe(self) -> dict[str, np.ndarray]:
        """What the robot senses where it is now: this step's camera frame (its noise fixed by the episode and the step) and ranges."""
        return {"camera": self.sim.images()[0], "range": self.sim.ranges[0].astype(np.float32)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.sim.restart(0, self.np_random, seed)
        self._trail = [self.sim.poses()[0].copy()]
        return self.observe(), self.sim.info(0)

    def place(self, x: float, y: float, heading_deg: float) -> dict[str, np.ndarray]:
        """Put the robot at (x m, y m, heading deg), as a person would set it down; returns what
        it senses there. Raises ValueError where it does not fit on the road."""
        if self.sim.track.clearance(x, y) < self.config.robot.body_radius_m:
            raise ValueError(f"the robot does not fit on the road at {x}, {y} (the arena is {self.config.track.arena_m} m square)")
        self.sim.place(0, x, y, math.radians(heading_deg), self.np_random)
        self._trail = [self.sim.poses()[0].copy()]
        return self.observe()

    def step(self, action):
        linear, angular = self.sim.actions[checked_action(self.action_space, action)]
        return self.step_twist(linear, angular)

    def step_twist(self, linear: float, angular: float):
        """One control period holding any twist (m/s, rad/s), as ``cmd_vel`` carries; returns what step does."""
        result = self.sim.step_velocities(np.array([linear]), np.array([angular]), [self.np_random])
        self._trail.append(self.sim.poses()[0].copy())
        terminated = bool(result.collided[0])
        truncated = bool(self.sim.episode_steps[0] >= self.config.max_episode_steps) and not terminated
        return self.observe(), float(result.reward[0]), terminated, truncated, self.sim.info(0, result)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._map is None:
            self._map = base_map(self.sim.track)
        return draw_robot(
            self._map.copy(),
            self.sim.track,
            self.sim.poses()[0],
            self.config.robot.body_radius_m,
            self.sim.range_angles,
            self.sim.ranges[0],
            self.config.ranges.max_m,
            np.array(self._trail),
        )
