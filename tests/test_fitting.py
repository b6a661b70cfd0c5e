"""dqnbot fit-world: the simulator's colours and camera mount recovered from frames of a known world."""

import dataclasses
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.cli import main
from robot_bridge.tomlconfig import from_dict, load_toml, toml_text
from sim.calibration import Intrinsics
from sim.config import CameraConfig, SimConfig
from sim.fitting import FitError, centre_line_poses, fit_world, simulated_frames, working_camera

ROBOT_WORLD = {  # another robot's world: its colours, a textured floor, its camera lower, pitched less, turned and rolled
    "appearance": {"floor_rgb": [120, 100, 80], "line_rgb": [235, 225, 180], "wall_rgb": [40, 40, 45], "texture": 8.0},
    "cameras": [{"height_m": 0.185, "pitch_deg": 26.5, "yaw_deg": 2.0, "roll_deg": 1.5, "hfov_deg": 64.0, "capture_width": 320, "capture_height": 192}],
}
PLACES = (0, 180, 360)  # centre-line points of the figure-8, facing along it


def robot_frames(world: dict, places=PLACES, blur_px=1.0) -> tuple[list[np.ndarray], np.ndarray]:
    """What a robot's camera in ``world`` takes from ``places``, at its capture size, blurred and noisy."""
    config = from_dict(SimConfig, world)
    poses = centre_line_poses(config, places)
    return simulated_frames(config, poses, blur_px), poses


def frame_arguments(folder, frames, poses) -> list[str]:
    """The frames saved as PNGs in ``folder``, as fit-world's --frame arguments."""
    args = []
    for k, (frame, (x, y, heading)) in enumerate(zip(frames, poses)):
        cv2.imwrite(str(folder / f"frame{k}.png"), frame[..., ::-1])
        args += ["--frame", str(folder / f"frame{k}.png"), f"{x:.4f},{y:.4f},{math.degrees(heading):.3f}"]
    return args


def paper_camera(**changes) -> SimConfig:
    return from_dict(SimConfig, {"cameras": [{"capture_width": 320, "capture_height": 192, **changes}]})


def test_a_fit_from_the_papers_mount_recovers_the_robots_mount_and_colours():
    frames, poses = robot_frames(ROBOT_WORLD)
    fit = fit_world(paper_camera(), frames, poses, ("height", "pitch", "yaw", "roll", "hfov"))
    truth = ROBOT_WORLD["cameras"][0]
    assert fit.mount["height_m"] == pytest.approx(truth["height_m"], abs=0.004)
    for angle in ("pitch_deg", "yaw_deg", "roll_deg", "hfov_deg"):
        assert fit.mount[angle] == pytest.approx(truth[angle], abs=0.6), angle
    for name in ("floor_rgb", "line_rgb", "wall_rgb"):
        assert np.abs(np.subtract(fit.colours[name], ROBOT_WORLD["appearance"][name])).max() <= 3, (name, fit.colours[name])
    assert fit.rms_after < fit.rms_before / 2
    assert 0.03 < fit.shares["line_rgb"] < 0.1 < fit.shares["wall_rgb"] < fit.shares["floor_rgb"]


def test_one_frame_at_the_observation_size_is_enough_for_the_mount():
    small = dataclasses.replace(CameraConfig(), height_m=0.19, pitch_deg=28.0, yaw_deg=-3.0)
    frames, poses = robot_frames({"cameras": [dataclasses.asdict(small)]}, places=(100,), blur_px=0.5)
    fit = fit_world(SimConfig(), frames, poses)
    assert frames[0].shape == (30, 50, 3)
    # an uncalibrated lens: its field of view is fitted too
    assert fit.mount == pytest.approx({"height_m": 0.19, "pitch_deg": 28.0, "yaw_deg": -3.0, "roll_deg": 0.0, "hfov_deg": 70.0}, abs=0.6)


def test_a_calibrated_lens_is_scaled_to_the_working_size_as_its_pinhole_would_be():
    pinhole = Intrinsics.from_hfov(320, 192, 64.0)
    calibrated = CameraConfig(capture_width=320, capture_height=192, fx=pinhole.fx, fy=pinhole.fy, cx=pinhole.cx, cy=pinhole.cy)
    working = working_camera(calibrated, (640, 384)).intrinsics()
    expected = Intrinsics.from_hfov(160, 96, 64.0)
    assert (working.width, working.height) == (160, 96)
    assert (working.fx, working.fy, working.cx, working.cy) == pytest.approx((expected.fx, expected.fy, expected.cx, expected.cy), abs=1e-9)


