"""Domain randomisation and a world matched to a robot: each parameter does what it says, and a seed fixes it all."""

import math

import numpy as np
import pytest

from robot_bridge.tomlconfig import ConfigError, from_dict
from sim import RoadEnv, SimConfig, VectorRoadEnv
from sim.camera import PALETTE
from sim.config import AppearanceConfig, CameraConfig, RandomizationConfig
from sim.randomization import ROBUST_RANGES, Conditions

WIDE = from_dict(SimConfig, {"randomization": ROBUST_RANGES})


def _straight_start(env: RoadEnv) -> None:
    """Robot 0 on the oval's bottom straight, on the centre line, facing along it."""
    track = env.sim.track
    k = int(np.argmin(np.abs(track.centerline[:, 1] - track.centerline[:, 1].min()) + np.abs(track.centerline[:, 0] - 1.5)))
    env.sim.physics.place(0, *track.centerline[k], track.tangent_angle[k])
    env.sim._poses[0] = (*track.centerline[k], track.tangent_angle[k])
    env.sim.track_index[0] = k


def _view(conditions: Conditions | None = None, config: SimConfig | None = None) -> np.ndarray:
    env = RoadEnv(config or SimConfig(), track="oval")
    env.reset(seed=0)
    if conditions is not None:
        env.sim.set_conditions(0, conditions)
    _straight_start(env)
    return env.sim.images()[0]


def test_a_seed_reproduces_a_randomised_episode_bit_for_bit():
    runs = []
    for _ in range(2):
        env = RoadEnv(WIDE)
        observation, _ = env.reset(seed=3)
        frames = [observation["camera"]]
        for action in np.random.default_rng(2).integers(0, 4, 150):
            observation, *_ = env.step(int(action))
            frames.append(observation["camera"])
        runs.append(np.stack(frames))
    assert np.array_equal(runs[0], runs[1])
    other = RoadEnv(WIDE)
    assert not np.array_equal(other.reset(seed=4)[0]["camera"], runs[0][0])


def test_an_episodes_conditions_depend_on_its_seed_and_number_not_on_how_long_earlier_episodes_were():
    def conditions_of_third_episode(policy_action: int) -> dict:
        env = RoadEnv(WIDE)
        env.reset(seed=9)
        for _ in range(2):
            for _ in range(int(np.random.default_rng(policy_action).integers(1, 40))):
                env.step(policy_action)
            env.reset()
        return env.sim.conditions[0].as_dict()

    assert conditions_of_third_episode(0) == conditions_of_third_episode(3)


def test_brightness_raises_the_mean_pixel_value_and_gamma_lowers_it():
    plain = _view(Conditions())
    assert _view(Conditions(brightness=1.5)).mean() > plain.mean() + 20
    assert _view(Conditions(gamma=1.6)).mean() < plain.mean() - 10
    assert np.array_equal(_view(Conditions()), plain)


def test_yaw_moves_the_road_in_the_image():
    def line_column(yaw_deg: float) -> float:
        config = SimConfig(appearance=AppearanceConfig(line_rgb=(255, 0, 0)))
        offsets = {"camera_height_m": 0.0, "camera_forward_m": 0.0, "camera_pitch_deg": 0.0, "camera_yaw_deg": yaw_deg, "camera_roll_deg": 0.0, "hfov_scale": 1.0}
        image = _view(Conditions(camera_offsets=offsets), config)
        red = (image[..., 0] == 255) & (image[..., 1] == 0)
        return float(np.argwhere(red)[:, 1].mean())

    centre = line_column(0.0)
    assert abs(centre - 24.5) < 2
    assert line_column(6.0) > centre + 2  # the camera turns left: the road slides right
    assert line_column(-6.0) < centre - 2


