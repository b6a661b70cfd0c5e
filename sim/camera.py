"""A perspective camera on the robot, rendered for a batch of robots with numpy and OpenCV.

Everything that depends only on the camera is computed once: each pixel's ray, where it
meets the floor, which pixels see the robot's own body. Per step, those floor points are
moved to the robot's pose and read from the track's class map in one ``cv2.transform`` and
one ``cv2.remap``. Off the road is solid wall at least ``wall_height_m`` tall, so along an
image column, from the bottom row up, everything past the first wall point is wall. Floor
points are also taken half-way between rows so that no wall slips between two rows.
"""

from __future__ import annotations

import math

import numpy as np

from sim.config import CameraConfig, RobotConfig
from sim.track import FLOOR, LINE, WALL, Track

BODY, SKY = 3, 4
PALETTE = np.array(
    [
        [0, 0, 0],  # WALL: black
        [128, 128, 128],  # FLOOR: gray
        [255, 255, 255],  # LINE: white
        [64, 64, 64],  # BODY: dark gray
        [190, 210, 235],  # SKY: only seen by rays that rise over the walls
    ],
    dtype=np.uint8,
)
assert (WALL, FLOOR, LINE) == (0, 1, 2)


class Camera:
    """Renders one camera's class image, (N, H, W) uint8, for N robot poses."""

    def __init__(self, config: CameraConfig, robot: RobotConfig, track: Track):
        self.config = config
        self.track = track
        w, h = config.width, config.height
        focal = (w / 2) / math.tan(math.radians(config.hfov_deg) / 2)
        u = (np.arange(w) + 0.5 - w / 2) / focal
        v = (np.arange(2 * h) / 2 + 0.5 - h / 2) / focal  # pixel centres and half-way rows
        uu, vv = np.meshgrid(u, v)  # (2H, W): right and down on the image
        pitch, yaw = math.radians(config.pitch_deg), math.radians(config.yaw_deg)
        forward = np.array([math.cos(pitch), 0.0, -math.sin(pitch)])
        up = np.array([math.sin(pitch), 0.0, math.cos(pitch)])
        left = np.array([0.0, 1.0, 0.0])
        rays = forward + (-uu)[..., None] * left + (-vv)[..., None] * up
        c, s = math.cos(yaw), math.sin(yaw)
        rays = rays @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        dx, dy, dz = rays[..., 0], rays[..., 1], rays[..., 2]
        cam = np.array([config.forward_m, 0.0])
        cam_h = config.height_m

        descending = dz < -1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            t_body = np.where(descending, (cam_h - robot.body_height_m) / -dz, np.inf)
            t_floor = np.where(descending, cam_h / -dz, 0.0)
        body_xy = cam + t_body[..., None] * np.stack([dx, dy], axis=-1)
        is_body = (cam_h > robot.body_height_m) & descending & (np.hypot(body_xy[..., 0], body_xy[..., 1]) <= robot.body_radius_m)
        floor_xy = cam + t_floor[..., None] * np.stack([dx, dy], axis=-1)
        # A rising ray meets no floor: it is wall unless it clears the walls' top before the
        # farthest wall the column sees; its sample stays under the robot and never blocks.
        floor_xy[~descending] = 0.0
        # Stored column by column, nearest sample first, so each column's first wall is one argmax;
        # a last sample far off the map reads as wall, so every column has one.
        columns = floor_xy[::-1].transpose(1, 0, 2)
        sentinel = np.full((w, 1, 2), 1e6)
        self.floor_local = np.ascontiguousarray(np.concatenate([columns, sentinel], axis=1), dtype=np.float32)  # (W, 2H+1, 2)
        self.is_body = is_body[0::2]
        self.rising = ~descending[0::2]
        self.any_rising = bool(self.rising.any())
        horizontal = np.hypot(dx, dy)
        rho = np.where(descending, t_floor * horizontal, np.inf)[::-1].T  # (W, 2H), nearest first
        self.floor_rho = np.concatenate([rho, np.full((w, 1), np.inf)], axis=1)
        self.sample_index = np.arange(2 * h + 1, dtype=np.int16)
        self.rising_slope = (dz / horizontal)[0::2]
        self.wall_top = track.config.wall_height_m - cam_h

    def render(self, poses: np.ndarray) -> np.ndarray:
        """(N, H, W) classes seen from poses (N, 3)."""
        samples = self.track.classes_at(self.floor_local, poses)
        blocked = samples == WALL  # (N, W, 2H+1)
        first_wall = blocked.argmax(axis=2).astype(np.int16)
        # Walls are tall: a sample is hidden if it, or anything nearer in its column, is wall.
        np.copyto(samples, WALL, where=self.sample_index >= first_wall[..., None])
        out = samples[:, :, -2::-2].transpose(0, 2, 1).copy()  # pixel centres, image order: (N, H, W)
        np.copyto(out, BODY, where=self.is_body)
        if self.any_rising:
            nearest_wall = np.where(blocked, self.floor_rho, np.inf).min(axis=2)  # (N, W)
            rising_z = nearest_wall[:, None, :] * self.rising_slope
            sky = self.rising & ~(rising_z < self.wall_top)
            out[sky] = SKY
            out[self.rising & ~sky] = WALL
        return out


class CameraRig:
    """All of a robot's cameras, side by side in one RGB image, left to right as configured."""

    def __init__(self, cameras: tuple[CameraConfig, ...], robot: RobotConfig, track: Track):
        self.cameras = [Camera(c, robot, track) for c in cameras]

    def classes(self, poses: np.ndarray) -> np.ndarray:
        """(N, H, W) classes, the cameras side by side, seen from poses (N, 3)."""
        views = [camera.render(poses) for camera in self.cameras]
        return views[0] if len(views) == 1 else np.concatenate(views, axis=2)

    def render(self, poses: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB seen from poses (N, 3)."""
        return np.take(PALETTE, self.classes(poses), axis=0)
