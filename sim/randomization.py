"""Domain randomisation: what a real robot varies, drawn per episode from configured ranges.

Each parameter is a range ``(low, high)``, drawn uniformly once per episode for each robot
(pixel noise, dropped frames and range dropouts then act per step at the drawn strength). The
default of every range is the identity, so randomisation is off unless a range is widened.

A robot's episodes draw their conditions from a generator of their own, seeded with the
episode's seed: the conditions of a seeded run's n-th episode are fixed, however long the
episodes before it lasted, so an evaluation scores the same set of conditions every time.
``scale`` (0..1) narrows every range towards its identity, for curricula that widen them.
With ``chance`` below 1, each parameter is drawn in only that share of episodes and left at
its identity in the others, so that an episode changes a few things rather than all at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import cv2
import numpy as np

from sim.config import CAMERA_KEYS, CameraConfig, RandomizationConfig


@dataclass
class Conditions:
    """One robot's draw for one episode."""

    brightness: float = 1.0
    contrast: float = 1.0
    gamma: float = 1.0
    channel_gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    exposure_speed: float = 0.0  # added to the configured auto exposure's
    noise_std: float = 0.0
    blur_px: float = 0.0
    vignette: float = 0.0
    colour_shift: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # per class, added to the palette
    texture: float = 0.0
    camera_offsets: dict = field(default_factory=dict)  # CAMERA_KEYS -> value
    wheel_gain: np.ndarray = field(default_factory=lambda: np.ones(2))
    wheel_bias_m_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    action_delay_steps: int = 0
    latency_s: float = 0.0
    frame_repeat: float = 0.0
    range_noise_m: float = 0.0
    range_dropout: float = 0.0

    def as_dict(self) -> dict:
        return {name: (value.tolist() if isinstance(value, np.ndarray) else value) for name, value in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data: dict) -> Conditions:
        arrays = {"channel_gain": (3,), "colour_shift": (-1, 3), "wheel_gain": (2,), "wheel_bias_m_s": (2,)}
        return cls(**{k: (np.array(v, np.float64).reshape(arrays[k]) if k in arrays else v) for k, v in data.items()})

    @property
    def changes_response(self) -> bool:
        """Whether the camera's response differs from the identity."""
        return (self.brightness, self.contrast, self.gamma) != (1.0, 1.0, 1.0) or bool((self.channel_gain != 1.0).any())


def draw(config: RandomizationConfig, rng: np.random.Generator, num_classes: int) -> Conditions:
    """One episode's conditions; draws in a fixed order, so a seed fixes them."""

    def uniforms(**sizes: int) -> list:
        """The named ranges' draws (a float, or an array of ``size``), in order, from one call to
        the generator: the values that ``rng.uniform`` once for each gives (low + (high - low) x u)."""
        ranges = [getattr(config, name) for name, size in sizes.items() for _ in range(size)]
        values = [low + (high - low) * u for (low, high), u in zip(ranges, rng.random(len(ranges)).tolist())]
        out, at = [], 0
        for size in sizes.values():
            out.append(values[at] if size == 1 else np.array(values[at : at + size]))
            at += size
        return out

    shift, brightness, contrast, gamma, channel_gain, noise_std, blur_px, vignette = uniforms(
        colour_shift=1, brightness=1, contrast=1, gamma=1, channel_gain=3, noise_std=1, blur_px=1, vignette=1
    )
    colour_shift = rng.uniform(-shift, shift, (num_classes, 3)) if config.colour_shift[1] > 0 else np.zeros((0, 3))
    cameras = dict.fromkeys(CAMERA_KEYS, 1) if config.moves_cameras else {}
    texture, *camera, wheel_gain, wheel_bias_m_s = uniforms(texture=1, **cameras, wheel_gain=2, wheel_bias_m_s=2)
    action_delay_steps = int(rng.integers(config.action_delay_steps[0], config.action_delay_steps[1] + 1))
    late = {"latency_s": 1} if config.latency_s[1] > 0 else {}  # drawn last, and only when set: earlier seeds' draws stay
    frame_repeat, range_noise_m, range_dropout, exposure_speed, *latency = uniforms(frame_repeat=1, range_noise_m=1, range_dropout=1, exposure_speed=1, **late)
    conditions = Conditions(
        brightness=brightness, contrast=contrast, gamma=gamma, channel_gain=channel_gain, noise_std=noise_std, blur_px=blur_px,
        vignette=vignette, colour_shift=colour_shift, texture=texture, camera_offsets=dict(zip(cameras, camera)), wheel_gain=wheel_gain,
        wheel_bias_m_s=wheel_bias_m_s, action_delay_steps=action_delay_steps, frame_repeat=frame_repeat, range_noise_m=range_noise_m,
        range_dropout=range_dropout, exposure_speed=exposure_speed, latency_s=latency[0] if latency else 0.0,
    )  # fmt: skip
    if config.chance < 1.0:
        _leave_some_at_identity(conditions, config.chance, rng)
    return conditions