def test_wheel_gain_curves_the_path_and_delay_postpones_a_command():
    def drive(conditions: Conditions, steps: int = 10) -> np.ndarray:
        env = RoadEnv(track="oval")
        env.reset(seed=0)
        env.sim.set_conditions(0, conditions)
        _straight_start(env)
        start = env.sim.poses()[0].copy()
        for _ in range(steps):
            env.step(0)
        return env.sim.poses()[0] - start

    assert abs(drive(Conditions())[2]) < 1e-9
    assert drive(Conditions(wheel_gain=np.array([1.1, 0.9])))[2] < -0.05  # left wheel faster: turns right
    assert drive(Conditions(wheel_gain=np.array([0.9, 1.1])))[2] > 0.05
    assert np.hypot(*drive(Conditions(action_delay_steps=1), steps=1)[:2]) == 0.0
    assert np.hypot(*drive(Conditions(action_delay_steps=1), steps=2)[:2]) > 0.03


def test_latency_within_a_period_holds_the_wheels_to_the_command_before_for_its_share_of_the_period():
    def moves(conditions: Conditions, actions=(0, 0, 1, 1)) -> list[tuple[float, float]]:
        """Metres from the start and radians turned after each step."""
        env = RoadEnv(track="oval")
        env.reset(seed=0)
        env.sim.set_conditions(0, conditions)
        _straight_start(env)
        start, out = env.sim.poses()[0].copy(), []
        for action in actions:
            env.step(action)
            pose = env.sim.poses()[0]
            out.append((float(np.hypot(*(pose[:2] - start[:2]))), float(pose[2] - start[2])))
        return out

    on_time, late = moves(Conditions()), moves(Conditions(latency_s=0.08))  # 2 of a period's 5 substeps
    assert 0.3 * on_time[0][0] < late[0][0] < 0.75 * on_time[0][0]  # from rest, the first command starts late
    assert late[2][1] < 0 and abs(late[2][1]) < 0.75 * abs(on_time[2][1])  # the first turn does too
    # a latency of a whole period is a one-period action delay
    assert np.allclose(moves(Conditions(latency_s=0.2)), moves(Conditions(action_delay_steps=1)), rtol=0, atol=1e-9)
    with pytest.raises(ConfigError, match=r"randomization.latency_s: must not exceed one control period \(sim.motion.period_s = 0.2 s\)"):
        from_dict(SimConfig, {"randomization": {"latency_s": [0.0, 0.3]}}, "sim")


def test_a_repeated_frame_is_the_previous_one_and_range_dropouts_read_nothing():
    env = RoadEnv()
    env.reset(seed=0)
    env.sim.set_conditions(0, Conditions(frame_repeat=1.0, range_dropout=1.0))
    first, *_ = env.step(0)
    second, *_ = env.step(0)
    assert np.array_equal(first["camera"], second["camera"])
    assert np.isinf(second["range"]).all()


def test_range_dropouts_and_repeated_frames_come_at_their_rates():
    env = RoadEnv(track="oval")
    env.reset(seed=0)
    env.sim.set_conditions(0, Conditions(frame_repeat=0.3, range_dropout=0.25, noise_std=5.0))
    quiet = env.sim.range_sensors.read(env.sim.poses()[:1])[0]
    reads, frames = [], []
    for step in range(1, 401):  # the robot stands while its episode's steps go by
        env.sim.episode_steps[0] = step
        reads.append(env.sim._read_ranges(np.array([0]))[0])
        frames.append(env.sim.images())
    assert 0.22 < np.isinf(np.array(reads)[:, np.isfinite(quiet)]).mean() < 0.28
    repeated = np.mean([np.array_equal(a, b) for a, b in zip(frames, frames[1:])])  # a frame matches the one before only when repeated
    assert 0.25 < repeated < 0.35
    assert np.array_equal(env.sim.images(), env.sim.images())  # a step's frame, however often it is asked for


