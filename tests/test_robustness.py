"""``dqnbot robustness``: a suite of conditions, each scored by the same evaluation as ``dqnbot eval``."""

import json
import math

import numpy as np
import pytest

from agent import robustness
from agent.evaluation import EvalMetrics, Tally, drives
from test_runtime import MODEL


def _metrics(progress_m=100.0, far_fraction=0.95, collisions_per_1000=0.0) -> EvalMetrics:
    return EvalMetrics(3000, 0.0, 0.0, 0, collisions_per_1000, far_fraction, progress_m, 1.0, 0.0)


def test_the_bar_needs_progress_far_steps_and_few_collisions():
    assert drives(_metrics())
    assert not drives(_metrics(progress_m=49.0))
    assert not drives(_metrics(far_fraction=0.89))
    assert not drives(_metrics(collisions_per_1000=2.5))
    row = {key: str(value) for key, value in _metrics().as_dict().items()}  # a row of evals.csv
    assert drives(row) and not drives({**row, "far_fraction": "0.8"})


def _step(far: bool, progress_m: float, collision: bool = False) -> dict:
    return {"paper_reward": 0.0, "collision": collision, "far": far, "backward": False, "progress_delta": progress_m}


def test_far_steps_while_driving_count_only_the_episodes_that_drive_by_the_bar():
    tally = Tally()
    for step in range(500):  # drives 25 m, 80 % far
        tally.add(0.0, _step(far=step % 5 != 0, progress_m=0.05), None)
    tally.end_episode()
    for _ in range(500):  # rocks in place, always far: nothing
        tally.add(0.0, _step(far=True, progress_m=0.001), None)
    tally.end_episode()
    for step in range(100):  # drives well, then hits a wall: 10 collisions per 1,000 steps
        tally.add(0.0, _step(far=True, progress_m=0.05, collision=step == 99), None)
    tally.end_episode()
    assert tally.metrics().driving_far_fraction == pytest.approx(0.8 / 3)
    for _ in range(250):  # still driving when the evaluation ends: it counts as an episode
        tally.add(0.0, _step(far=True, progress_m=0.02), None)
    assert tally.metrics().driving_far_fraction == pytest.approx(1.8 / 4)
    assert tally.metrics().far_fraction == pytest.approx((400 + 500 + 100 + 250) / 1350)


def test_the_standard_suite_has_at_least_25_named_conditions_in_every_group_that_build():
    names = [c.name for c in robustness.SUITE]
    assert len(names) >= 25 and len(set(names)) == len(names)
    assert {c.group for c in robustness.SUITE} >= {"lighting", "lens", "world", "tracks", "camera", "actuation", "latency", "combined"}
    for condition in robustness.SUITE:
        condition.sim_config()
        condition.conditions()


def test_the_edges_suite_names_only_conditions_the_standard_one_does_not_and_they_build():
    standard = {(c.sim_config(), repr(c.conditions())) for c in robustness.SUITE[1:]}
    names = [c.name for c in robustness.EDGES]
    assert len(set(names)) == len(names) >= 25
    for condition in robustness.EDGES[1:]:
        assert (condition.sim_config(), repr(condition.conditions())) not in standard, condition.name


def test_the_edges_motion_conditions_move_the_robot_otherwise_than_its_actions_say():
    from sim import RoadEnv

    def moved(name: str, action: int, steps: int = 2) -> tuple[float, float]:
        condition = next(c for c in robustness.EDGES if c.name == name)
        env = RoadEnv(condition.sim_config())
        env.sim.fixed_conditions = condition.conditions()
        env.reset(seed=0)
        start = env.sim.poses()[0].copy()
        for _ in range(steps):
            env.step(action)
        end = env.sim.poses()[0]
        return float(np.hypot(*(end[:2] - start[:2]))), float(abs(math.remainder(end[2] - start[2], math.tau)))

    forward, turn = moved("plain figure-8", 0), moved("plain figure-8", 1)
    assert moved("forward steps of 4 cm", 0)[0] < 0.85 * forward[0] < 0.75 * moved("forward steps of 6 cm", 0)[0]
    assert moved("both wheels 15 % slow", 0)[0] < 0.9 * forward[0]
    assert moved("accelerating at 1 m/s2", 0)[0] < 0.9 * forward[0]
    assert moved("turns of 10 deg", 1)[1] < 0.85 * turn[1] < 0.75 * moved("turns of 16 deg", 1)[1]


