"""The arena, the robot's motion, its sensors and its camera, against geometry worked out by hand."""

import math

import numpy as np
import pytest
import shapely

from robot_bridge.config import DriveConfig
from robot_bridge.kinematics import twist_to_wheels
from sim.camera import BODY, CameraRig
from sim.config import CameraConfig, RobotConfig, SimConfig, TrackConfig
from sim.core import Simulation
from sim.track import FLOOR, LINE, TRACKS, WALL, build_track


@pytest.mark.parametrize("name", sorted(TRACKS))
def test_road_is_60_cm_wide_everywhere_and_fits_the_arena(name):
    track = build_track(TrackConfig(name=name))
    lo_x, lo_y, hi_x, hi_y = track.road.bounds
    assert 0 < lo_x and 0 < lo_y and hi_x < 3.0 and hi_y < 3.0
    boundary = track.road.boundary
    # Away from the crossing, the nearest edge is half the road width from the centre line.
    crossing = shapely.Point(1.5, 1.5)
    checked = 0
    for x, y in track.centerline[::10]:
        point = shapely.Point(x, y)
        if name == "figure8" and point.distance(crossing) < 0.7:
            continue
        assert boundary.distance(point) == pytest.approx(0.30, abs=0.01)
        checked += 1
    assert checked > 40


def test_raster_map_agrees_with_the_road_polygon():
    track = build_track(TrackConfig())
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 3, (4000, 2))
    inside = shapely.contains_xy(track.road, points[:, 0], points[:, 1])
    near_edge = shapely.distance(track.road.boundary, shapely.points(points)) < 0.01
    classes = track.classes(points[:, 0], points[:, 1])
    assert np.array_equal((classes != WALL)[~near_edge], inside[~near_edge])


def test_centre_line_is_painted_and_the_8_crosses_itself():
    track = build_track(TrackConfig())
    x, y = track.centerline.T
    assert (track.classes(x, y) == LINE).all()
    assert not shapely.LineString(np.vstack([track.centerline, track.centerline[:1]])).is_simple
    oval = build_track(TrackConfig(name="oval")).centerline
    assert shapely.LineString(np.vstack([oval, oval[:1]])).is_simple


def _straight_pose(track, heading_offset=0.0):
    """On the oval's lower straight, at its middle: walls are the lines 0.3 m to either side."""
    x, y = track.centerline.T
    k = int(np.argmin(np.abs(x - 1.5) + 10 * (y > 1.5)))
    return np.array([x[k], y[k], track.tangent_angle[k] + heading_offset])


def _place(sim, pose) -> None:
    """Robot 0 at ``pose``, at rest, its place on the centre line found."""
    sim.physics.place(0, *pose)
    sim._poses[0] = pose
    sim.track_index[:] = sim.track.nearest_index(pose[:1], pose[1:2])


@pytest.mark.parametrize("offset_deg", [0.0, 20.0, -35.0])
def test_range_sensors_match_the_distance_to_straight_walls(offset_deg):
    config = SimConfig(track=TrackConfig(name="oval"))
    sim = Simulation(config)
    pose = _straight_pose(sim.track, math.radians(offset_deg))
    ranges = sim.range_sensors.read(pose[None])[0]
    tangent = pose[2] - math.radians(offset_deg)
    for angle, measured in zip(sim.range_sensors.angles, ranges):
        across = math.sin(pose[2] + angle - tangent)  # component across the road
        along = math.cos(pose[2] + angle - tangent)
        if abs(across) < 1e-6 or abs(along) * 0.30 / abs(across) > 0.45:
            continue  # the beam leaves the 1 m straight before meeting its wall
        expected = 0.30 / abs(across) - config.robot.body_radius_m
        if expected > config.ranges.max_m:
            assert measured == np.inf
        else:
            assert measured == pytest.approx(expected, abs=0.005)


def test_range_sensor_limits_and_paper_value():
    from robot_bridge.ranges import paper_value

    assert paper_value(np.array([0.0, 0.01, 0.355, 0.70, 0.8, np.inf]), 0.01, 0.70).tolist() == pytest.approx(
        [1000.0, 1000.0, 500.0, 0.0, 0.0, 0.0]
    )


@pytest.mark.parametrize(
    "action, travel, turn_deg",
    [(0, 0.050, 0.0), (1, 0.070, -13.2), (2, 0.070, 13.2), (3, -0.050, 0.0)],
)
def test_motion_primitives_match_the_paper_within_5_percent(action, travel, turn_deg):
    """With the wheels already at speed: from rest, the acceleration limit takes its share."""
    config = SimConfig(track=TrackConfig(name="oval"))
    sim = Simulation(config)
    pose = _straight_pose(sim.track)
    _place(sim, pose)
    sim.wheels.left[:], sim.wheels.right[:] = twist_to_wheels(*sim.actions[action], config.drive)
    result = sim.step(np.array([action]), [np.random.default_rng(0)])
    after = sim.poses()[0]
    assert not result.collided[0]
    turned = math.degrees(after[2] - pose[2])
    moved = math.hypot(after[0] - pose[0], after[1] - pose[1])
    forward = math.cos(pose[2]) * (after[0] - pose[0]) + math.sin(pose[2]) * (after[1] - pose[1])
    chord = abs(travel) * (math.sin(math.radians(turn_deg) / 2) / (math.radians(turn_deg) / 2) if turn_deg else 1.0)
    assert moved == pytest.approx(chord, rel=0.05)
    assert math.copysign(1, forward) == math.copysign(1, travel)
    assert turned == pytest.approx(turn_deg, abs=0.05 * 13.2)