def test_step_noise_is_a_hash_of_the_episode_key_and_the_step():
    from sim.randomization import FRAME_REPEAT, PIXEL_NOISE, add_range_noise, step_uniforms

    keys, steps = np.array([1, 1, 2], np.uint64), np.array([5, 6, 5])
    u = step_uniforms(keys, steps, PIXEL_NOISE, 1000)
    assert u.shape == (3, 1000) and 0 <= u.min() and u.max() < 1
    assert np.array_equal(u, step_uniforms(keys, steps, PIXEL_NOISE, 1000))
    assert not np.isclose(u[0], u[1]).any() and not np.isclose(u[0], u[2]).any()  # another step, another episode
    assert not np.isclose(u[0], step_uniforms(keys, steps, FRAME_REPEAT, 1000)[0]).any()  # another stream
    many = step_uniforms(np.arange(200, dtype=np.uint64), np.zeros(200, np.int64), PIXEL_NOISE, 500).ravel()
    assert abs(many.mean() - 0.5) < 0.005 and abs(np.corrcoef(many[:-1], many[1:])[0, 1]) < 0.01
    # range noise: gaussian of the robot's strength, readings dropped at its rate, none nearer than min_m or past max_m
    readings, keys, steps = np.full((200, 500), 1.0), np.arange(200, dtype=np.uint64), np.zeros(200, np.int64)
    noisy = readings.copy()
    add_range_noise(noisy, np.arange(200), keys, steps, np.full(200, 0.01), np.zeros(200), 0.02, 2.0)
    normal = (noisy - 1.0) / 0.01
    assert abs(normal.mean()) < 0.01 and abs(normal.std() - 1) < 0.01 and abs(np.corrcoef(normal[:, :-1].ravel(), normal[:, 1:].ravel())[0, 1]) < 0.01
    again = readings.copy()
    add_range_noise(again, np.arange(200), keys, steps, np.full(200, 0.01), np.zeros(200), 0.02, 2.0)
    assert np.array_equal(noisy, again)
    some = readings[[150, 3]].copy()
    add_range_noise(some, np.array([150, 3]), keys, steps, np.full(200, 0.01), np.zeros(200), 0.02, 2.0)
    assert np.array_equal(some, noisy[[150, 3]])  # a row is its robot's, whichever robots are read
    dropped = readings.copy()
    add_range_noise(dropped, np.arange(200), keys, steps, np.zeros(200), np.where(keys < 100, 0.25, 0.0), 0.02, 2.0)
    assert 0.24 < np.isinf(dropped[:100]).mean() < 0.26 and np.isfinite(dropped[100:]).all() and (dropped[100:] == 1.0).all()
    edges = np.array([[0.0, 0.5, 2.5, np.inf]])
    add_range_noise(edges, np.zeros(1, int), keys[:1], steps[:1], np.zeros(1), np.zeros(1), 0.02, 2.0)
    assert edges.tolist() == [[0.02, 0.5, np.inf, np.inf]]


def test_the_compiled_frame_effects_are_opencvs_blur_with_the_vignette_and_the_noise():
    """Vignette, then OpenCV's GaussianBlur (BORDER_REPLICATE, its kernel size for float images), then
    the noise window, rounded: the compiled loop gives these to the level, for blurs narrower and
    wider than the frame, frames of some robots only, and robots with no effect at all."""
    import cv2

    from sim.randomization import ImageEffects

    rng = np.random.default_rng(7)
    count, shape = 12, (30, 50, 3)
    effects = ImageEffects(shape, count)
    sigmas = [0.0, 0.03, 0.2, 0.5, 0.7, 1.0, 1.6, 3.0, 2.2, 10.0, 0.9, 0.0]
    vignettes, noise = rng.uniform(0, 0.6, count), rng.uniform(0, 12, count)
    vignettes[0] = noise[0] = 0.0  # robot 0: nothing to do
    for robot in range(count):
        effects.set_vignette(robot, vignettes[robot])
        effects.set_blur(robot, sigmas[robot])
    robots = np.array([0, 2, 3, 5, 7, 8, 9, 11])
    images = rng.integers(0, 256, (len(robots), *shape), dtype=np.uint8)
    draws = rng.random(len(robots))
    expected = []
    for k, robot in enumerate(robots):
        frame = images[k].astype(np.float32) * (1.0 - np.float32(vignettes[robot]) * effects.corner_falloff)
        if sigmas[robot] > 0.05:
            frame = cv2.GaussianBlur(frame, (0, 0), sigmas[robot], borderType=cv2.BORDER_REPLICATE)
        if noise[robot] > 0:
            start = int(draws[k] * (len(effects.noise_bank) - effects.frame_size))
            frame += np.float32(noise[robot]) * effects.noise_bank[start : start + effects.frame_size].reshape(shape)
        expected.append((np.clip(frame, 0, 255) + 0.5).astype(np.uint8))
    unchanged = images[0].copy()
    effects(images, robots, noise[robots], draws)
    difference = np.abs(images.astype(int) - np.array(expected, dtype=int))
    assert difference.max() <= 1 and (difference > 0).mean() < 1e-4  # OpenCV's SIMD rounding, now and then
    assert np.array_equal(images[0], unchanged)


