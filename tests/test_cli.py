"""A user's mistake on the command line is one error line and a non-zero exit, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.cli import main
from conftest import ROOT


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval", "--policy", "scripted", "--steps", "0"], "argument --steps: must be at least 1, got 0"),
        (["eval", "--policy", "scripted", "--epsilon", "2"], "argument --epsilon: must be in [0, 1], got 2.0"),
        (["train", "--seed", "-1"], "argument --seed: must be at least 0, got -1"),
        (["train", "--steps", "1x"], "argument --steps: expected a whole number, got '1x'"),
        (["score", "--steps", "-2"], "argument --steps: must be at least 1, got -2"),
        (["sim", "--speedup", "0"], "argument --speedup: must be positive, got 0.0"),
        (["replay", "x.mcap", "--speed", "nan"], "argument --speed: expected a finite number, got 'nan'"),
        (["record", "-o", "x.mcap", "--duration", "-1"], "argument --duration: must be positive, got -1.0"),
        (["run", "--model", "x.onnx", "--threads", "0"], "argument --threads: must be at least 1, got 0"),
        (["bench-runtime", "--model", "x.onnx", "--repeats", "0"], "argument --repeats: must be at least 1, got 0"),
        (["sim", "--status-every", "-1"], "argument --status-every: must be zero or positive, got -1.0"),
        (["train", "--device", "tpu"], "argument --device: expected auto, cpu, cuda or cuda:N, got 'tpu'"),
        (["eval", "--device", "cuda:x"], "argument --device: expected auto, cpu, cuda or cuda:N, got 'cuda:x'"),
        (["reproduce", "--cpus-per-run", "0"], "argument --cpus-per-run: must be positive, got 0.0"),
        (["sweep", "s.toml", "--engine", "spark"], "argument --engine: invalid choice: 'spark'"),
    ],
)
def test_bad_values_are_refused_by_name(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bridge", "--world", "w.toml"], "--world goes with --sitl"),
        (["bridge", "--sitl", "--fake-hardware"], "--fake-hardware and --sitl are two different robots"),
    ],
)
def test_bridge_flags_that_do_not_go_together_are_one_error_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_files_that_are_not_checkpoints_are_refused_in_one_line(tmp_path, capsys):
    text = tmp_path / "notes.pt"
    text.write_text("root:x:0:0:root:/root:/bin/bash\n")
    model = Path(__file__).parents[1] / "models" / "fast.onnx"
    cases = [
        (["eval", str(text)], "damaged or not a dqnbot checkpoint"),
        (["export", str(model), "-o", str(tmp_path / "again.onnx")], "is an exported model already"),
        (["train", "--out", str(text), "--steps", "10"], "is a file, not a run folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "again.onnx").exists()


def test_a_config_seed_below_zero_is_refused(tmp_path, capsys):
    config = tmp_path / "train.toml"
    config.write_text("seed = -3\n")
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    assert "seed: must be zero or positive, got -3" in capsys.readouterr().err


@pytest.mark.parametrize("content", [b"x", b"\x89MCAP0\r\n", b"# dqnbot\n" * 20], ids=["one byte", "magic only", "text"])
def test_replaying_a_file_that_is_not_mcap_is_one_error_line(tmp_path, content, capsys):
    recording = tmp_path / "bad.mcap"
    recording.write_bytes(content)
    assert main(["replay", str(recording)]) == 2
    err = capsys.readouterr().err
    assert "not a readable MCAP file" in err and "Traceback" not in err
    if not content.startswith(b"\x89MCAP0"):
        assert "was not closed" not in err  # not a recording at all, let alone an unfinished one


def test_an_output_that_cannot_be_written_is_one_error_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["record", "-o", str(blocker / "run.mcap"), "--duration", "0.1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dqnbot record: error:") and "Traceback" not in err


def test_progress_bars_do_not_flood_a_log_file():
    from agent.progress import progress_bar

    with progress_bar(total=10) as bar:  # pytest captures stderr: it is not a terminal here
        assert bar.mininterval == 30.0


def test_a_malformed_endpoint_is_one_error_line(tmp_path, capsys):
    assert main(["record", "-o", str(tmp_path / "x.mcap"), "--listen", "localhost:7447", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "--listen localhost:7447: an endpoint is PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447" in err
    assert "Traceback" not in err


def test_an_endpoint_in_use_is_one_error_line_without_zenohs_source_paths(endpoint, tmp_path, capsys):
    from robot_bridge.session import SessionOptions, open_session

    with open_session(SessionOptions(listen=(endpoint,))):
        assert main(["record", "-o", str(tmp_path / "x.mcap"), "--listen", endpoint, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"cannot open a zenoh session on {endpoint}" in err and "Address already in use" in err
    assert ".rs:" not in err and "Traceback" not in err


def test_a_bad_zenoh_config_file_is_one_error_line_without_zenohs_source_paths(tmp_path, capsys):
    config = tmp_path / "zenoh.json5"
    config.write_text('{ mode: 5 }')
    assert main(["record", "-o", str(tmp_path / "x.mcap"), "--zenoh-config", str(config), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"{config}: not a valid zenoh config" in err and "expected either 'router', 'peer' or 'client'" in err
    assert ".rs:" not in err and "Traceback" not in err


@pytest.mark.parametrize("flags, named", [(["--preset", "fast"], "--preset"), (["--seed", "0"], "--seed"), (["--robot", "robot.toml"], "--robot")])
def test_resume_refuses_flags_that_would_change_the_run(tmp_path, flags, named, capsys):
    assert main(["train", "--resume", "--out", str(tmp_path / "run"), *flags]) == 2
    err = capsys.readouterr().err
    assert f"drop {named} (only --steps and --minutes may change)" in err


def test_every_command_says_what_it_does_in_its_help(capsys):
    from agent.cli import build_parser

    commands = next(action for action in build_parser()._actions if action.dest == "command").choices
    assert len(commands) >= 13
    for name, parser in commands.items():
        with pytest.raises(SystemExit):
            parser.parse_args(["--help"])
        text = capsys.readouterr().out
        assert "%%" not in text, f"dqnbot {name} --help prints a doubled %"
        _usage, _, rest = text.partition("\n\n")
        description = rest.split("\n\n")[0]
        assert not description.startswith(("options:", "positional arguments:")), f"dqnbot {name} --help has no description"
        assert description.rstrip().endswith("."), f"dqnbot {name}: {description!r}"


def test_ray_flags_without_the_ray_engine_are_refused(tmp_path, capsys):
    assert main(["reproduce", "--budget", "smoke", "--address", "auto", "--out", str(tmp_path / "r")]) == 2
    assert "--address goes with --engine ray" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_output_into_a_closed_pipe_ends_quietly():
    import subprocess
    import sys

    command = [sys.executable, "-m", "agent.cli", "eval", "--policy", "scripted", "--steps", "20"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=Path(__file__).parents[1])
    process.stdout.close()  # as `| head` does once it has its lines
    errors = process.stderr.read().decode()
    assert process.wait(timeout=120) == 1
    assert errors == "", errors


@pytest.mark.parametrize(
    "command",
    [["sim-view", "-o", "x.png"], ["eval", "--policy", "scripted", "--steps", "5"], ["robustness", f"{ROOT}/models/fast.onnx"], ["train", "--steps", "10"]],
)
def test_a_world_file_with_a_table_no_command_reads_is_refused_by_name(command, tmp_path, capsys):
    world = tmp_path / "world.toml"
    world.write_text("[simm.appearance]\nfloor_rgb = [120, 100, 80]\n")
    assert main([*command, "--config", str(world)]) == 2
    err = capsys.readouterr().err
    assert "simm" in err and "Traceback" not in err


def test_robot_toml_given_as_a_world_is_refused_with_where_it_goes(capsys):
    assert main(["eval", "--policy", "scripted", "--steps", "5", "--config", f"{ROOT}/docs/examples/robot.toml"]) == 2
    err = capsys.readouterr().err
    assert "a robot's file" in err and "give it to --robot" in err


def test_train_takes_the_robots_limits_from_robot_toml(tmp_path):
    from agent.cli import _train_config, build_parser

    robot = tmp_path / "robot.toml"
    robot.write_text("[drive]\nmax_acceleration_m_s2 = 2.0\nwheel_base_m = 0.15\n")
    config = _train_config(build_parser().parse_args(["train", "--preset", "fast", "--robot", str(robot)]))
    assert config.sim.drive.max_acceleration_m_s2 == 2.0 and config.sim.robot.wheel_base_m == 0.15


def test_train_minutes_zero_means_no_limit_as_in_a_config():
    from agent.cli import _train_config, build_parser

    assert _train_config(build_parser().parse_args(["train", "--minutes", "0"])).max_minutes == 0


def _evaluation(k, progress_m, far=0.95):
    return {"evaluation": k, "env_steps": 5000 * k, "wall_s": 30.0 * k, "progress_m": progress_m, "far_fraction": far, "collisions_per_1000": 0.0}


def test_train_says_whether_the_run_has_learnt_to_drive(tmp_path):
    from agent.callbacks import UntilDriving
    from agent.cli import learnt_text
    from agent.train import TrainResult

    learning = TrainResult(tmp_path, 10000, 2000, 60.0, [_evaluation(1, 12.0), _evaluation(2, 31.0)], None, 160.0, 30.0)
    assert "it has NOT learnt to drive yet" in learnt_text(learning) and f"--resume --out {tmp_path}" in learnt_text(learning)
    learnt = TrainResult(tmp_path, 15000, 3000, 90.0, [*learning.evaluations, _evaluation(3, 64.0)], None, 160.0, 30.0)
    assert learnt_text(learnt).startswith("it drives: evaluation 3 met the driving bar (64 m, 95 % far) after 15000 env steps")
    until = UntilDriving()
    for row in learning.evaluations:
        until.on_evaluation(None, row)
    assert until.on_step(None)
    until.on_evaluation(None, learnt.evaluations[-1])
    assert not until.on_step(None)  # the run ends at its first evaluation at the bar


def test_the_demo_ends_saying_whether_the_policy_drives(tmp_path):
    import csv

    from agent.demo import verdict

    assert "has NOT learnt to drive yet" in verdict(tmp_path)  # no evaluation at all
    with open(tmp_path / "evals.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(_evaluation(1, 0.0)))
        writer.writeheader()
        writer.writerow(_evaluation(1, 70.0))
    assert verdict(tmp_path).startswith("the policy has learnt to drive")
