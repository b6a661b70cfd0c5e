"""The gymnasium faces of the simulator: API, seeding, rewards, restarts, batching."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from robot_bridge.tomlconfig import ConfigError, from_dict, load_toml
from sim import RoadEnv, SimConfig, VectorRoadEnv
from sim.config import NoiseConfig


def test_registered_env_passes_gymnasiums_checker():
    env = gym.make("dqnbot/Figure8-v0", render_mode="rgb_array")
    with pytest.warns(UserWarning, match="infinity"):  # ranges are +inf past 70 cm, as on the wire
        check_env(env.unwrapped, skip_render_check=False)
    assert env.observation_space["camera"].shape == (30, 50, 3)
    assert env.observation_space["range"].shape == (8,)
    assert env.action_space == gym.spaces.Discrete(4)


def test_oval_is_registered_too():
    env = gym.make("dqnbot/Oval-v0")
    assert env.unwrapped.config.track.name == "oval"


def test_render_shows_the_map_with_the_robot():
    env = RoadEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    env.step(0)
    second = env.render()
    assert first.shape == (600, 600, 3) and first.dtype == np.uint8
    assert not np.array_equal(first, second)


def _rollout(env, seed, steps, actions_seed=1):
    rng = np.random.default_rng(actions_seed)
    observation, _ = env.reset(seed=seed)
    frames, rewards = [observation["camera"]], []
    for _ in range(steps):
        observation, reward, terminated, truncated, _ = env.step(int(rng.integers(4)))
        frames.append(observation["camera"])
        rewards.append(reward)
        if terminated or truncated:
            observation, _ = env.reset()
            frames.append(observation["camera"])
    return np.array(frames), np.array(rewards)


def test_same_seed_same_run_and_another_seed_differs():
    a = _rollout(RoadEnv(), 3, 200)
    b = _rollout(RoadEnv(), 3, 200)
    c = _rollout(RoadEnv(), 4, 200)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0][:1], c[0][:1])


def test_noise_is_off_by_default_and_seeded_when_on():
    noisy = SimConfig(noise=NoiseConfig(wheel_speed_std=0.05, range_std_m=0.005, pixel_std=4.0))
    a, b = _rollout(RoadEnv(noisy), 3, 100), _rollout(RoadEnv(noisy), 3, 100)
    clean = _rollout(RoadEnv(), 3, 100)
    assert np.array_equal(a[0], b[0])
    assert not np.array_equal(a[0][:1], clean[0][:1])


def test_collision_is_terminal_and_the_restart_is_far_from_walls():
    env = RoadEnv()
    observation, info = env.reset(seed=0)
    assert (observation["range"] >= env.config.reward.far_distance_m).all()
    for _ in range(500):  # straight ahead meets a wall at the first curve
        observation, reward, terminated, truncated, info = env.step(0)
        if terminated:
            break
    assert terminated and info["collision"] and reward == env.config.reward.collision
    for seed in range(20):
        observation, _ = env.reset(seed=seed)
        x, y, _ = env.sim.poses()[0]
        assert env.sim.track.clearance(x, y) >= env.config.restart.min_clearance_m
        assert (observation["range"] >= env.config.reward.far_distance_m).all()


def test_reward_far_backward_and_progress():
    env = RoadEnv()
    env.reset(seed=0)
    _, reward, _, _, info = env.step(0)
    assert info["far"] and reward == 10.0 and info["progress_delta"] > 0.04
    _, reward, _, _, info = env.step(3)
    assert info["far"] and reward == 9.0 and info["progress_delta"] < 0  # the wheels reverse at the acceleration limit
    _, reward, _, _, info = env.step(3)
    assert info["far"] and reward == 9.0 and info["progress_delta"] < -0.04
    paid = RoadEnv(dataclasses.replace(SimConfig(), reward=dataclasses.replace(SimConfig().reward, progress_per_m=100.0)))
    paid.reset(seed=0)
    _, reward, _, _, info = paid.step(0)
    assert reward == pytest.approx(10.0 + 100.0 * info["progress_delta"])
    charged = RoadEnv(dataclasses.replace(SimConfig(), reward=dataclasses.replace(SimConfig().reward, otherwise=-10.0)))
    charged.reset(seed=0)
    track = charged.sim.track
    i = charged.sim.track_index[0]
    heading = track.tangent_angle[i]
    x, y = track.centerline[i] + 0.2 * np.array([-np.sin(heading), np.cos(heading)])  # 20 cm left of the centre line
    charged.place(x, y, np.degrees(heading))
    _, reward, _, _, info = charged.step(0)
    assert not info["far"] and not info["collision"] and reward == -10.0  # near a wall: the robust preset's charge


def test_truncation_at_the_episode_limit():
    env = RoadEnv(SimConfig(max_episode_steps=5))
    env.reset(seed=0)
    flags = [env.step(0)[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def test_following_the_centre_line_counts_one_lap_through_the_crossing():
    env = RoadEnv()
    env.reset(seed=0)
    simulation, track = env.sim, env.sim.track
    start = simulation.track_index[0]
    for k in range(1, len(track.centerline) + 1, 3):
        i = (start + k) % len(track.centerline)
        simulation.advance_progress(np.array([[*track.centerline[i], track.tangent_angle[i]]]))
    i = start
    simulation.advance_progress(np.array([[*track.centerline[i], track.tangent_angle[i]]]))
    assert simulation.progress[0] / track.length == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("world", ["plain", "randomised", "random roads"])
def test_batched_env_equals_single_envs_with_the_same_seeds(world):
    from sim.randomization import ROBUST_RANGES

    n, steps = 4, 300
    seeds = [10, 11, 12, 13]
    config = {
        "plain": SimConfig(),
        "randomised": from_dict(SimConfig, {"randomization": ROBUST_RANGES}),
        "random roads": from_dict(SimConfig, {"track": {"random_fraction": 0.5, "random_roads": 4}, "randomization": ROBUST_RANGES}),
    }[world]
    vector = VectorRoadEnv(n, config)
    singles = [RoadEnv(config) for _ in range(n)]
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, (steps, n))
    observations, _ = vector.reset(seed=seeds)
    single_obs = [env.reset(seed=s)[0] for env, s in zip(singles, seeds)]
    endings = 0
    for step in range(steps):
        for i in range(n):
            assert np.array_equal(observations["camera"][i], single_obs[i]["camera"])
            assert np.array_equal(observations["range"][i], single_obs[i]["range"])
        observations, rewards, terminated, truncated, infos = vector.step(actions[step])
        for i, env in enumerate(singles):
            obs, reward, term, trunc, info = env.step(int(actions[step, i]))
            assert reward == rewards[i] and term == terminated[i] and trunc == truncated[i]
            if term or trunc:
                endings += 1
                assert np.array_equal(infos["final_obs"][i]["camera"], obs["camera"])
                obs, _ = env.reset()
            single_obs[i] = obs
    assert endings > 5


def test_an_action_outside_the_four_is_refused_and_numpy_integers_are_taken():
    env = RoadEnv()
    env.reset(seed=0)
    for bad in (4, -1, 1.5, "2", None):
        with pytest.raises(ValueError, match="action must be 0, 1, 2 or 3"):
            env.step(bad)
    env.step(np.int64(2))  # gymnasium's own test takes numpy integers
    env.step(3)


def test_vector_env_spaces_and_bad_actions():
    vector = VectorRoadEnv(3)
    observations, _ = vector.reset(seed=0)
    assert vector.observation_space.contains(observations)
    with pytest.raises(ValueError, match="actions"):
        vector.step([0, 1, 7])


@pytest.mark.parametrize(
    "data, field",
    [
        ({"track": {"name": "spiral"}}, "track.name"),
        ({"track": {"road_width_m": -0.6}}, "track.road_width_m"),
        ({"cameras": [{"hfov_deg": 200}]}, "cameras[0].hfov_deg"),
        ({"robot": {"body_radius_m": "big"}}, "robot.body_radius_m"),
        ({"ranges": {"count": 8, "beams": 3}}, "ranges.beams"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
    ],
)
def test_bad_config_names_the_field(data, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        from_dict(SimConfig, data)


def test_config_from_toml(tmp_path):
    path = tmp_path / "sim.toml"
    path.write_text('[sim]\nmax_episode_steps = 99\n[sim.track]\nname = "oval"\n[[sim.cameras]]\nname = "front"\npitch_deg = 25.0\n')
    config = load_toml(SimConfig, path, "sim")
    assert config.track.name == "oval" and config.max_episode_steps == 99 and config.cameras[0].pitch_deg == 25.0
    with pytest.raises(ConfigError, match="no such config file"):
        load_toml(SimConfig, tmp_path / "missing.toml", "sim")
    (tmp_path / "bad.toml").write_text("[sim\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(SimConfig, tmp_path / "bad.toml", "sim")


def test_sim_view_writes_a_png(tmp_path):
    from agent.cli import main

    out = tmp_path / "view.png"
    assert main(["sim-view", "--steps", "5", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["sim-view", "--track", "spiral", "-o", str(out)]) == 2


def test_sim_view_compares_a_real_frame_with_the_simulated_one_from_the_same_pose(tmp_path, capsys):
    import cv2

    from agent.cli import main

    real = np.zeros((240, 320, 3), np.uint8)
    real[120:] = (90, 110, 130)  # BGR: a floor of another colour, at the capture resolution
    cv2.imwrite(str(tmp_path / "real.png"), real)
    out = tmp_path / "compare.png"
    assert main(["sim-view", "--compare", str(tmp_path / "real.png"), "--pose", "1.5,1.5,45", "-o", str(out)]) == 0
    assert "shrunk to 50x30 beside the simulated view" in capsys.readouterr().out
    picture = cv2.imread(str(out))
    assert picture.shape[1] > 600 + 2 * 50 * 8
    assert (np.abs(picture.astype(int) - (90, 110, 130)).sum(axis=2) < 3).any()  # the real frame is in it
    assert main(["sim-view", "--compare", str(tmp_path / "real.png"), "--pose", "0.1,0.1,0", "-o", str(out)]) == 2
    assert "does not fit on the road" in capsys.readouterr().err
    assert main(["sim-view", "--compare", str(tmp_path / "missing.png"), "--pose", "1.5,1.5,45", "-o", str(out)]) == 2
    assert "missing.png: no such image file" in capsys.readouterr().err
    (tmp_path / "notes.png").write_text("not an image")
    assert main(["sim-view", "--compare", str(tmp_path / "notes.png"), "--pose", "1.5,1.5,45", "-o", str(out)]) == 2
    assert "notes.png: not a readable image" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim-view", "--pose", "1.5,east", "-o", str(out)])
    assert "expected X,Y,HEADING" in capsys.readouterr().err


def test_an_evaluation_may_end_with_its_first_episode_and_leave_the_env_as_it_ended():
    from agent.evaluation import evaluate
    from sim.scripted import RandomPolicy

    env = RoadEnv()
    full = evaluate(env, RandomPolicy(0), 400, seed=0)
    first = evaluate(env, RandomPolicy(0), 400, seed=0, episodes=1)
    assert full.collisions >= 2 and first.collisions == 1 and first.steps < full.steps == 400
    assert env.sim.episode_steps[0] == first.steps  # not reset after the episode ended
