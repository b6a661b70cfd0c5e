"""The simulation of N robots on one track, stepped together; the envs are thin faces over it.

Robot ``i`` draws its restarts, its wheels' noise and its episodes' noise keys from the
generator passed for it, so N robots stepped here match N single simulations with the same
seeds exactly.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot_bridge.kinematics import SlewLimiter, fastest_twist, twist_to_wheels, wheels_to_twist
from sim.camera import NUM_CLASSES, CameraRig, palette
from sim.config import SimConfig, TrackConfig
from sim.physics import PhysicsWorld, substeps_for
from sim.randomization import (FRAME_REPEAT, PIXEL_NOISE, STRENGTHS, Conditions, ImageEffects, add_range_noise, draw, expose, moved_camera,
                               step_uniforms)  # fmt: skip
from sim.reward import is_backward, is_far, rewards
from sim.sensors import RangeSensors
from sim.track import RANDOM, Track, build_track


LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601, as the observation's gray
# The randomised parts of a step, each run only where some robot's conditions need it.
STEP_PARTS = ("wheels", "frames", "repeats", "ranges", "exposure", "latency")


@dataclass
class StepResult:
    collided: np.ndarray  # (N,) bool: touched a wall this step; the step is terminal
    far: np.ndarray  # (N,) bool: every range sensor reads at least far_distance_m
    reward: np.ndarray  # (N,) float64
    progress_delta: np.ndarray  # (N,) metres along the centre line this step, signed
    paper_reward: np.ndarray  # (N,) the reward without the progress payment: the paper's score
    backward: np.ndarray  # (N,) bool: the command drove backward (sim.reward.is_backward)


def varying_roads(track: TrackConfig) -> bool:
    """Whether episodes draw their road from the pool of random roads."""
    return (track.name == RANDOM and track.seed < 0) or track.random_fraction > 0


def pooled_road(track: TrackConfig, k: int) -> TrackConfig:
    """Road ``k`` of the pool: its shape from seed k, its width drawn once for it."""
    width = np.random.default_rng([k, 0x3D7]).uniform(*track.random_width_m)
    return dataclasses.replace(track, name=RANDOM, seed=k, road_width_m=round(float(width), 3), random_fraction=0.0)


@lru_cache(maxsize=128)
def _restart_points(track: Track, min_clearance_m: float) -> np.ndarray:
    clearance = np.array([track.clearance(x, y) for x, y in track.centerline])
    return np.flatnonzero(clearance >= min_clearance_m)


class Simulation:
    """N robots on one track; with varying roads (``varying_roads``), one robot whose road
    changes with each episode (``RobotGroup`` steps N of them together)."""

    def __init__(self, config: SimConfig, num_robots: int = 1):
        self.config = config
        self.num_robots = num_robots
        self.varying_roads = varying_roads(config.track)
        if self.varying_roads and num_robots != 1:
            raise ValueError("a simulation whose road changes per episode holds one robot: step several with RobotGroup")
        self.actions = config.motion.table()
        self._substeps = substeps_for(config.robot, *fastest_twist(config.drive), config.motion.period_s)
        self.track: Track | None = None
        self._worlds: dict[Track, PhysicsWorld] = {}
        self._use_track(build_track(pooled_road(config.track, 0) if config.track.name == RANDOM and config.track.seed < 0 else config.track))
        self.wheels = SlewLimiter(config.drive, (num_robots,))  # the wheels' speeds, m/s
        self.clamped = np.zeros(num_robots, np.int64)  # commands the robot's limits changed, per robot
        self._poses = np.zeros((num_robots, 3))
        randomization = config.randomization
        # Domain randomisation: each robot's conditions for its episode, drawn at its restarts
        # from a generator of its own (see sim.randomization), narrowed by randomization_scale.
        self.randomization_scale = 1.0
        self.fixed_conditions: Conditions | None = None  # every episode in these instead (robustness tests)
        self.conditions = [Conditions() for _ in range(num_robots)]
        self._condition_rngs: list[np.random.Generator | None] = [None] * num_robots
        self._effects = ImageEffects(config.image_shape, num_robots)
        self._wheel_gain, self._wheel_bias = np.ones((num_robots, 2)), np.zeros((num_robots, 2))
        # what each robot's conditions ask of every step, as arrays, so that a step reads them
        # without a loop over the robots; the configured sensor noise comes on top
        noise = config.noise
        self._strengths = np.zeros(num_robots, STRENGTHS)
        self._strengths["pixel_noise"], self._strengths["range_noise_m"] = noise.pixel_std, noise.range_std_m
        # a step's pixel noise, frame repeats and range noise are a hash of the episode's key and the step (step_uniforms)
        self._noise_keys = np.arange(num_robots, dtype=np.uint64)  # drawn at restarts; until then, one per robot
        self._commands = np.zeros((num_robots, randomization.action_delay_steps[1] + 1, 2))  # newest first
        # Latency within a period: the first substeps of each period still head for the wheel
        # speeds of the period before (each robot's count in its strengths, from its latency_s)
        self._wheel_targets = np.zeros((num_robots, 2))  # the last period's left and right targets, m/s
        # Auto exposure (config.exposure): each robot's gain on the nominal exposure, its speed, and
        # its palette before the camera's response, which the gain changes every frame
        self._exposure_gain = np.ones(num_robots)
        self._exposure_speed = np.full(num_robots, config.exposure.speed)
        self._scene_colours = np.repeat(palette(config.appearance)[None], num_robots, axis=0)
        self._response = np.ones(num_robots, [("light", "f8", 3), ("contrast", "f8"), ("gamma", "f8")])
        self._last_images = np.zeros((num_robots, *config.image_shape), np.uint8)
        self._has_last_image = np.zeros(num_robots, bool)
        self._needs = np.zeros((num_robots, len(STEP_PARTS)), bool)
        self._note_needs(range(num_robots))
        self.range_angles = self.range_sensors.angles
        self.track_index = np.zeros(num_robots, np.intp)
        self.progress = np.zeros(num_robots)  # metres along the road since the episode began
        self.episode_steps = np.zeros(num_robots, np.int64)
        self.ranges = np.full((num_robots, config.ranges.count), np.inf)

    def _use_track(self, track: Track) -> None:
        """Put the robots on ``track``: its walls, its camera maps, its range maps, its restarts."""
        if track is self.track:
            return
        config = self.config
        restarts = _restart_points(track, config.restart.min_clearance_m)
        if len(restarts) == 0:
            raise ValueError(f"no point of track {track.config.name!r} has {config.restart.min_clearance_m} m of clearance for restarts")
        self.track, self._restart_indices = track, restarts
        if track not in self._worlds:  # a pooled road's walls are built once for this robot
            self._worlds[track] = PhysicsWorld(track, config.robot, self.num_robots, self._substeps)
        self.physics = self._worlds[track]
        textured = config.randomization.texture[1] > 0
        self.cameras = CameraRig(config.cameras, config.robot, track, config.appearance, textured, self.num_robots)
        self.range_sensors = RangeSensors(config.ranges, config.robot, track)

    def poses(self) -> np.ndarray:
        """(N, 3): x, y, heading of every robot (a view; copy to keep)."""
        return self._poses

    def restart(self, i: int, rng: np.random.Generator, seed: int | None = None) -> None:
        """Put robot ``i`` near the centre line, facing along it, far from the walls, in new
        conditions when randomisation is on; ``seed`` starts its conditions' sequence over."""
        if self.varying_roads:
            self._draw_road(rng, seed)
        if self.fixed_conditions is not None:
            self.set_conditions(i, self.fixed_conditions)
        elif self.config.randomization.enabled:
            self._draw_conditions(i, rng, seed)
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
        self.place(i, x, y, heading, rng, track_index=k)

    def place(self, i: int, x: float, y: float, heading: float, rng: np.random.Generator, track_index: int | None = None) -> None:
        """Set robot ``i`` down at rest at (x m, y m, heading rad), its episode started over
        there; ``track_index``, its place on the centre line, is found when not given."""
        self.physics.place(i, x, y, heading)
        self.wheels.reset(i)
        self._poses[i] = (x, y, heading)
        self.track_index[i] = self.track.nearest_index(np.array([x]), np.array([y]))[0] if track_index is None else track_index
        self.progress[i] = 0.0
        self.episode_steps[i] = 0
        self._commands[i] = 0.0
        self._wheel_targets[i] = 0.0
        self._has_last_image[i] = False
        if self._noisy_steps(i):  # drawn only then: worlds without step noise keep their generators' sequences
            self._noise_keys[i] = rng.integers(2**63, dtype=np.uint64)
        cfg = self.config.exposure  # an auto exposure starts the episode settled for the light, a locked one at the nominal exposure
        self._exposure_gain[i] = np.clip(1.0 / self.conditions[i].brightness, cfg.min_gain, cfg.max_gain) if self._exposure_speed[i] > 0 else 1.0
        self.ranges[i] = self._read_ranges(np.array([i]))[0]

    def _episode_rng(self, i: int, rng: np.random.Generator, seed: int | None) -> np.random.Generator:
        """Robot i's generator of episode conditions: started over by a seed, else continued."""
        if seed is not None:
            self._condition_rngs[i] = np.random.default_rng([seed, 0x5EED])
        elif self._condition_rngs[i] is None:
            self._condition_rngs[i] = np.random.default_rng(int(rng.integers(2**63)))
        return self._condition_rngs[i]

    def _draw_road(self, rng: np.random.Generator, seed: int | None) -> None:
        track, episode = self.config.track, self._episode_rng(0, rng, seed)
        pooled = track.name == RANDOM or episode.random() < track.random_fraction
        self._use_track(build_track(pooled_road(track, int(episode.integers(track.random_roads))) if pooled else track))

    def _draw_conditions(self, i: int, rng: np.random.Generator, seed: int | None) -> None:
        randomization = self.config.randomization.narrowed(self.randomization_scale)
        episode = self._episode_rng(i, rng, None if self.varying_roads else seed)
        self.set_conditions(i, draw(randomization, episode, NUM_CLASSES))

    def set_conditions(self, i: int, conditions: Conditions) -> None:
        """Robot ``i`` drives in ``conditions`` from now on (a robustness test sets them itself)."""
        self.conditions[i] = conditions
        self._wheel_gain[i], self._wheel_bias[i] = conditions.wheel_gain, conditions.wheel_bias_m_s
        noise, substep_s = self.config.noise, self.config.motion.period_s / self._substeps
        self._strengths[i] = (conditions.noise_std + noise.pixel_std, conditions.frame_repeat, conditions.range_noise_m + noise.range_std_m,
                              conditions.range_dropout, conditions.action_delay_steps, min(self._substeps, round(conditions.latency_s / substep_s)))  # fmt: skip
        self._exposure_speed[i] = min(1.0, self.config.exposure.speed + conditions.exposure_speed)
        self._effects.set_vignette(i, conditions.vignette)
        self._effects.set_blur(i, conditions.blur_px)
        self._note_needs([i])
        self.cameras.mount(i, [moved_camera(c, conditions) for c in self.config.cameras] if conditions.camera_offsets else None)
        if conditions.colour_shift.size or conditions.texture or conditions.changes_response or self._exposure_speed[i] > 0 or self.cameras.palettes is not None:
            shift = conditions.colour_shift if conditions.colour_shift.size else None
            colours = palette(self.config.appearance, self.config.appearance.texture + conditions.texture, shift)
            self._scene_colours[i] = colours
            self._response[i] = response = (conditions.brightness * conditions.channel_gain, conditions.contrast, conditions.gamma)
            self.cameras.paint(i, expose(colours, *response))  # at the nominal exposure; _expose applies an auto exposure's gain
        if conditions.action_delay_steps >= self._commands.shape[1]:
            grown = np.zeros((self.num_robots, conditions.action_delay_steps + 1, 2))
            grown[:, : self._commands.shape[1]] = self._commands
            self._commands = grown

    def _note_needs(self, robots) -> None:
        """Note which of a step's randomised parts (STEP_PARTS) robots ``robots`` need: a step runs
        those that any robot needs, so that the clean world pays nothing for them."""
        for i in robots:
            s = self._strengths[i]
            self._needs[i] = (
                (self._wheel_gain[i] != 1).any() or (self._wheel_bias[i] != 0).any(),
                s["pixel_noise"] > 0 or self._effects.changes_frames(i),
                s["frame_repeat"] > 0,
                s["range_noise_m"] > 0 or s["range_dropout"] > 0,
                self._exposure_speed[i] > 0,
                s["latency_substeps"] > 0,
            )
        self._uses = dict(zip(STEP_PARTS, self._needs.any(axis=0).tolist()))

    def _noisy_steps(self, i: int) -> bool:
        """Whether robot i's steps draw noise: its pixels, repeated frames or ranges."""
        s = self._strengths[i]
        return bool(s["pixel_noise"] > 0 or s["frame_repeat"] > 0 or s["range_noise_m"] > 0 or s["range_dropout"] > 0)

    def _read_ranges(self, robots: np.ndarray) -> np.ndarray:
        """(len(robots), count) metres from the body's edge to the nearest wall along each sensor."""
        ranges = self.range_sensors.read(self.poses()[robots])
        cfg = self.config.ranges
        if not self._uses["ranges"]:
            return ranges
        s = self._strengths
        add_range_noise(ranges, robots, self._noise_keys, self.episode_steps, s["range_noise_m"], s["range_dropout"], cfg.min_m, cfg.max_m)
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
        backward = is_backward(v)
        if self._commands.shape[1] > 1:  # action delay: robot i executes the command of delay_i periods ago
            self._commands[:, 1:] = self._commands[:, :-1]
            self._commands[:, 0, 0], self._commands[:, 0, 1] = v, w
            delays = self._strengths["action_delay"]
            v, w = self._commands[np.arange(self.num_robots), delays].T
        left, right = twist_to_wheels(v, w, cfg.drive)
        limited = wheels_to_twist(left, right, cfg.drive)
        self.clamped += (np.abs(limited[0] - v) > 1e-9) | (np.abs(limited[1] - w) > 1e-9)
        if cfg.noise.wheel_speed_std > 0:
            for i in range(self.num_robots):
                scale = 1 + rngs[i].normal(0.0, cfg.noise.wheel_speed_std, 2)
                left[i] *= scale[0]
                right[i] *= scale[1]
        if self._uses["wheels"]:
            gain, bias = self._wheel_gain, self._wheel_bias
            left = np.where(left != 0, left * gain[:, 0] + bias[:, 0], 0.0)
            right = np.where(right != 0, right * gain[:, 1] + bias[:, 1], 0.0)
        substeps = self.physics.substeps
        if self._uses["latency"]:
            left, right = self._late_wheels(left, right, cfg.motion.period_s / substeps, substeps)
        else:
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
        self.episode_steps += 1
        self.ranges = self._read_ranges(np.arange(self.num_robots))
        delta = self.advance_progress(self._poses)
        far = is_far(self.ranges, cfg.reward)
        reward, paper = rewards(cfg.reward, far, backward, collided, delta)
        return StepResult(collided, far, reward, delta, paper, backward)

    def roll(self, left: np.ndarray, right: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """Move every robot for ``duration`` seconds with its wheels rolling at ``left`` and
        ``right`` m/s, as its own motors turn them (SITL): no limits, ramps or delays of a
        control period. Which robots touched a wall (they stay there, stopped), and the metres
        each gained along the centre line. Ranges are not read: a caller with sensors of its
        own reads them from ``poses()``."""
        v, w = wheels_to_twist(np.asarray(left, np.float64), np.asarray(right, np.float64), self.config.drive)
        shape = (self.physics.substeps, self.num_robots)
        collided = self.physics.drive(np.broadcast_to(v, shape), np.broadcast_to(w, shape), duration)
        self._poses = self.physics.poses()
        return collided, self.advance_progress(self._poses)

    def _late_wheels(self, left: np.ndarray, right: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """The wheel speeds over the period's substeps, (substeps, N) each, when commands arrive
        late: robot i's wheels head for the last period's targets during its first
        ``latency_substeps`` (of its strengths), for ``left`` and ``right`` after them."""
        targets = np.stack([left, right], axis=-1)
        late = (np.arange(substeps)[:, None] < self._strengths["latency_substeps"])[..., None]
        heading_for = np.where(late, self._wheel_targets, targets)  # (substeps, N, 2)
        self._wheel_targets = targets
        speeds = np.array([self.wheels(*heading_for[k].T, dt) for k in range(substeps)])  # (substeps, 2, N)
        return speeds[:, 0], speeds[:, 1]

    def snapshot(self) -> dict:
        """Everything that, with the robots' poses, decides what happens next (for checkpoints)."""
        return {
            "poses": self._poses.copy(),
            "track_index": self.track_index.copy(),
            "progress": self.progress.copy(),
            "episode_steps": self.episode_steps.copy(),
            "ranges": self.ranges.copy(),
            "wheels": np.stack([self.wheels.left, self.wheels.right]),
            "conditions": [c.as_dict() for c in self.conditions],
            "condition_rngs": [None if r is None else r.bit_generator.state for r in self._condition_rngs],
            "commands": self._commands.copy(),
            "noise_keys": self._noise_keys.copy(),
            "last_images": self._last_images.copy(),
            "has_last_image": self._has_last_image.copy(),
            "exposure_gain": self._exposure_gain.copy(),
            "wheel_targets": self._wheel_targets.copy(),
            "track": dataclasses.asdict(self.track.config),
        }

    def restore(self, snapshot: dict) -> None:
        if self.varying_roads:
            track = snapshot["track"]
            self._use_track(build_track(TrackConfig(**{**track, "random_width_m": tuple(track["random_width_m"])})))
        for i, pose in enumerate(snapshot["poses"]):
            self.physics.place(i, *pose)
        self._poses = np.array(snapshot["poses"], dtype=np.float64)
        self.track_index = np.array(snapshot["track_index"], dtype=np.intp)
        self.progress = np.array(snapshot["progress"], dtype=np.float64)
        self.episode_steps = np.array(snapshot["episode_steps"], dtype=np.int64)
        self.ranges = np.array(snapshot["ranges"], dtype=np.float64)
        self.wheels.left, self.wheels.right = np.array(snapshot.get("wheels", np.zeros((2, self.num_robots))), dtype=np.float64)
        if "conditions" in snapshot:  # snapshots from before randomisation have none
            for i, conditions in enumerate(snapshot["conditions"]):
                self.set_conditions(i, Conditions.from_dict(conditions))
            for i, state in enumerate(snapshot["condition_rngs"]):
                self._condition_rngs[i] = None if state is None else np.random.default_rng()
                if state is not None:
                    self._condition_rngs[i].bit_generator.state = state
            self._commands = np.array(snapshot["commands"], dtype=np.float64)
            self._noise_keys = np.array(snapshot.get("noise_keys", np.arange(self.num_robots)), dtype=np.uint64)
            self._last_images = np.array(snapshot["last_images"], dtype=np.uint8)
            self._has_last_image = np.array(snapshot["has_last_image"], dtype=bool)
            self._exposure_gain = np.array(snapshot.get("exposure_gain", np.ones(self.num_robots)), dtype=np.float64)
            self._wheel_targets = np.array(snapshot.get("wheel_targets", np.zeros((self.num_robots, 2))), dtype=np.float64)

    def advance_progress(self, poses: np.ndarray) -> np.ndarray:
        """Move each robot's place on the centre line to ``poses``; the signed metres gained."""
        previous = self.track_index
        self.track_index = self.track.nearest_index(poses[:, 0], poses[:, 1], around=previous)
        length = self.track.length
        delta = self.track.arc_length[self.track_index] - self.track.arc_length[previous]
        delta = (delta + length / 2) % length - length / 2
        self.progress += delta
        return delta

    def images(self, robots: np.ndarray | None = None) -> np.ndarray:
        """(len(robots), H, W, 3) uint8 camera images at the current poses; all robots by default.
        A step's pixel noise and repeated frames are fixed by the episode and the step."""
        robots = np.arange(self.num_robots) if robots is None else robots
        poses = self.poses()[robots]
        if self._uses["exposure"]:
            self._expose(robots)
        images = self.cameras.render(poses, robots)
        keys, steps = self._noise_keys[robots], self.episode_steps[robots]
        if self._uses["frames"]:
            self._effects(images, robots, self._strengths["pixel_noise"][robots], step_uniforms(keys, steps, PIXEL_NOISE, 1)[:, 0])
        if self._uses["repeats"]:  # a dropped frame: the robot gets the previous one again
            repeated = (step_uniforms(keys, steps, FRAME_REPEAT, 1)[:, 0] < self._strengths["frame_repeat"][robots]) & self._has_last_image[robots]
            images[repeated] = self._last_images[robots[repeated]]
        self._last_images[robots] = images
        self._has_last_image[robots] = True
        if self._uses["exposure"]:
            self._meter(robots, images)
        return images

    def _expose(self, robots: np.ndarray) -> None:
        """Paint the auto-exposed robots among ``robots`` in their colours at their exposure's gain."""
        robots = robots[self._exposure_speed[robots] > 0]
        if not len(robots):
            return
        response = self._response[robots]
        light = response["light"] * self._exposure_gain[robots, None]
        self.cameras.paint(robots, expose(self._scene_colours[robots], light[:, None, :], response["contrast"][:, None, None], response["gamma"][:, None, None]))

    def _meter(self, robots: np.ndarray, images: np.ndarray) -> None:
        """Auto exposure: move each exposure towards the one that brings its frame's mean luma to the target."""
        cfg = self.config.exposure
        luma = images.reshape(len(robots), -1, 3).mean(axis=1) @ LUMA
        speed = self._exposure_speed[robots]
        gain = self._exposure_gain[robots] * (cfg.target_gray / np.maximum(luma, 1.0)) ** speed
        self._exposure_gain[robots] = np.clip(gain, cfg.min_gain, cfg.max_gain)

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
                backward=bool(result.backward[i]),
            )
        return info


class RobotGroup:
    """N robots, each a one-robot Simulation of its own, stepped together: for roads that change
    with each robot's episodes. It answers what Simulation answers, for all N robots at once."""

    def __init__(self, config: SimConfig, num_robots: int):
        self.config, self.num_robots = config, num_robots
        self.robots = [Simulation(config, 1) for _ in range(num_robots)]
        self.actions = self.robots[0].actions

    @property
    def randomization_scale(self) -> float:
        return self.robots[0].randomization_scale

    @randomization_scale.setter
    def randomization_scale(self, scale: float) -> None:
        for robot in self.robots:
            robot.randomization_scale = scale

    def _gather(self, name: str) -> np.ndarray:
        return np.concatenate([getattr(robot, name) for robot in self.robots])

    ranges = property(lambda self: self._gather("ranges"))
    progress = property(lambda self: self._gather("progress"))
    episode_steps = property(lambda self: self._gather("episode_steps"))
    clamped = property(lambda self: self._gather("clamped"))
    track_lengths = property(lambda self: np.array([robot.track.length for robot in self.robots]))

    def poses(self) -> np.ndarray:
        return np.concatenate([robot.poses() for robot in self.robots])

    def restart(self, i: int, rng: np.random.Generator, seed: int | None = None) -> None:
        self.robots[i].restart(0, rng, seed)

    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]) -> StepResult:
        v, w = self.actions[actions].T
        return self.step_velocities(v, w, rngs)

    def step_velocities(self, v: np.ndarray, w: np.ndarray, rngs: list[np.random.Generator]) -> StepResult:
        results = [robot.step_velocities(v[i : i + 1], w[i : i + 1], [rngs[i]]) for i, robot in enumerate(self.robots)]
        return StepResult(*(np.concatenate([getattr(r, f.name) for r in results]) for f in dataclasses.fields(StepResult)))

    def images(self, robots: np.ndarray | None = None) -> np.ndarray:
        robots = np.arange(self.num_robots) if robots is None else robots
        return np.concatenate([self.robots[i].images() for i in robots.tolist()])

    def snapshot(self) -> dict:
        return {"robots": [robot.snapshot() for robot in self.robots]}

    def restore(self, snapshot: dict) -> None:
        for robot, state in zip(self.robots, snapshot["robots"]):
            robot.restore(state)
