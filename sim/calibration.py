"""A camera's intrinsics as ROS describes them, and OpenCV's chessboard calibration to find them.

The file is the YAML that ``camera_calibration`` and ``camera_info_manager`` write for a
``sensor_msgs/CameraInfo``: ``image_width``, ``image_height``, ``camera_matrix`` (row-major
fx 0 cx / 0 fy cy / 0 0 1), ``distortion_model`` (plumb_bob) and ``distortion_coefficients``
(k1, k2, t1, t2, k3), with the identity rectification and the matching projection matrix.
Pixel coordinates are OpenCV's: the centre of the top-left pixel is (0, 0).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from robot_bridge.errors import UserError


class CalibrationError(UserError, ValueError):
    """A calibration file or a set of calibration frames that cannot be used; the message says why."""


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)  # plumb_bob: k1, k2, t1, t2, k3

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        """An ideal pinhole: square pixels, the principal point in the middle, no distortion."""
        focal = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(width, height, focal, focal, (width - 1) / 2, (height - 1) / 2)

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / (2 * self.fx)))

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image points (OpenCV pixel coordinates, arrays that broadcast together) to ideal
        normalised coordinates: right and down."""
        if not any(self.distortion):
            return (np.asarray(x, np.float64) - self.cx) / self.fx, (np.asarray(y, np.float64) - self.cy) / self.fy
        x, y = np.broadcast_arrays(x, y)
        points = np.stack([np.ravel(x), np.ravel(y)], axis=-1).astype(np.float64)[:, None, :]
        ideal = cv2.undistortPoints(points, self.matrix, np.array(self.distortion, np.float64))[:, 0]
        return ideal[:, 0].reshape(np.shape(x)), ideal[:, 1].reshape(np.shape(y))


def read_calibration(path: str | Path) -> Intrinsics:
    """A CameraInfo calibration YAML; CalibrationError naming what is wrong."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except yaml.YAMLError as error:
        raise CalibrationError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: expected a camera calibration (image_width, camera_matrix, ...)")
    try:
        width, height = int(data["image_width"]), int(data["image_height"])
        k = [float(v) for v in data["camera_matrix"]["data"]]
        model = data.get("distortion_model", "plumb_bob")
        d = [float(v) for v in (data.get("distortion_coefficients") or {}).get("data", [0.0] * 5)]
    except (KeyError, TypeError, ValueError) as error:
        raise CalibrationError(f"{path}: missing or malformed {error} (needs image_width, image_height, camera_matrix.data)") from None
    if len(k) != 9:
        raise CalibrationError(f"{path}: camera_matrix.data needs 9 numbers, got {len(k)}")
    if model != "plumb_bob" or len(d) not in (4, 5):
        raise CalibrationError(f"{path}: only the plumb_bob model with 4 or 5 coefficients is supported, got {model!r} with {len(d)}")
    if width < 1 or height < 1 or k[0] <= 0 or k[4] <= 0:
        raise CalibrationError(f"{path}: image size and focal lengths must be positive")
    return Intrinsics(width, height, k[0], k[4], k[2], k[5], tuple(d + [0.0] * (5 - len(d))))


def write_calibration(path: str | Path, intrinsics: Intrinsics, camera_name: str = "front") -> None:
    import yaml

    i = intrinsics
    matrix = [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
    data = {
        "image_width": i.width,
        "image_height": i.height,
        "camera_name": camera_name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": matrix},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": list(i.distortion)},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]},
    }
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


@dataclass(frozen=True)
class CalibrationResult:
    intrinsics: Intrinsics
    rms_px: float  # reprojection error
    frames_used: int
    frames_seen: int


def calibrate(frames: Iterable[np.ndarray], board: tuple[int, int] = (9, 6), square_m: float = 0.025) -> CalibrationResult:
    """OpenCV's chessboard calibration over frames (H, W) gray or (H, W, 3) RGB; ``board`` counts
    the inner corners (columns, rows)."""
    pattern = np.zeros((board[0] * board[1], 3), np.float32)
    pattern[:, :2] = np.mgrid[0 : board[0], 0 : board[1]].T.reshape(-1, 2) * square_m
    object_points, image_points, size, seen = [], [], None, 0
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for frame in frames:
        seen += 1
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise CalibrationError(f"frame {seen} is {gray.shape[1]}x{gray.shape[0]}, the first was {size[0]}x{size[1]}: calibrate one resolution at a time")
        found, corners = cv2.findChessboardCorners(gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if found:
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
            object_points.append(pattern)
            image_points.append(corners)
    if len(image_points) < 3:
        raise CalibrationError(
            f"found a {board[0]}x{board[1]} chessboard in {len(image_points)} of {seen} frames; need at least 3 "
            "(check --board: it counts inner corners, columns x rows)"
        )
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None)
    d = tuple(float(v) for v in np.ravel(distortion)[:5])
    intrinsics = Intrinsics(size[0], size[1], float(matrix[0, 0]), float(matrix[1, 1]), float(matrix[0, 2]), float(matrix[1, 2]), d)
    return CalibrationResult(intrinsics, float(rms), len(image_points), seen)


def read_frames(source: str | Path) -> list[np.ndarray]:
    """RGB frames from a folder of images, a video file or an MCAP recording's camera images."""
    source = Path(source)
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"))
        if not files:
            raise CalibrationError(f"{source}: no images (.png, .jpg, .bmp, .tif) in this folder")
        frames = []
        for file in files:
            image = cv2.imread(str(file), cv2.IMREAD_COLOR)
            if image is None:
                raise CalibrationError(f"{file}: not a readable image")
            frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        return frames
    if not source.exists():
        raise CalibrationError(f"{source}: no such folder, video or recording")
    if source.suffix.lower() == ".mcap":
        from robot_bridge import protocol
        from robot_bridge.recording import read_messages

        messages, _ = read_messages(source)
        frames = [
            protocol.decode(m.data, protocol.encoding_for(protocol.IMAGE), protocol.IMAGE).image
            for _, channel, m in messages
            if channel.topic.endswith("/camera/image_raw")
        ]
        if not frames:
            raise CalibrationError(f"{source}: no camera images (a topic ending in /camera/image_raw) in this recording")
        return frames
    capture = cv2.VideoCapture(str(source))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    capture.release()
    if not frames:
        raise CalibrationError(f"{source}: not a readable video")
    return frames