def test_appearance_colours_texture_and_line_width_are_configuration():
    config = SimConfig(appearance=AppearanceConfig(floor_rgb=(90, 120, 60), line_rgb=(250, 240, 0)))
    image = _view(config=config)
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert (90, 120, 60) in colours and (250, 240, 0) in colours and tuple(PALETTE[1]) not in colours
    textured = _view(config=SimConfig(appearance=AppearanceConfig(texture=30.0)))
    floor = textured[(textured.max(axis=2) > 60) & (textured.max(axis=2) < 200)]
    assert len(np.unique(floor[:, 0])) >= 4 and floor[:, 0].min() < 110 < 140 < floor[:, 0].max()
    wide = from_dict(SimConfig, {"track": {"line_width_m": 0.06}})
    assert (_view(config=wide) == 255).all(axis=2).sum() > 1.5 * (_view() == 255).all(axis=2).sum()


def test_a_larger_capture_is_shrunk_to_the_observation_as_the_bridge_shrinks_real_frames():
    captured = _view(config=SimConfig(cameras=(CameraConfig(capture_width=200, capture_height=120),)))
    direct = _view()
    assert captured.shape == direct.shape == (30, 50, 3)
    assert len(np.unique(captured[..., 0])) > len(np.unique(direct[..., 0]))  # INTER_AREA mixes edges
    assert abs(captured.astype(float).mean() - direct.astype(float).mean()) < 6


def test_roll_tilts_the_line():
    def line_slope(roll_deg: float) -> float:
        config = SimConfig(cameras=(CameraConfig(roll_deg=roll_deg),), appearance=AppearanceConfig(line_rgb=(255, 0, 0)))
        image = _view(config=config)
        rows, cols = np.nonzero((image[..., 0] == 255) & (image[..., 1] == 0))
        return float(np.polyfit(rows, cols, 1)[0])

    level = line_slope(0.0)
    left, right = line_slope(8.0) - level, line_slope(-8.0) - level
    assert abs(left) > 0.1 and abs(right) > 0.1 and np.sign(left) == -np.sign(right)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"brightness": [2.0, 1.0]}, r"randomization.brightness: the range's low end must not exceed its high end"),
        ({"gamma": [0.0, 1.0]}, r"randomization.gamma: must lie within \[0.1, 10.0\]"),
        ({"action_delay_steps": [0, 1.5]}, r"randomization.action_delay_steps\[1\]: expected an integer"),
        ({"camera_yaw_deg": [-5.0]}, r"randomization.camera_yaw_deg: expected 2 values"),
        ({"wheel_gains": [1.0, 1.0]}, r"randomization.wheel_gains: unknown key"),
        ({"chance": 1.5}, r"randomization.chance: must be in \[0, 1\], got 1.5"),
        ({"exposure_speed": [0.0, 1.5]}, r"randomization.exposure_speed: must lie within \[0.0, 1.0\]"),
    ],
)
def test_bad_ranges_are_refused_with_a_message_naming_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(SimConfig, {"randomization": data})
    with pytest.raises(ConfigError, match=r"appearance.floor_rgb: each of R, G, B must be in \[0, 255\]"):
        from_dict(SimConfig, {"appearance": {"floor_rgb": [0, 300, 0]}})


