"""The simulation of N robots on one track, stepped together; the envs are thin faces over it.

Robot ``i`` draws its restarts and noise from the generator passed for it, so N robots
stepped here match N single simulations with the same seeds exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from robot_bridge.kinematics import SlewLimiter, fastest_twist, twist_to_wheels, wheels_to_twist
from sim.camera import CameraRig
from sim.config import RewardConfig, SimConfig
from sim.physics import PhysicsWorld, substeps_for
from sim.sensors import RangeSensors
from sim.track import build_track


@dataclass
class StepResult:
    collided: np.ndarray  # (N,) bool: touched a wall this step; the step is terminal
    far: np.ndarray  # (N,) bool: every range sensor reads at least far_distance_m
    reward: np.ndarray  # (N,) float64
    progress_delta: np.ndarray  # (N,) metres along the centre line this step, signed
    paper_reward: np.ndarray  # (N,) the reward without the progress payment: the paper's score


def is_far(ranges: np.ndarray, config: RewardConfig) -> np.ndarray:
    """Every beam reads at least far_distance_m; judged on float32 readings, as sent on the wire."""
    return (np.asarray(ranges, dtype=np.float32) >= np.float32(config.far_distance_m)).all(axis=-1)


def rewards(config: RewardConfig, far, backward, collided, progress_delta) -> tuple[np.ndarray, np.ndarray]:
    """(reward, paper reward): the paper's terms added, -20 alone on collision, plus the progress payment."""
    paper = np.where(far, config.far, config.otherwise) + np.where(backward, config.backward, 0.0)
    paper = np.where(collided, config.collision, paper)
    reward = np.where(collided, paper, paper + config.progress_per_m * np.asarray(progress_delta))
    return reward, paper