def test_from_rest_the_wheels_speed_up_at_the_acceleration_limit():
    config = SimConfig(track=TrackConfig(name="oval"))
    sim = Simulation(config)
    pose = _straight_pose(sim.track)
    _place(sim, pose)
    sim.step(np.array([0]), [np.random.default_rng(0)])
    moved = math.hypot(*(sim.poses()[0, :2] - pose[:2]))
    # Each substep's speed is at most a x dt more than the one before, as the bridge's updates are.
    v, a = 0.25, config.drive.max_acceleration_m_s2
    dt = config.motion.period_s / sim.physics.substeps
    ramp = sum(min(v, (k + 1) * a * dt) * dt for k in range(sim.physics.substeps))
    assert moved == pytest.approx(ramp, rel=1e-3)
    assert moved < 0.05 - v * dt / 2
    assert sim.wheels.left[0] == sim.wheels.right[0] == pytest.approx(v)


def _camera_classes(track_name, pose, camera=CameraConfig()):
    track = build_track(TrackConfig(name=track_name))
    rig = CameraRig((camera,), RobotConfig(), track)
    return rig.classes(np.asarray(pose, float)[None])[0]


def test_camera_on_the_centre_line_sees_the_line_in_its_middle_columns():
    track = build_track(TrackConfig(name="oval"))
    classes = _camera_classes("oval", _straight_pose(track))
    h, w = classes.shape
    middle = classes[:, w // 2 - 2 : w // 2 + 2]
    seen = middle[middle != BODY]
    assert (seen == LINE).mean() > 0.5
    assert (classes[:, :5] == LINE).sum() == 0  # the line is not at the sides
    assert (classes[-1] == BODY).any() and not (classes[0] == BODY).any()  # the body at the bottom


def test_camera_facing_a_near_wall_sees_mostly_wall():
    track = build_track(TrackConfig(name="oval"))
    pose = _straight_pose(track)
    facing_wall = [pose[0], pose[1] - 0.15, pose[2] - math.pi / 2]  # 0.15 m from the outer wall, facing it
    classes = _camera_classes("oval", facing_wall)
    assert (classes[classes != BODY] == WALL).mean() > 0.8


def test_camera_with_a_level_pitch_sees_over_low_walls():
    track = build_track(TrackConfig(name="oval"))
    low = TrackConfig(name="oval", wall_height_m=0.05)
    rig = CameraRig((CameraConfig(pitch_deg=0.0),), RobotConfig(), build_track(low))
    classes = rig.classes(_straight_pose(track)[None])[0]
    assert (classes[0] == 4).all()  # sky above the walls
    assert (classes == FLOOR).any()


def test_three_cameras_sit_side_by_side():
    cameras = (CameraConfig(name="left", yaw_deg=60), CameraConfig(), CameraConfig(name="right", yaw_deg=-60))
    config = SimConfig(cameras=cameras)
    assert config.image_shape == (30, 150, 3)
    sim = Simulation(config)
    sim.restart(0, np.random.default_rng(0))
    assert sim.images().shape == (1, 30, 150, 3)


def test_no_tunnelling_through_walls_even_at_high_speed():
    from robot_bridge.actions import MotionConfig

    fast_robot = DriveConfig(max_linear_m_s=3.0, full_duty_speed_m_s=3.5, max_acceleration_m_s2=100.0)
    config = SimConfig(track=TrackConfig(name="oval"), motion=MotionConfig(forward_m=0.6), drive=fast_robot)  # 3 m/s
    sim = Simulation(config)
    rng = np.random.default_rng(0)
    for offset in np.linspace(-80, 80, 9):
        pose = _straight_pose(sim.track, math.radians(-90 + offset))
        _place(sim, pose)
        collided = False
        for _ in range(5):
            collided = sim.step(np.array([0]), [rng]).collided[0]
            if collided:
                break
        assert collided
        x, y, _ = sim.poses()[0]
        assert sim.track.clearance(x, y) > 0.0  # the centre never crossed the wall


def test_no_twist_sequence_however_extreme_moves_the_robot_through_a_wall_or_out_of_the_arena():
    """A property test over seeded random twist sequences, extreme finite values among them:
    after every step the robot is on the road, or the step ended the episode with a collision."""
    from sim.env import RoadEnv

    env = RoadEnv(SimConfig())
    rng = np.random.default_rng(0)
    extremes = np.array([0.0, 1e-300, 0.05, 0.4, 2.5, 50.0, 1e6, 1e300, np.finfo(float).max])
    radius = env.config.robot.body_radius_m
    for episode in range(40):
        env.reset(seed=episode)
        for _ in range(60):
            if rng.random() < 0.5:
                linear, angular = rng.choice(extremes, 2) * rng.choice([-1.0, 1.0], 2)
            else:
                linear, angular = rng.normal(0.0, [0.5, 5.0])
            _, _, terminated, _, info = env.step_twist(float(linear), float(angular))
            x, y, _ = info["pose"]
            assert 0 < x < 3 and 0 < y < 3
            assert env.sim.track.clearance(x, y) >= (0.0 if terminated else radius - 0.01)
            if terminated:
                break


@pytest.mark.parametrize("linear, angular", [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 0.0)])
def test_a_non_finite_twist_is_refused(linear, angular):
    from sim.env import RoadEnv

    env = RoadEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step_twist(linear, angular)


def test_motion_beyond_the_robots_limits_is_refused_with_the_key_named():
    from robot_bridge.actions import MotionConfig
    from robot_bridge.tomlconfig import ConfigError, validate

    with pytest.raises(ConfigError, match=r"sim.motion: action forward .* exceeds the robot's limits in sim.drive"):
        validate(SimConfig(motion=MotionConfig(forward_m=0.2)), "sim")