def test_narrowed_ranges_shrink_towards_the_identity():
    wide = WIDE.randomization
    assert wide.narrowed(0.0) == RandomizationConfig()
    half = wide.narrowed(0.5)
    assert half.brightness == pytest.approx((0.75, 2.0)) and half.camera_yaw_deg == pytest.approx((-3.0, 3.0))
    assert wide.narrowed(1.0) is wide
    assert math.isclose(half.hfov_scale[0], 0.9)


def test_chance_leaves_each_parameter_at_its_identity_in_the_other_episodes():
    from sim.randomization import Conditions, draw

    some = from_dict(RandomizationConfig, {"brightness": [1.5, 2.0], "camera_yaw_deg": [2.0, 4.0], "colour_shift": [10.0, 20.0], "chance": 0.25})
    rng = np.random.default_rng(0)
    draws = [draw(some, rng, 7) for _ in range(2000)]
    bright = np.array([d.brightness != 1.0 for d in draws])
    yawed = np.array([d.camera_offsets["camera_yaw_deg"] != 0.0 for d in draws])
    shifted = np.array([bool((d.colour_shift != 0).any()) for d in draws])
    for changed in (bright, yawed, shifted):
        assert 0.21 < changed.mean() < 0.29
    assert abs(np.corrcoef(bright, yawed)[0, 1]) < 0.1  # each parameter on its own
    assert all(d.brightness >= 1.5 for d in np.array(draws)[bright]) and all(d.contrast == Conditions().contrast for d in draws)
    assert some.narrowed(0.5).chance == 0.25
    assert not from_dict(RandomizationConfig, {"brightness": [1.5, 2.0], "chance": 0.0}).enabled


def _chessboard_views(intrinsics, count=12, board=(9, 6), square_m=0.025, seed=0):
    """Synthetic views of a chessboard, projected through a known pinhole camera."""
    import cv2

    px = 40  # board image pixels per square
    squares = (board[0] + 1, board[1] + 1)
    margin = px
    image = np.full((squares[1] * px + 2 * margin, squares[0] * px + 2 * margin), 255, np.uint8)
    for r in range(squares[1]):
        for c in range(squares[0]):
            if (r + c) % 2 == 0:
                image[margin + r * px : margin + (r + 1) * px, margin + c * px : margin + (c + 1) * px] = 0
    # board-image pixel -> board plane metres, with the first inner corner at the origin
    to_plane = np.array([[square_m / px, 0, -(margin + px) * square_m / px], [0, square_m / px, -(margin + px) * square_m / px], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    views = []
    for _ in range(count):
        rvec = rng.uniform(-0.35, 0.35, 3)
        rotation = cv2.Rodrigues(rvec)[0]
        centre = np.array([board[0] - 1, board[1] - 1, 0]) * square_m / 2
        t = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.35, 0.5)]) - rotation @ centre
        homography = intrinsics.matrix @ np.column_stack([rotation[:, 0], rotation[:, 1], t]) @ to_plane
        views.append(cv2.warpPerspective(image, homography, (intrinsics.width, intrinsics.height), flags=cv2.INTER_AREA, borderValue=255))
    return views


def test_calibration_recovers_a_known_camera_within_2_percent(tmp_path):
    import cv2

    from sim.calibration import Intrinsics, calibrate, read_calibration, write_calibration

    truth = Intrinsics(320, 240, 262.0, 258.0, 163.0, 117.0)
    frames = tmp_path / "frames"
    frames.mkdir()
    for k, view in enumerate(_chessboard_views(truth)):
        cv2.imwrite(str(frames / f"view{k:02d}.png"), view)
    from agent.cli import main

    out = tmp_path / "camera.yaml"
    assert main(["calibrate-camera", str(frames), "--board", "9x6", "--square-m", "0.025", "-o", str(out)]) == 0
    found = read_calibration(out)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(found, name) == pytest.approx(getattr(truth, name), rel=0.02), name
    assert (found.width, found.height) == (320, 240)
    # the file is a CameraInfo YAML that a [[sim.cameras]] table can name
    config = from_dict(SimConfig, {"cameras": [{"calibration": str(out)}]})
    camera = config.cameras[0]
    assert (camera.capture_width, camera.capture_height, camera.fx) == (320, 240, found.fx) and camera.calibration == ""
    assert config.image_shape == (30, 50, 3)
    write_calibration(tmp_path / "again.yaml", found)
    assert read_calibration(tmp_path / "again.yaml") == found
    direct = calibrate(_chessboard_views(truth, count=6, seed=1))
    assert direct.frames_used == 6 and direct.rms_px < 0.5


