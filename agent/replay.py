"""Experience replay that stores each camera frame once.

Every environment writes its own stream of slots: a slot holds one frame and, once an action
has been taken from it, that action, its reward and whether the episode terminated. A
state is rebuilt from the k frames ending at its slot, never reaching back past the first
frame of its episode (repeated instead, as at a restart); the next state ends one slot
later. An episode's last frame gets a slot of its own, from which nothing is sampled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass
class Batch:
    observations: np.ndarray  # (B, k, h, w) uint8, channels-last in memory
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32
    terminals: np.ndarray  # (B,) float32: 1 where the episode terminated (not truncated)
    next_observations: np.ndarray  # (B, k, h, w) uint8, channels-last in memory
    steps: np.ndarray | None = None  # (B,) float32: env steps to next_observations (n-step returns); None: 1


class ReplayBuffer:
    def __init__(self, capacity: int, num_streams: int, frame_shape: tuple[int, int], frame_stack: int, seed: int = 0):
        if capacity < num_streams * (frame_stack + 2):
            raise ValueError(f"replay capacity {capacity} is too small for {num_streams} streams of {frame_stack} frames")
        self.per_stream = capacity // num_streams
        self.num_streams = num_streams
        self.frame_stack = frame_stack
        shape = (num_streams, self.per_stream)
        self.frames = np.zeros((*shape, *frame_shape), np.uint8)
        self.actions = np.zeros(shape, np.uint8)
        self.rewards = np.zeros(shape, np.float32)
        self.terminals = np.zeros(shape, bool)
        self.has_action = np.zeros(shape, bool)
        self.episode_start = np.zeros(shape, np.int64)  # absolute position of the episode's first frame
        self.position = np.zeros(num_streams, np.int64)  # absolute position of each stream's newest frame
        self.current_start = np.zeros(num_streams, np.int64)
        self.rng = np.random.default_rng(seed)
        self._started = False

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.frames, self.actions, self.rewards, self.terminals, self.has_action, self.episode_start))

    def __len__(self) -> int:
        return int(self.has_action.sum())

    def _write_frame(self, streams: np.ndarray, frames: np.ndarray, new_episode: np.ndarray) -> None:
        self.position[streams] += 1
        self.current_start[streams] = np.where(new_episode, self.position[streams], self.current_start[streams])
        slots = self.position[streams] % self.per_stream
        self.frames[streams, slots] = frames
        self.has_action[streams, slots] = False
        self.terminals[streams, slots] = False
        self.episode_start[streams, slots] = self.current_start[streams]

    def start(self, frames: np.ndarray) -> None:
        """The first frame of every stream's first episode."""
        self.position[:] = -1
        self._write_frame(np.arange(self.num_streams), frames, np.ones(self.num_streams, bool))
        self._started = True

    def add(self, actions, rewards, terminated, next_frames, done, first_frames) -> None:
        """One step of every stream.

        ``next_frames`` are the frames the actions led to (an episode's last frame where
        ``done``); ``first_frames`` are what each stream shows next, the first frame of a new
        episode where ``done`` (ignored elsewhere).
        """
        assert self._started, "call start() with the first frames before add()"
        streams = np.arange(self.num_streams)
        slots = self.position % self.per_stream
        self.actions[streams, slots] = actions
        self.rewards[streams, slots] = rewards
        self.terminals[streams, slots] = terminated
        self.has_action[streams, slots] = True
        self._write_frame(streams, next_frames, np.zeros(self.num_streams, bool))
        ended = np.flatnonzero(done)
        if len(ended):
            self._write_frame(ended, first_frames[ended], np.ones(len(ended), bool))

    def _stacks(self, streams: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """(B, k, h, w) stacks ending at ``positions``, laid out channels-last in memory (a
        pixel's k values side by side), as the learner's CPU convolutions take them: OpenCV
        interleaves the k frames in one pass, where converting a (B, k, h, w) array in torch
        takes 4-5 times longer than the whole sample."""
        slots = positions % self.per_stream
        starts = self.episode_start[streams, slots]
        offsets = np.arange(-(self.frame_stack - 1), 1)
        frame_slots = np.maximum(positions[:, None] + offsets, starts[:, None]) % self.per_stream
        h, w = self.frames.shape[2:]
        planes = [self.frames[streams, frame_slots[:, j]].reshape(-1, w) for j in range(self.frame_stack)]
        pixels = cv2.merge(planes).reshape(len(streams), h, w, self.frame_stack)
        return pixels.transpose(0, 3, 1, 2)

    def sample(self, batch_size: int, n_step: int = 1, gamma: float = 1.0) -> Batch:
        """Transitions drawn uniformly from those whose frames are all still held.

        With ``n_step`` > 1 each reward is the discounted sum of up to ``n_step`` rewards, and
        the next observation the state that many steps later, fewer where the episode ends or
        the stream's newest frame comes first (``Batch.steps`` says how many)."""
        if len(self) == 0:
            raise ValueError("the replay buffer holds no transitions yet")
        streams = np.empty(0, np.int64)
        positions = np.empty(0, np.int64)
        while len(streams) < batch_size:
            s = self.rng.integers(0, self.num_streams, 2 * batch_size)
            newest = self.position[s]
            oldest = np.maximum(newest - self.per_stream + self.frame_stack, 0)
            p = oldest + (self.rng.random(2 * batch_size) * (newest - oldest)).astype(np.int64)
            ok = self.has_action[s, p % self.per_stream] & (p < newest)
            streams, positions = np.concatenate([streams, s[ok]]), np.concatenate([positions, p[ok]])
        streams, positions = streams[:batch_size], positions[:batch_size]
        slots = positions % self.per_stream
        rewards = self.rewards[streams, slots].copy()
        terminals = self.terminals[streams, slots].copy()
        steps = np.ones(batch_size, np.int64)
        going = ~terminals & self.has_action[streams, (positions + 1) % self.per_stream]
        for j in range(1, n_step):
            later = (positions + j) % self.per_stream
            rewards[going] += gamma**j * self.rewards[streams[going], later[going]]
            terminals[going] = self.terminals[streams[going], later[going]]
            steps[going] += 1
            going &= ~terminals & self.has_action[streams, (positions + j + 1) % self.per_stream]
        return Batch(
            observations=self._stacks(streams, positions),
            actions=self.actions[streams, slots].astype(np.int64),
            rewards=rewards,
            terminals=terminals.astype(np.float32),
            next_observations=self._stacks(streams, positions + steps),
            steps=steps.astype(np.float32) if n_step > 1 else None,
        )

    _STATE = ("frames", "actions", "rewards", "terminals", "has_action", "episode_start", "position", "current_start")

    def save(self, path: str | Path) -> None:
        np.savez(path, rng=np.array(json.dumps(self.rng.bit_generator.state)), **{k: getattr(self, k) for k in self._STATE})

    def load(self, path: str | Path) -> None:
        with np.load(path, allow_pickle=False) as data:
            for key in self._STATE:
                if data[key].shape != getattr(self, key).shape:
                    raise ValueError(f"{path}: replay buffer of another shape ({key} {data[key].shape})")
                setattr(self, key, data[key].copy())
            self.rng.bit_generator.state = json.loads(str(data["rng"]))
        self._started = True