@pytest.mark.parametrize(
    "config, frame_shape, fit, message",
    [
        (paper_camera(), (240, 320, 3), ("pitch",), "the frames are 320x240 but the camera captures 320x192, another shape: set capture_width = 320"),
        (paper_camera(fx=260.0, fy=260.0, cx=160.0, cy=96.0), (192, 320, 3), ("hfov",), "the camera's lens is calibrated"),
        (paper_camera(), (192, 320, 3), ("tilt",), "cannot fit tilt: choose from height, forward, pitch, yaw, roll, hfov"),
    ],
)
def test_what_a_fit_cannot_use_is_refused_with_the_reason(config, frame_shape, fit, message):
    with pytest.raises(FitError, match=message):
        fit_world(config, [np.zeros(frame_shape, np.uint8)], np.array([[1.5, 1.5, 0.0]]), fit)


def test_fit_world_writes_a_config_that_keeps_the_rest_of_the_world(tmp_path, capsys):
    args = frame_arguments(tmp_path, *robot_frames(ROBOT_WORLD))
    start = tmp_path / "start.toml"
    start.write_text('[sim.exposure]\nspeed = 0.5\n[[sim.cameras]]\nname = "front"\ncapture_width = 320\ncapture_height = 192\nhfov_deg = 64.0\n')
    out = tmp_path / "fitted.toml"
    assert main(["fit-world", *args, "--config", str(start), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "camera  height_m 0.2 -> " in printed and "pitch_deg 30 -> " in printed and f"wrote {out}" in printed
    assert "warning" not in printed  # one exposure for all the frames
    fitted = load_toml(SimConfig, out, "sim")
    assert fitted.exposure.speed == 0.5 and fitted.cameras[0].capture_width == 320
    assert fitted.cameras[0].pitch_deg == pytest.approx(26.5, abs=0.6)
    assert np.abs(np.subtract(fitted.appearance.floor_rgb, (120, 100, 80))).max() <= 3

    before = out.read_text()
    assert main(["fit-world", *args[:3], "--config", str(out), "-o", str(out)]) == 0  # the world fitted again, in place
    assert f"kept the {out} before the fit as {out}.bak" in capsys.readouterr().out
    assert Path(f"{out}.bak").read_text() == before and load_toml(SimConfig, out, "sim").exposure.speed == 0.5
    assert main(["fit-world", "--frame", str(tmp_path / "frame0.png"), "1.5,1.5"]) == 2
    assert "expected X,Y,HEADING" in capsys.readouterr().err
    assert main(["fit-world", "--frame", str(tmp_path / "frame0.png"), "0.05,0.05,0", "-o", str(tmp_path / "x.toml")]) == 2
    assert "the robot does not fit on the road there" in capsys.readouterr().err


def test_toml_text_writes_arrays_of_tables_that_read_back():
    data = {"sim": {"max_episode_steps": 5, "appearance": {"floor_rgb": [1, 2, 3]}, "cameras": [{"name": "left", "yaw_deg": 30.0}, {"name": "right"}]}}
    assert tomllib.loads(toml_text(data)) == data


def test_frames_of_another_exposure_are_pointed_out(tmp_path, capsys):
    frames, poses = robot_frames(ROBOT_WORLD)
    frames[1] = np.clip(frames[1] * 1.4, 0, 255).astype(np.uint8)  # the auto exposure opened up for this one
    args = frame_arguments(tmp_path, frames, poses)
    start = tmp_path / "start.toml"
    start.write_text("[[sim.cameras]]\ncapture_width = 320\ncapture_height = 192\n")
    assert main(["fit-world", *args, "--config", str(start), "--fit", "none", "-o", str(tmp_path / "fitted.toml")]) == 0
    assert "warning: the floor's mean gray differs between the frames" in capsys.readouterr().out
    fit = fit_world(paper_camera(), frames, poses, ())
    assert fit.floor_grays[1] == pytest.approx(1.4 * fit.floor_grays[0], rel=0.05)