def test_a_bad_calibration_file_is_named_in_the_message(tmp_path):
    (tmp_path / "broken.yaml").write_text("image_width: 320\n")
    with pytest.raises(ConfigError, match=r"cameras\[0\].calibration: .*broken.yaml: missing or malformed"):
        from_dict(SimConfig, {"cameras": [{"calibration": str(tmp_path / "broken.yaml")}]})
    with pytest.raises(ConfigError, match=r"cameras\[0\].calibration: .*no such calibration file"):
        from_dict(SimConfig, {"cameras": [{"calibration": str(tmp_path / "missing.yaml")}]})


def test_a_calibrated_lens_renders_like_the_pinhole_it_describes():
    from sim.calibration import Intrinsics

    ideal = Intrinsics.from_hfov(50, 30, 70.0)
    calibrated = SimConfig(cameras=(CameraConfig(fx=ideal.fx, fy=ideal.fy, cx=ideal.cx, cy=ideal.cy, distortion=(0.0,) * 5),))
    assert np.array_equal(_view(config=calibrated), _view())
    barrel = SimConfig(cameras=(CameraConfig(fx=ideal.fx, fy=ideal.fy, cx=ideal.cx, cy=ideal.cy, distortion=(-0.3, 0.05, 0.0, 0.0, 0.0)),))
    assert not np.array_equal(_view(config=barrel), _view())


@pytest.mark.parametrize("seed", range(6))
def test_a_random_road_is_seeded_smooth_fits_the_arena_and_crosses_itself_when_odd(seed):
    import shapely

    from sim.config import TrackConfig
    from sim.track import build_track

    config = TrackConfig(name="random", seed=seed, road_width_m=0.55)
    track = build_track(config)
    assert np.array_equal(track.centerline, build_track(TrackConfig(name="random", seed=seed, road_width_m=0.55)).centerline)
    lo_x, lo_y, hi_x, hi_y = track.road.bounds
    assert 0 < lo_x and 0 < lo_y and hi_x < 3 and hi_y < 3
    assert len(track.walls) == (3 if seed % 2 else 2)  # an 8 has two holes, a loop one
    # away from any crossing the road is its width wide: no two parts of it merged
    far_from_crossing = 0
    for x, y in track.centerline[::15]:
        others = np.hypot(*(track.centerline - (x, y)).T)
        if (others[np.abs(np.arange(len(others)) - int(np.argmin(others))) > 150] < 0.7).any():
            continue
        assert track.road.boundary.distance(shapely.Point(x, y)) == pytest.approx(0.275, abs=0.012)
        far_from_crossing += 1
    assert far_from_crossing > 20


def test_random_roads_change_with_the_episode_and_an_episodes_road_is_fixed_by_its_seed():
    env = RoadEnv(track="random")
    lengths = []
    for seed in (0, 1, 2, 0):
        env.reset(seed=seed)
        lengths.append(env.track_length)
    assert lengths[0] == lengths[3] and len(set(lengths)) >= 2
    widths = {env.sim.track.config.road_width_m for _ in range(12) if env.reset() is not None}
    assert len(widths) >= 3 and all(0.55 <= w <= 0.7 for w in widths)
    one = RoadEnv(track="random:5")
    one.reset(seed=0)
    first = one.track_length
    one.reset(seed=1)
    assert one.track_length == first and one.sim.track.config.seed == 5


