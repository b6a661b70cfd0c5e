"""docs/guide.md, run as written: every dqnbot line in order, in a folder of its own. What only a
real robot can do is stood in for at its lowest layer: the camera's snapshots come from
--fake-hardware playing frames made here (a chessboard through a known lens, the arena through
that lens from the poses the guide types), the Pi's checks run on --fake-hardware, the drive on
--sitl over loopback; budgets are cut to seconds."""

import math
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import ROOT, free_port
from test_randomization import _chessboard_views

GUIDE = Path(ROOT, "docs", "guide.md")
BUDGET = "[dqn]\nlearning_starts = 64\n\n[evaluation]\ninterval = 40\nsteps = 100\n"  # a training of seconds, with evaluations


def guide_commands() -> list[str]:
    """The dqnbot lines of the guide's sh blocks, in order, comments off."""
    blocks = re.findall(r"```sh\n(.*?)```", GUIDE.read_text(), re.S)
    lines = [line.split("  #")[0].strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if line.startswith("dqnbot ")]


def the_lens():
    from sim.calibration import Intrinsics

    return Intrinsics(320, 240, 262.0, 258.0, 163.0, 117.0)


def arena_views(folder: Path, poses) -> None:
    """The arena as the robot's camera (the known lens, a mount and colours unlike the paper's) sees it from ``poses``."""
    from robot_bridge.tomlconfig import from_dict
    from sim.config import SimConfig
    from sim.fitting import simulated_frames

    lens = the_lens()
    world = from_dict(SimConfig, {
        "appearance": {"floor_rgb": [120, 100, 80], "line_rgb": [235, 225, 180], "wall_rgb": [40, 40, 45]},
        "cameras": [{"height_m": 0.19, "pitch_deg": 27.0, "yaw_deg": 1.5, "capture_width": 320, "capture_height": 240,
                     "fx": lens.fx, "fy": lens.fy, "cx": lens.cx, "cy": lens.cy}],
    }, "sim")  # fmt: skip
    folder.mkdir()
    for k, frame in enumerate(simulated_frames(world, np.array(poses))):
        cv2.imwrite(str(folder / f"{k}.png"), frame[..., ::-1])


def run(args, cwd, stdin="", timeout=300):
    result = subprocess.run([sys.executable, "-m", "agent.cli", *args], cwd=cwd, input=stdin, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"dqnbot {shlex.join(args)}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result.stdout


@pytest.mark.slow
def test_the_guide_runs_end_to_end(tmp_path):
    commands = guide_commands()
    fit = next(c for c in commands if c.startswith("dqnbot fit-world"))
    poses_typed = re.findall(r"--frame \S+ (\S+)", fit)
    poses = [(float(x), float(y), math.radians(float(h))) for x, y, h in (p.split(",") for p in poses_typed)]
    boards = tmp_path / "board-views"
    boards.mkdir()
    for k, view in enumerate(_chessboard_views(the_lens())):
        cv2.imwrite(str(boards / f"{k:02d}.png"), cv2.cvtColor(view, cv2.COLOR_GRAY2BGR))
    arena_views(tmp_path / "arena-views", poses)
    work = tmp_path / "home"
    (work / "docs" / "examples").mkdir(parents=True)
    shutil.copy(Path(ROOT, "docs", "examples", "robot.toml"), work / "docs" / "examples" / "robot.toml")
    shutil.copy(Path(ROOT, "docs", "examples", "robot.toml"), work / "robot.toml")  # the guide's cp
    world_start = re.search(r"```toml\n(\[\[sim.cameras\]\].*?)```", GUIDE.read_text(), re.S).group(1)
    port = free_port()
    pi = f"tcp/127.0.0.1:{port}"
    bridge = runtime = None
    try:
        for command in commands:
            args = shlex.split(command.replace("tcp/<pi>:7447", pi).replace("tcp/0.0.0.0:7447", pi))[1:]
            name, stdin = args[0], ""
            if name == "bridge" and "--snapshot" in args:
                calib = "calib/" in args
                args += ["--fake-hardware", "--camera-source", str(boards if calib else tmp_path / "arena-views")]
                stdin = "\n" * 12 + "q\n" if calib else "\n".join(poses_typed) + "\nq\n"
            elif name == "bridge" and args[-1] == "--check" and "--sitl" not in args and "--fake-hardware" not in args:
                args.append("--fake-hardware")  # the Pi's check
            elif name == "bridge":  # the robot on the wire: the SITL robot
                bridge = subprocess.Popen([sys.executable, "-m", "agent.cli", *args, "--sitl", "--status-every", "0"], cwd=work,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
                continue
            if name == "calibrate-camera":
                run(args, work)
                (work / "world.toml").write_text(world_start + "\n" + BUDGET)
                continue
            if name == "train":
                args = [a for a in args if a not in ("--minutes", "30")] + ["--steps", "400", "--quiet"]
            if name == "robustness":
                args += ["--suite", "tiny", "--steps", "100"]
            if name == "run":
                runtime = subprocess.Popen([sys.executable, "-m", "agent.cli", *args, "--status-every", "0"], cwd=work,
                                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
                continue
            if name == "score":
                args[args.index("--steps") + 1] = "20"
            out = run(args, work, stdin)
            if name == "estop" and "--release" in args and runtime is None:
                time.sleep(0.5)
            if name == "fit-world":
                assert "wrote world.toml" in out
            if name == "score":
                assert "over the wire" in out
        assert (work / "mine.onnx").exists() and (work / "compare.png").exists()
        assert bridge is not None and bridge.poll() is None and runtime is not None and runtime.poll() is None
    finally:
        for process in (runtime, bridge):
            if process is not None:
                process.terminate()
                process.wait(20)