def _leave_some_at_identity(conditions: Conditions, chance: float, rng: np.random.Generator) -> None:
    """Each parameter keeps its draw with probability ``chance``; the others go back to the identity."""
    identity = Conditions()
    for name, kept in zip(RandomizationConfig.LIMITS, rng.random(len(RandomizationConfig.LIMITS)) < chance):
        if kept:
            continue
        if name in CAMERA_KEYS:
            if conditions.camera_offsets:
                conditions.camera_offsets[name] = 1.0 if name == "hfov_scale" else 0.0
        elif name == "colour_shift":
            conditions.colour_shift = np.zeros_like(conditions.colour_shift)
        else:
            setattr(conditions, name, getattr(identity, name))


def moved_camera(camera: CameraConfig, conditions: Conditions) -> CameraConfig:
    """``camera`` as mounted in this episode."""
    o = conditions.camera_offsets
    return replace(
        camera,
        height_m=max(0.01, camera.height_m + o["camera_height_m"]),
        forward_m=camera.forward_m + o["camera_forward_m"],
        pitch_deg=camera.pitch_deg + o["camera_pitch_deg"],
        yaw_deg=camera.yaw_deg + o["camera_yaw_deg"],
        roll_deg=camera.roll_deg + o["camera_roll_deg"],
        hfov_deg=min(169.0, camera.hfov_deg * o["hfov_scale"]),
        fx=camera.fx / o["hfov_scale"],  # a calibrated lens: the field of view scales about as 1 / focal length
        fy=camera.fy / o["hfov_scale"],
    )


def expose(colours: np.ndarray, light: np.ndarray, contrast, gamma) -> np.ndarray:
    """Colours (..., 3) uint8 as a camera renders them: ``light`` (..., 3) on each channel
    (brightness x exposure gain x white balance), ``contrast`` about mid-gray and ``gamma``,
    each a function of the colour alone (so it is applied to the palette, not to every pixel);
    the arguments broadcast, for several robots' palettes at once."""
    out = colours.astype(np.float64) * light
    out = (out - 128.0) * contrast + 128.0
    out = 255.0 * np.power(np.clip(out, 0.0, 255.0) / 255.0, gamma)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@lru_cache(maxsize=2)
def _noise_bank(size: int) -> np.ndarray:
    bank = np.random.default_rng(0x401CE).standard_normal(size, dtype=np.float32)
    bank.setflags(write=False)
    return bank


# What a step's noise is drawn for: each a stream of its own in step_uniforms.
PIXEL_NOISE, FRAME_REPEAT, RANGE_NOISE = 0, 1, 2
_STREAMS = 3


def step_uniforms(keys: np.ndarray, steps: np.ndarray, stream: int, count: int) -> np.ndarray:
    """(len(keys), count) uniform draws in [0, 1), for each robot's step ``steps`` of the episode
    that its key (uint64, drawn at its restart) stands for: a splitmix64 hash of the key, the step,
    the stream and the draw's index (``count`` at most 65,536). A step's noise thus needs no call
    to each robot's generator, a seed still fixes it, and it is the same however often the step
    is rendered."""
    from sim.kernels import hashed_uniforms

    return hashed_uniforms(keys.astype(np.uint64, copy=False), steps.astype(np.int64, copy=False), stream, _STREAMS, count)


def add_range_noise(ranges: np.ndarray, robots: np.ndarray, keys: np.ndarray, steps: np.ndarray, noise_m: np.ndarray, dropout: np.ndarray,
                    min_m: float, max_m: float) -> None:  # fmt: skip
    """In place on ``ranges`` (K, n) metres, row k robot ``robots[k]``'s (its key and step as in
    step_uniforms; ``keys``, ``steps``, ``noise_m`` and ``dropout`` hold every robot's): gaussian
    noise of ``noise_m`` metres, no reading nearer than ``min_m``, and none (inf) where the robot's
    ``dropout`` share of readings drop out or it reads past ``max_m``."""
    from sim.kernels import add_range_noise as add

    add(ranges, robots.astype(np.int64, copy=False), keys.astype(np.uint64, copy=False), steps.astype(np.int64, copy=False), RANGE_NOISE, _STREAMS,
        noise_m.astype(np.float64, copy=False), dropout.astype(np.float64, copy=False), float(min_m), float(max_m))  # fmt: skip


# A robot's per-step strengths, (N,) arrays of one record per robot: what the pixel noise, the
# range sensors, the frame repeats, the action delay and the latency (in physics substeps) read at
# each step (the vignette and the blur are ImageEffects' own, set with the conditions).
STRENGTHS = np.dtype([("pixel_noise", "f8"), ("frame_repeat", "f8"), ("range_noise_m", "f8"), ("range_dropout", "f8"),
                      ("action_delay", "i8"), ("latency_substeps", "i8")])  # fmt: skip
BLUR_MIN_PX = 0.05  # a blur narrower than this leaves the image as it is