def test_a_vector_env_on_random_roads_resumes_exactly_from_its_state():
    config = from_dict(SimConfig, {"track": {"name": "random", "random_roads": 4}, "randomization": {**ROBUST_RANGES, "latency_s": [0.0, 0.15]}})
    env = VectorRoadEnv(3, config)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 4, (120, 3))
    for batch in actions[:60]:
        env.step(batch)
    state = env.get_state()
    ahead = [env.step(batch)[0]["camera"] for batch in actions[60:]]
    other = VectorRoadEnv(3, config)
    other.reset(seed=99)
    other.set_state(state)
    again = [other.step(batch)[0]["camera"] for batch in actions[60:]]
    assert all(np.array_equal(a, b) for a, b in zip(ahead, again))


def _offsets(**given) -> dict:
    from sim.config import CAMERA_KEYS

    return {key: given.get(key, 1.0 if key == "hfov_scale" else 0.0) for key in CAMERA_KEYS}


def _gray(image: np.ndarray) -> np.ndarray:
    return image.astype(float).mean(axis=2)


def test_each_image_parameter_does_what_it_says():
    plain = _view(Conditions())
    assert _gray(_view(Conditions(contrast=0.5))).std() < 0.6 * _gray(plain).std()
    warm = _view(Conditions(channel_gain=np.array([1.3, 1.0, 0.7])))
    assert warm[..., 0].mean() > plain[..., 0].mean() + 10 and warm[..., 2].mean() < plain[..., 2].mean() - 10
    env = RoadEnv(track="oval")
    env.reset(seed=0)
    env.sim.set_conditions(0, Conditions(noise_std=8.0))
    _straight_start(env)
    a = env.sim.images()[0].astype(float)
    env.sim.episode_steps[0] += 1
    b = env.sim.images()[0].astype(float)
    assert 8.0 < np.std(a - b) < 14.0  # two frames' noise: sqrt(2) x 8, less what clipping takes
    sharp = np.abs(np.diff(_gray(plain), axis=1)).max()
    assert np.abs(np.diff(_gray(_view(Conditions(blur_px=1.0))), axis=1)).max() < 0.7 * sharp
    dark = _gray(_view(Conditions(vignette=0.5)))
    assert dark[:3, :3].mean() < 0.8 * _gray(plain)[:3, :3].mean() + 1 and abs(dark[14:16, 24:26].mean() - _gray(plain)[14:16, 24:26].mean()) < 8
    shifted = _view(Conditions(colour_shift=np.full((13, 3), 40.0)))
    assert shifted.astype(int).mean() > plain.astype(int).mean() + 30
    assert len(np.unique(_view(Conditions(texture=30.0), SimConfig(appearance=AppearanceConfig(texture_scale_m=0.03)))[..., 0])) > len(np.unique(plain[..., 0]))


def test_each_mount_parameter_moves_the_view_as_it_says():
    def floor_share(**offsets) -> float:
        image = _view(Conditions(camera_offsets=_offsets(**offsets)))
        return float((image.max(axis=2) > 20).mean())  # anything but the black walls

    def line_pixels(**offsets) -> int:
        image = _view(Conditions(camera_offsets=_offsets(**offsets)))
        return int((image == 255).all(axis=2).sum())

    level = floor_share()
    assert floor_share(camera_pitch_deg=7.0) > level > floor_share(camera_pitch_deg=-7.0)  # pitched down: more floor
    assert floor_share(camera_height_m=0.035) != level and floor_share(camera_forward_m=0.02) != level
    assert line_pixels(hfov_scale=0.8) > line_pixels() > line_pixels(hfov_scale=1.2)  # a narrower view: the line looks wider


