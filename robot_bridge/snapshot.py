"""Frames as the robot's camera captures them, before the bridge shrinks them: for
``dqnbot calibrate-camera`` (chessboard views) and ``dqnbot fit-world`` (views of the track from
known poses)."""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable
from pathlib import Path

import cv2

from robot_bridge.config import CameraConfig
from robot_bridge.drivers import Camera


def parse_pose(text: str) -> tuple[float, float, float]:
    """"X,Y,HEADING" (metres from the arena's corner, degrees from +x) as three numbers."""
    try:
        x, y, heading = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"expected X,Y,HEADING (metres, metres, degrees), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, heading)):
        raise ValueError(f"expected finite numbers for X,Y,HEADING, got {text!r}")
    return x, y, heading


def snapshots(camera: Camera, config: CameraConfig, folder: Path, lines: Iterable[str] | None = None, out=None) -> list[Path]:
    """``dqnbot bridge --snapshot``: a frame as the camera captures it, before the shrink, for
    each line read (Enter, or the pose the robot stands at, X,Y,HEADING), until "q" or the end of
    the input. Frames are numbered on from those already in ``folder``; none is overwritten.
    Prints the ``dqnbot fit-world`` command for the frames given a pose."""
    lines, out = sys.stdin if lines is None else lines, sys.stdout if out is None else out
    folder.mkdir(parents=True, exist_ok=True)
    taken = [int(p.stem.partition("-")[2]) for p in folder.glob("frame-*.png") if p.stem.partition("-")[2].isdigit()]
    number = max(taken, default=-1) + 1
    print("Enter: save a frame; X,Y,HEADING then Enter: save one taken at that pose (metres, metres, degrees); q: stop", file=out, flush=True)
    if config.source == "picamera2" and config.auto_exposure:
        print("the camera's auto exposure is on: for dqnbot fit-world lock it ([camera] auto_exposure = false)", file=out)
    saved, posed = [], []
    for line in lines:
        answer = line.strip()
        if answer.lower() == "q":
            break
        try:
            pose = parse_pose(answer) if answer else None
        except ValueError as error:
            print(f"{error}; no frame saved", file=out, flush=True)
            continue
        frame = camera.capture()
        path = folder / f"frame-{number:03d}.png"
        number += 1
        if not cv2.imwrite(str(path), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
        saved.append(path)
        if pose is not None:
            posed.append(f"--frame {path} {answer}")
        print(f"{path}: {frame.shape[1]}x{frame.shape[0]}" + (f" at {answer}" if pose else ""), file=out, flush=True)
    print(f"saved {len(saved)} frames in {folder}", file=out)
    if posed:
        print("fit the simulator to them: dqnbot fit-world --config world.toml -o world.toml " + " ".join(posed), file=out)
    return saved