class Simulation:
    def __init__(self, config: SimConfig, num_robots: int = 1):
        self.config = config
        self.num_robots = num_robots
        self.track = build_track(config.track)
        self.actions = config.motion.table()
        substeps = substeps_for(config.robot, *fastest_twist(config.drive), config.motion.period_s)
        self.physics = PhysicsWorld(self.track, config.robot, num_robots, substeps)
        self.wheels = SlewLimiter(config.drive, (num_robots,))  # the wheels' speeds, m/s
        self.clamped = np.zeros(num_robots, np.int64)  # commands the robot's limits changed, per robot
        self._poses = np.zeros((num_robots, 3))
        self.cameras = CameraRig(config.cameras, config.robot, self.track)
        self.range_sensors = RangeSensors(config.ranges, config.robot, self.track)
        self.range_angles = self.range_sensors.angles
        self.track_index = np.zeros(num_robots, np.intp)
        self.progress = np.zeros(num_robots)  # metres along the road since the episode began
        self.episode_steps = np.zeros(num_robots, np.int64)
        self.ranges = np.full((num_robots, config.ranges.count), np.inf)
        clearance = np.array([self.track.clearance(x, y) for x, y in self.track.centerline])
        self._restart_indices = np.flatnonzero(clearance >= config.restart.min_clearance_m)
        if len(self._restart_indices) == 0:
            raise ValueError(f"no point of track {config.track.name!r} has {config.restart.min_clearance_m} m of clearance for restarts")

    def poses(self) -> np.ndarray:
        """(N, 3): x, y, heading of every robot (a view; copy to keep)."""
        return self._poses

    def restart(self, i: int, rng: np.random.Generator) -> None:
        """Put robot ``i`` near the centre line, facing along it, far from the walls."""
        cfg, track = self.config.restart, self.track
        while True:
            k = int(self._restart_indices[rng.integers(len(self._restart_indices))])
            lateral = rng.uniform(-cfg.lateral_m, cfg.lateral_m)
            heading = track.tangent_angle[k] + math.radians(rng.uniform(-cfg.heading_deg, cfg.heading_deg))
            normal = track.tangent_angle[k] + math.pi / 2
            x = track.centerline[k, 0] + lateral * math.cos(normal)
            y = track.centerline[k, 1] + lateral * math.sin(normal)
            if track.clearance(x, y) >= cfg.min_clearance_m:
                break
        self.physics.place(i, x, y, heading)
        self.wheels.reset(i)
        self._poses[i] = (x, y, heading)
        self.track_index[i] = k
        self.progress[i] = 0.0
        self.episode_steps[i] = 0
        self.ranges[i] = self._read_ranges(np.array([i]), {i: rng})[0]

    def _read_ranges(self, robots: np.ndarray, rngs: Mapping[int, np.random.Generator] | list[np.random.Generator]) -> np.ndarray:
        """(len(robots), count) metres from the body's edge to the nearest wall along each sensor."""
        ranges = self.range_sensors.read(self.poses()[robots])
        std, cfg = self.config.noise.range_std_m, self.config.ranges
        if std > 0:
            for k, i in enumerate(robots):
                finite = np.isfinite(ranges[k])
                ranges[k, finite] = np.maximum(ranges[k, finite] + rngs[i].normal(0.0, std, int(finite.sum())), cfg.min_m)
            ranges[ranges > cfg.max_m] = np.inf
        return ranges

    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]) -> StepResult:
        """One control period with each robot doing action ``actions[i]`` (0..3)."""
        v, w = self.actions[actions].T
        return self.step_velocities(v, w, rngs)

    def step_velocities(self, v: np.ndarray, w: np.ndarray, rngs: list[np.random.Generator]) -> StepResult:
        """One control period commanding linear ``v`` and angular ``w`` (any finite twist, as
        from cmd_vel), within the robot's limits as the bridge applies them: the twist clamped,
        each wheel's speed ramped at no more than the acceleration limit."""
        cfg = self.config
        v, w = np.array(v, dtype=np.float64), np.array(w, dtype=np.float64)
        if not (np.isfinite(v).all() and np.isfinite(w).all()):
            raise ValueError(f"a twist must be finite, got linear {v.tolist()}, angular {w.tolist()}")
        backward = v < 0
        left, right = twist_to_wheels(v, w, cfg.drive)
        limited = wheels_to_twist(left, right, cfg.drive)
        self.clamped += (np.abs(limited[0] - v) > 1e-9) | (np.abs(limited[1] - w) > 1e-9)
        if cfg.noise.wheel_speed_std > 0:
            for i in range(self.num_robots):
                scale = 1 + rngs[i].normal(0.0, cfg.noise.wheel_speed_std, 2)
                left[i] *= scale[0]
                right[i] *= scale[1]
        substeps = self.physics.substeps
        left, right = self.wheels.ramp(left, right, cfg.motion.period_s / substeps, substeps)
        collided = self.physics.drive(*wheels_to_twist(left, right, cfg.drive), cfg.motion.period_s)
        self.wheels.reset(collided)
        poses = self.physics.poses()
        for i in np.flatnonzero(collided):
            # Touching a wall ends the step where it began: the pose then depends on geometry
            # alone, never on how pymunk resolved the contact (which depends on its history).
            poses[i] = self._poses[i]
            self.physics.place(i, *poses[i])
        self._poses = poses
        self.ranges = self._read_ranges(np.arange(self.num_robots), rngs)
        delta = self.advance_progress(self._poses)
        self.episode_steps += 1
        far = is_far(self.ranges, cfg.reward)
        reward, paper = rewards(cfg.reward, far, backward, collided, delta)
        return StepResult(collided, far, reward, delta, paper)

    def snapshot(self) -> dict:
        """Everything that, with the robots' poses, decides what happens next (for checkpoints)."""
        return {
            "poses": self._poses.copy(),
            "track_index": self.track_index.copy(),
            "progress": self.progress.copy(),
            "episode_steps": self.episode_steps.copy(),
            "ranges": self.ranges.copy(),
            "wheels": np.stack([self.wheels.left, self.wheels.right]),
        }

    def restore(self, snapshot: dict) -> None:
        for i, pose in enumerate(snapshot["poses"]):
            self.physics.place(i, *pose)
        self._poses = np.array(snapshot["poses"], dtype=np.float64)
        self.track_index = np.array(snapshot["track_index"], dtype=np.intp)
        self.progress = np.array(snapshot["progress"], dtype=np.float64)
        self.episode_steps = np.array(snapshot["episode_steps"], dtype=np.int64)
        self.ranges = np.array(snapshot["ranges"], dtype=np.float64)
        self.wheels.left, self.wheels.right = np.array(snapshot.get("wheels", np.zeros((2, self.num_robots))), dtype=np.float64)

    def advance_progress(self, poses: np.ndarray) -> np.ndarray:
        """Move each robot's place on the centre line to ``poses``; the signed metres gained."""
        previous = self.track_index
        self.track_index = self.track.nearest_index(poses[:, 0], poses[:, 1], around=previous)
        length = self.track.length
        delta = self.track.arc_length[self.track_index] - self.track.arc_length[previous]
        delta = (delta + length / 2) % length - length / 2
        self.progress += delta
        return delta

    def images(self, rngs: list[np.random.Generator], robots: np.ndarray | None = None) -> np.ndarray:
        """(len(robots), H, W, 3) uint8 camera images at the current poses; all robots by default."""
        robots = np.arange(self.num_robots) if robots is None else robots
        poses = self.poses()[robots]
        images = self.cameras.render(poses)
        std = self.config.noise.pixel_std
        if std > 0:
            for k, i in enumerate(robots):
                noisy = images[k] + rngs[i].normal(0.0, std, images[k].shape)
                images[k] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return images

    def info(self, i: int, result: StepResult | None = None) -> dict:
        x, y, heading = self._poses[i]
        info = {
            "pose": np.array([x, y, heading]),
            "progress": float(self.progress[i]),
            "laps": float(self.progress[i] / self.track.length),
            "track_index": int(self.track_index[i]),
        }
        if result is not None:
            info.update(
                collision=bool(result.collided[i]),
                far=bool(result.far[i]),
                progress_delta=float(result.progress_delta[i]),
                paper_reward=float(result.paper_reward[i]),
            )
        return info