class ImageEffects:
    """What the lens and the sensor do to whole frames, robot by robot: vignette, blur and noise,
    applied to rendered (H, W, 3) uint8 images; each robot's vignette and blur are set with its
    conditions, its noise's strength comes with each frame."""

    def __init__(self, shape: tuple[int, int, int], num_robots: int):
        h, w = shape[:2]
        yy, xx = np.mgrid[0:h, 0:w]
        radius2 = ((xx + 0.5 - w / 2) / (w / 2)) ** 2 + ((yy + 0.5 - h / 2) / (h / 2)) ** 2
        # a vignette's dimming per pixel and channel, at strength 1: 0 at the centre, 1 in the corners
        self.corner_falloff = np.repeat((radius2 / 2.0).astype(np.float32)[..., None], shape[2], axis=2)
        self.vignettes = np.zeros(num_robots, np.float32)  # each robot's strength
        # each robot's blur as OpenCV's gaussian kernel for float images, centred in a row wide
        # enough for the widest blur a configuration may ask for
        self.kernels = np.zeros((num_robots, 2 * _blur_radius(RandomizationConfig.LIMITS["blur_px"][1]) + 1), np.float32)
        self.radii = np.zeros(num_robots, np.int64)  # 0: no blur
        # Each frame's noise is a window of one fixed gaussian sequence at a random offset: one
        # draw per frame instead of one per pixel, and no two frames alike.
        self.frame_size = h * w * shape[2]
        self.noise_bank = _noise_bank(max(1 << 20, 64 * self.frame_size))

    def set_vignette(self, robot: int, strength: float) -> None:
        self.vignettes[robot] = strength

    def set_blur(self, robot: int, sigma_px: float) -> None:
        radius = _blur_radius(sigma_px) if sigma_px > BLUR_MIN_PX else 0
        centre = self.kernels.shape[1] // 2
        self.kernels[robot] = 0.0
        if radius:
            self.kernels[robot, centre - radius : centre + radius + 1] = cv2.getGaussianKernel(2 * radius + 1, sigma_px, cv2.CV_32F)[:, 0]
        self.radii[robot] = radius

    def changes_frames(self, robot: int) -> bool:
        """Whether the robot's lens dims or blurs its frames (pixel noise comes with each frame)."""
        return bool(self.vignettes[robot] > 0 or self.radii[robot] > 0)

    def __call__(self, images: np.ndarray, robots: np.ndarray, noise_std: np.ndarray, noise_draws: np.ndarray) -> None:
        """Apply the effects of robots ``robots`` to their images ``images`` (len(robots), H, W, 3)
        uint8, in place, with pixel noise of ``noise_std`` levels from the window of the noise bank
        that ``noise_draws`` (uniform in [0, 1), one per image) picks."""
        from sim.kernels import apply_frame_effects  # compiled on first use (numba), cached on disk after

        starts = (noise_draws * (len(self.noise_bank) - self.frame_size)).astype(np.int64)
        apply_frame_effects(images, robots.astype(np.int64, copy=False), self.corner_falloff, self.vignettes, self.kernels, self.radii,
                            noise_std.astype(np.float32), starts, self.noise_bank)  # fmt: skip


def _blur_radius(sigma_px: float) -> int:
    """The half-width of OpenCV's gaussian kernel for float images at ``sigma_px``."""
    return (round(sigma_px * 8 + 1) | 1) // 2


# The robust preset's ranges: at least as wide as gym-duckietown's, donkeycar's and Tobin et
# al.'s (docs/sim-to-real.md has the table), wider where the shipped fast policy failed.
ROBUST_RANGES: dict = {
    "brightness": [0.5, 3.0],  # donkeycar x0.5-3.0 (duckietown light x0.7-1.3)
    "contrast": [0.5, 1.5],  # fast.onnx failed at x0.6
    "gamma": [0.6, 1.7],  # fast.onnx failed at 1.6
    "channel_gain": [0.8, 1.2],
    "noise_std": [0.0, 12.0],
    "blur_px": [0.0, 1.0],  # donkeycar sigma 0-3 at 160x120, about 0-1 at 50x30
    "vignette": [0.0, 0.5],
    "colour_shift": [0.0, 60.0],  # keeps wall < floor < line in gray for the paper's colours
    "texture": [0.0, 30.0],
    "camera_height_m": [-0.035, 0.035],  # duckietown x0.92-1.08; fast.onnx failed 3 cm lower
    "camera_forward_m": [-0.02, 0.02],
    "camera_pitch_deg": [-7.0, 7.0],  # duckietown x0.8-1.2 of 30 deg; fast.onnx failed at 25
    "camera_yaw_deg": [-6.0, 6.0],  # Tobin +-0.1 rad; fast.onnx failed at 4 deg
    "camera_roll_deg": [-5.0, 5.0],
    "hfov_scale": [0.8, 1.2],  # duckietown x0.8-1.2
    "wheel_gain": [0.9, 1.1],  # duckietown wheel distance x0.9-1.1, trim N(0, 0.02)
    "wheel_bias_m_s": [-0.01, 0.01],
    "action_delay_steps": [0, 1],  # Kalapos et al.: 0.2-0.5 of a step
    "frame_repeat": [0.0, 0.1],
    "range_noise_m": [0.0, 0.01],
    "range_dropout": [0.0, 0.02],
}