def test_wheel_bias_and_range_noise_act_on_the_robot():
    env = RoadEnv(track="oval")
    env.reset(seed=0)
    env.sim.set_conditions(0, Conditions(wheel_bias_m_s=np.array([0.02, -0.02])))
    _straight_start(env)
    start = env.sim.poses()[0, 2]
    for _ in range(8):
        env.step(0)
    assert env.sim.poses()[0, 2] < start - 0.05  # the left wheel runs faster: the robot veers right
    quiet = env.sim.range_sensors.read(env.sim.poses()[:1])[0]
    env.sim.set_conditions(0, Conditions(range_noise_m=0.02))
    noisy = env.sim._read_ranges(np.array([0]))[0]
    finite = np.isfinite(quiet) & np.isfinite(noisy)
    assert finite.sum() >= 4 and 0.003 < np.abs(noisy[finite] - quiet[finite]).mean() < 0.05


def _mean_levels(config: SimConfig, conditions: Conditions, steps: int = 12) -> list[float]:
    """Each frame's mean level while the robot stands on the oval's straight in ``conditions``."""
    env = RoadEnv(config, track="oval")
    env.sim.fixed_conditions = conditions
    env.reset(seed=0)
    _straight_start(env)
    return [float(env.sim.images().mean()) for _ in range(steps)]


def test_auto_exposure_makes_up_for_the_light_and_meters_what_the_camera_sees():
    auto = from_dict(SimConfig, {"exposure": {"speed": 0.5}})
    locked = _mean_levels(SimConfig(), Conditions(brightness=2.0))
    assert locked[-1] > 180  # twice the light on a locked exposure: the floor as white as the line
    for light in (0.4, 1.0, 2.0):
        assert abs(_mean_levels(auto, Conditions(brightness=light))[-1] - 100.0) < 3  # the target, whatever the light
    darker_target = from_dict(SimConfig, {"exposure": {"speed": 0.5, "target_gray": 60.0}})
    levels = _mean_levels(darker_target, Conditions())
    assert levels[0] > levels[3] > levels[-1] and abs(levels[-1] - 60.0) < 3  # frame by frame, not at once
    facing_wall = RoadEnv(auto, track="oval")
    facing_wall.reset(seed=0)
    _straight_start(facing_wall)
    x, y, heading = facing_wall.sim.poses()[0]
    facing_wall.sim.physics.place(0, x, y, heading + math.pi / 2)  # across the road, at the wall of dark walls
    facing_wall.sim._poses[0, 2] = heading + math.pi / 2
    for _ in range(10):
        facing_wall.sim.images()
    assert facing_wall.sim._exposure_gain[0] > 1.2  # a frame of dark wall is exposed longer


def test_auto_exposure_stops_at_its_limits_and_is_refused_out_of_range():
    limited = from_dict(SimConfig, {"exposure": {"speed": 0.5, "max_gain": 2.0}})
    dim = _mean_levels(limited, Conditions(brightness=0.1))
    assert dim[-1] < 40  # a tenth of the light and at most twice the exposure: still dark
    with pytest.raises(ConfigError, match=r"exposure.speed: must be in \[0, 1\]"):
        from_dict(SimConfig, {"exposure": {"speed": 1.5}})
    with pytest.raises(ConfigError, match=r"exposure.min_gain: the gain limits must hold the nominal exposure"):
        from_dict(SimConfig, {"exposure": {"min_gain": 2.0}})


def test_a_randomised_exposure_speed_gives_some_episodes_auto_exposure():
    config = from_dict(SimConfig, {"randomization": {"exposure_speed": [0.0, 0.6]}})
    env = VectorRoadEnv(4, config)
    env.reset(seed=0)
    speeds = env.sim._exposure_speed.copy()
    assert len(set(speeds.tolist())) == 4 and (speeds <= 0.6).all()
    for batch in np.random.default_rng(0).integers(0, 4, (30, 4)):
        env.step(batch)
    state = env.get_state()
    ahead = [env.step(batch)[0]["camera"] for batch in np.random.default_rng(1).integers(0, 4, (30, 4))]
    other = VectorRoadEnv(4, config)
    other.reset(seed=7)
    other.set_state(state)
    again = [other.step(batch)[0]["camera"] for batch in np.random.default_rng(1).integers(0, 4, (30, 4))]
    assert all(np.array_equal(a, b) for a, b in zip(ahead, again))  # the exposure's state is part of the env's
