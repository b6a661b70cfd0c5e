"""The observation pipeline, numpy only: training and the robot runtime share it unchanged.

Camera RGB -> gray (ITU-R BT.601 weights, integer arithmetic) -> resized to the model's input
if it differs -> optionally histogram-equalised -> the last ``k`` frames stacked, uint8
(N, k, H, W). A new episode's stack starts as k copies of its first frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_bridge.tomlconfig import check


@dataclass(frozen=True)
class ObservationConfig:
    frame_stack: int = 4
    height: int = 0  # model input size; 0 keeps the camera's
    width: int = 0
    # Each gray frame histogram-equalised (OpenCV's equalizeHist): any gain, contrast or gamma
    # that keeps the gray levels apart leaves the frame the network sees unchanged.
    equalize: bool = False

    def validate(self, path: str) -> None:
        # The replay buffer interleaves a stack's frames with OpenCV, which takes up to 512 channels.
        check(1 <= self.frame_stack <= 512, f"{path}.frame_stack", f"must be from 1 to 512, got {self.frame_stack}")
        check(self.height >= 0 and self.width >= 0, f"{path}.height", "sizes must be zero (camera size) or positive")
        check((self.height == 0) == (self.width == 0), f"{path}.width", "set both height and width, or neither")


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 RGB to (..., H, W) uint8 gray."""
    weighted = rgb[..., 0] * np.uint16(77) + rgb[..., 1] * np.uint16(150) + rgb[..., 2] * np.uint16(29)
    return (weighted >> 8).astype(np.uint8)


class Preprocessor:
    """Turns camera images into model frames of ``frame_shape``."""

    def __init__(self, config: ObservationConfig, image_shape: tuple[int, int, int]):
        self.config = config
        self.image_shape = tuple(image_shape)
        self.frame_shape = (config.height, config.width) if config.height else tuple(image_shape[:2])

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, h, w) uint8."""
        gray = to_gray(images)
        if gray.shape[1:] != self.frame_shape:
            h, w = self.frame_shape
            gray = np.stack([cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA) for g in gray])
        if self.config.equalize:
            gray = np.stack([cv2.equalizeHist(g) for g in gray])
        return gray


class RobotFrames:
    """One robot's camera images as the network's input: preprocessed, stacked, and started
    over at each episode (``reset``). Training's evaluation and the runtime both use it."""

    def __init__(self, config: ObservationConfig, image_shape: tuple[int, int, int]):
        self.preprocess = Preprocessor(config, image_shape)
        self.frames = FrameStack(1, config.frame_stack, self.preprocess.frame_shape)
        self._fresh = True

    @property
    def stack(self) -> np.ndarray:
        return self.frames.stack

    def reset(self) -> None:
        self._fresh = True

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Add a (H, W, 3) camera image; the (1, k, h, w) stack to decide on."""
        frame = self.preprocess(image[None])
        if self._fresh:
            self.frames.reset(frame)
            self._fresh = False
        else:
            self.frames.push(frame)
        return self.frames.stack


class FrameStack:
    """The last k frames of each of N streams, oldest first: ``stack`` is (N, k, h, w) uint8."""

    def __init__(self, num_streams: int, frame_stack: int, frame_shape: tuple[int, int]):
        self.stack = np.zeros((num_streams, frame_stack, *frame_shape), np.uint8)

    def reset(self, frames: np.ndarray, streams: np.ndarray | None = None) -> None:
        """Start streams over (all by default): each stack becomes k copies of its frame."""
        index = slice(None) if streams is None else streams
        self.stack[index] = frames[:, None]

    def push(self, frames: np.ndarray) -> None:
        """Append one frame to every stream, dropping the oldest."""
        self.stack[:, :-1] = self.stack[:, 1:]
        self.stack[:, -1] = frames