def test_a_condition_holds_in_every_episode():
    from sim import RoadEnv

    condition = next(c for c in robustness.SUITE if c.name == "image 40 % brighter")
    env = RoadEnv(condition.sim_config())
    env.sim.fixed_conditions = condition.conditions()
    plain = RoadEnv()
    for seed in (0, 1):
        bright, _ = env.reset(seed=seed)
        reference, _ = plain.reset(seed=seed)
        assert bright["camera"].mean() > reference["camera"].mean() + 15


@pytest.mark.slow
def test_the_command_runs_a_tiny_suite_and_writes_json_and_a_chart(tmp_path, capsys):
    from agent.cli import main

    out, png = tmp_path / "suite.json", tmp_path / "suite.png"
    assert main(["robustness", str(MODEL), "--suite", "tiny", "--steps", "300", "--workers", "2", "--json", str(out), "--chart", str(png)]) == 0
    printed = capsys.readouterr().out
    assert "plain figure-8" in printed and "camera 3 cm lower" in printed and "drives in" in printed
    result = json.loads(out.read_text())
    assert [row["condition"] for row in result["rows"]] == [c.name for c in robustness.TINY]
    assert all(row["steps"] == 300 and np.isfinite(row["progress_m"]) for row in result["rows"])
    assert result["summary"][str(MODEL)]["conditions"] == 3
    assert result["bar"]["progress_m"] == 5.0  # 50 m in 3,000 steps: 5 m in 300
    plain = result["rows"][0]
    assert plain["progress_m"] >= 5.0 and plain["far_fraction"] >= 0.9 and plain["drives"]  # a short suite can pass
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # one worker gives the same numbers as two
    single = robustness.run_suite([str(MODEL)], robustness.TINY[:1], steps=300)
    assert single[0]["progress_m"] == result["rows"][0]["progress_m"]


def test_a_missing_model_is_one_line_not_a_traceback(tmp_path, capsys):
    from agent.cli import main

    assert main(["robustness", str(tmp_path / "nope.onnx")]) == 2
    assert "no such model file" in capsys.readouterr().err


def test_the_conditions_apply_on_top_of_a_robot_owners_world():
    from robot_bridge.tomlconfig import replace
    from sim.config import SimConfig

    world = replace(SimConfig(), {"appearance": {"floor_rgb": [180, 180, 180]}, "track": {"line_width_m": 0.02}}, "sim")
    by_name = {c.name: c for c in robustness.SUITE}
    assert by_name["plain figure-8"].sim_config(world) == world
    cream = by_name["cream line"].sim_config(world)
    assert cream.appearance.line_rgb == (235, 225, 180)  # the condition's change ...
    assert cream.appearance.floor_rgb == (180, 180, 180) and cream.track.line_width_m == 0.02  # ... on the owner's world
    assert by_name["brown floor"].sim_config(world).appearance.floor_rgb == (120, 100, 80)  # the condition wins where both set a value
    assert by_name["brown floor"].sim_config() == by_name["brown floor"].sim_config(SimConfig())  # no world: the paper's


def test_the_command_scores_the_suite_in_the_world_of_config(tmp_path, capsys):
    from agent.cli import main

    world = tmp_path / "robot-world.toml"
    world.write_text("[sim.appearance]\nfloor_rgb = [120, 100, 80]\n")
    out = tmp_path / "suite.json"
    assert main(["robustness", str(MODEL), "--suite", "tiny", "--steps", "300", "--config", str(world), "--json", str(out)]) == 0
    assert f"on top of the world of {world}" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["world"]["appearance"]["floor_rgb"] == [120, 100, 80]
    # the owner's plain world is the paper's with a brown floor: the same evaluation, to the bit
    brown_floor = next(c for c in robustness.SUITE if c.name == "brown floor")
    (reference,) = robustness.run_suite([str(MODEL)], (brown_floor,), steps=300)
    plain = result["rows"][0]
    assert plain["condition"] == "plain figure-8"
    assert {k: plain[k] for k in ("progress_m", "far_fraction", "paper_score")} == {k: reference[k] for k in ("progress_m", "far_fraction", "paper_score")}
    # and the brighter condition changed the brown-floored world, not the paper's
    (paper_brighter,) = robustness.run_suite([str(MODEL)], robustness.TINY[1:2], steps=300)
    assert result["rows"][1]["condition"] == paper_brighter["condition"]
    assert (result["rows"][1]["progress_m"], result["rows"][1]["far_fraction"]) != (paper_brighter["progress_m"], paper_brighter["far_fraction"])


def test_a_condition_that_does_not_fit_the_world_is_refused_before_anything_runs(tmp_path, capsys):
    from agent.cli import main

    world = tmp_path / "robot-world.toml"
    world.write_text("[sim.track]\nline_width_m = 0.55\n")  # fits its 60 cm road, not the suite's 55 cm one
    assert main(["robustness", str(MODEL), "--config", str(world)]) == 2
    err = capsys.readouterr().err
    assert "'road 55 cm wide' does not fit the world" in err and "sim.track.line_width_m" in err


def test_the_documented_robot_world_is_a_valid_world_for_every_condition():
    from pathlib import Path

    from robot_bridge.tomlconfig import load_toml
    from sim import RoadEnv
    from sim.config import SimConfig

    world = load_toml(SimConfig, Path(__file__).parent.parent / "docs/examples/robot-world.toml", "sim")
    assert world != SimConfig() and world.exposure.speed > 0
    for condition in robustness.SUITE + robustness.EDGES:
        condition.sim_config(world)
    observation, _ = RoadEnv(world).reset(seed=0)
    assert observation["camera"].shape == (30, 50, 3)


def test_the_draws_are_seeded_worlds_from_the_robust_ranges_everything_changed_at_once():
    from robot_bridge.tomlconfig import from_dict
    from sim import RoadEnv
    from sim.config import CAMERA_KEYS, RandomizationConfig
    from sim.randomization import ROBUST_RANGES

    draws = robustness.suite("draws")
    assert len(draws) == 30 and len({c.name for c in draws}) == 30
    assert [repr(c.conditions()) for c in robustness.random_worlds()] == [repr(c.conditions()) for c in draws]  # seeded
    assert repr(robustness.random_worlds(seed=1)[0].conditions()) != repr(draws[0].conditions())
    ranges = from_dict(RandomizationConfig, ROBUST_RANGES, "randomization")
    for condition in draws:
        drawn = condition.conditions()
        for name in ("brightness", "contrast", "gamma", "noise_std", "blur_px", "vignette", "texture", "frame_repeat"):
            low, high = getattr(ranges, name)
            assert low <= getattr(drawn, name) <= high and getattr(drawn, name) != 1.0, name
        assert set(drawn.camera_offsets) == set(CAMERA_KEYS) and drawn.camera_offsets["camera_pitch_deg"] != 0.0
        assert drawn.colour_shift.shape[1] == 3 and (drawn.wheel_gain != 1.0).all()
    assert {bool(c.sim) for c in draws} == {True, False}  # half on random roads
    roads = [c.sim["track"] for c in draws if c.sim]
    assert len({r["seed"] for r in roads}) == 15 and all(0.55 <= r["road_width_m"] <= 0.70 for r in roads)
    # a draw's world is what the env then shows: its brightness and mount on every episode
    bright = max(draws, key=lambda c: c.conditions().brightness)
    env = RoadEnv(bright.sim_config())
    env.sim.fixed_conditions = bright.conditions()
    frame, _ = env.reset(seed=0)
    plain, _ = RoadEnv(bright.sim_config()).reset(seed=0)
    assert frame["camera"].mean() > plain["camera"].mean() + 15
