"""What every command and every doc keeps to: versions, exit codes, waits that end, install lines that work."""

import re
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, dqnbot_process, free_port

DOCS = [Path(ROOT, "README.md"), *Path(ROOT, "docs").glob("*.md"), Path(ROOT, "models", "README.md")]


def test_dqnbot_says_its_version(capsys):
    from importlib.metadata import version

    from agent.cli import main

    try:
        main(["--version"])
    except SystemExit as exit_info:
        assert exit_info.code == 0
    assert capsys.readouterr().out.strip() == f"dqnbot {version('dqnbot')}"


def test_run_gives_up_with_the_endpoint_when_no_camera_frame_comes():
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody there
    run = dqnbot_process("run", "--model", f"{ROOT}/models/robust.onnx", "--connect", endpoint, "--timeout", "1")
    output, _ = run.communicate(timeout=30)
    assert run.returncode == 2, output
    assert f"no camera frame in 1 s (on {endpoint}" in output and "Traceback" not in output


def test_install_lines_quote_their_extras_for_zsh():
    unquoted = [(doc.name, line) for doc in DOCS for line in doc.read_text().splitlines() if re.search(r"pip install [^\"'\s]*\[", line)]
    assert unquoted == []


def test_the_docs_name_a_real_install_source():
    assert [doc.name for doc in DOCS if "<this repository>" in doc.read_text()] == []


def test_make_demo_installs_the_train_extra_not_the_dev_one():
    recipe = subprocess.run(["make", "-n", "-B", "demo"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    installs = [line for line in recipe.splitlines() if "pip install" in line and "-e" in line]
    assert installs and all('".[train]"' in line for line in installs), recipe


def test_the_example_robot_toml_has_every_field_at_its_default():
    from robot_bridge.config import RobotConfig
    from robot_bridge.tomlconfig import from_dict, read_toml, to_dict

    example = read_toml(Path(ROOT, "docs", "examples", "robot.toml"))
    assert from_dict(RobotConfig, example) == RobotConfig()

    def keys(table, prefix=""):
        return {f"{prefix}{k}" for k, v in table.items() if not isinstance(v, dict)} | {
            key for k, v in table.items() if isinstance(v, dict) for key in keys(v, f"{prefix}{k}.")}

    assert keys(example) == keys(to_dict(RobotConfig()))  # bumper_pin, unset by default, is the one commented out


def test_the_docs_call_the_robots_file_robot_toml_and_the_worlds_world_toml():
    """robot.toml goes to the bridge's --config and to --robot; a world (a [sim] table) is world.toml."""
    wrong = []
    for doc in DOCS:
        for line in doc.read_text().splitlines():
            for config in re.findall(r"--config (\S+\.toml)", line):
                robots_file = Path(config).name == "robot.toml"
                commands = re.findall(r"dqnbot ([a-z-]+)", line)  # none where the line continues a command
                misplaced = any(c != "bridge" for c in commands) if robots_file else "bridge" in commands
                if misplaced or re.search(r"(my|your)-(robot|world)|fitted", config):
                    wrong.append((doc.name, line.strip()))
    assert wrong == []


def test_json_is_one_line_on_stdout_or_a_file_for_every_command_that_has_it(tmp_path, capsys):
    import json

    from agent.cli import main

    assert main(["eval", "--policy", "scripted", "--steps", "5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 5
    out = tmp_path / "eval.json"
    assert main(["eval", "--policy", "scripted", "--steps", "5", "--json", str(out)]) == 0
    assert "scripted policy: score" in capsys.readouterr().out and json.loads(out.read_text())["steps"] == 5
    assert main(["robustness", f"{ROOT}/models/fast.onnx", "--suite", "tiny", "--steps", "100", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["rows"]) == 3


def test_every_output_is_out_or_o():
    from agent.cli import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    for name, command in commands.items():
        for action in command._actions:
            if action.dest in ("out", "output"):
                assert action.dest == "out" and {"--out", "-o"} <= set(action.option_strings), (name, action.option_strings)


def _keys(table, prefix=""):
    """Dotted keys of a TOML table (an array of tables by its first entry)."""
    out = set()
    for key, value in table.items():
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            value = value[0]
        out |= _keys(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}"}
    return out


def test_docs_config_lists_every_key_the_dataclasses_have():
    import tomllib

    from agent.config import TrainConfig
    from robot_bridge.tomlconfig import to_dict

    text = Path(ROOT, "docs", "config.md").read_text()
    (block,) = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert _keys(tomllib.loads(block)) == _keys(to_dict(TrainConfig()))


def test_docs_hardware_lists_every_sitl_key():
    import tomllib

    from robot_bridge.tomlconfig import to_dict
    from sim.sitl import SitlConfig

    text = Path(ROOT, "docs", "hardware.md").read_text()
    block = next(b for b in re.findall(r"```toml\n(.*?)```", text, re.S) if b.startswith("[sitl]"))
    documented = _keys(tomllib.loads(block)["sitl"]) | set(re.findall(r"(\w+_mirrored)", block))  # unset by default: named in a comment
    assert documented == set(to_dict(SitlConfig()).keys()) | {"left_mirrored", "right_mirrored"}


def _summary(name: str) -> dict:
    import json

    data = json.loads(Path(ROOT, "docs", "results", "robust-preset-intel", name).read_text())
    return {Path(model).name: (s["drives"], s["conditions"]) for model, s in data["summary"].items()}


def test_the_suite_counts_the_readmes_quote_are_their_jsons():
    """README.md and models/README.md quote the shipped models' suite results: from the JSON they were measured in."""

    def none(count: int) -> str:
        return "none" if count == 0 else str(count)

    shipped, draws = _summary("shipped-vs-fast.json"), _summary("draws-robust-vs-fast.json")
    auto, robot_world = _summary("draws-auto-exposure-robust.json"), _summary("robot-world-robust-vs-fast.json")
    (r, n), (f, _) = shipped["robust.onnx"], shipped["fast.onnx"]
    (dr, dn), (df, _) = draws["robust.onnx"], draws["fast.onnx"]
    (ae, aen) = auto["robust.onnx"]
    (wr, wn), (wf, _) = robot_world["robust.onnx"], robot_world["fast.onnx"]
    quoted = {
        "README.md": [f"it drives in {r} of the suite's {n} conditions", f"`models/fast.onnx` (the simulator's one clean world) in {f};",
                      f"in {dr} of {dn} worlds drawn from its training ranges on a locked exposure (`fast.onnx` {none(df)}), {ae} of {aen} with auto exposure"],
        "models/README.md": [f"It drives in {r} of the robustness suite's {n} conditions (`fast.onnx`: {f})",
                             f"in {dr} of {dn} worlds drawn from its own training ranges (`--suite draws`; `fast.onnx`: {none(df)}), in {ae} of them",
                             f"drives in {r} of {n} conditions (`fast.onnx`: {f})", f"drives in {dr} of {dn} (`fast.onnx`: {none(df)})", f"): {ae} of {aen},",
                             f"drives in {wr} of the {wn} conditions (`fast.onnx`: {wf})"],
    }  # fmt: skip
    for doc, phrases in quoted.items():
        text = " ".join(Path(ROOT, *doc.split("/")).read_text().split())
        missing = [phrase for phrase in phrases if phrase not in text]
        assert missing == [], doc


def test_the_laptop_dry_run_of_docs_hardware_runs_from_a_fresh_checkout(tmp_path):
    text = Path(ROOT, "docs", "hardware.md").read_text()
    block = re.search(r"## Try it before you wire it.*?```sh\n(.*?)```", text, re.S).group(1)
    commands = [line.split("  #")[0].strip() for line in block.replace("\\\n", " ").splitlines()]
    bridges = [c for c in commands if c.startswith("dqnbot bridge")]
    assert len(bridges) == 2
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for command in bridges:
        args = command.replace("tcp/127.0.0.1:7447", endpoint).split()[1:]
        if "--listen" in args:
            args += ["--max-steps", "3"]
        result = subprocess.run([sys.executable, "-m", "agent.cli", *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, (command, result.stderr[-2000:])


def test_results_md_counts_the_evaluations_its_runs_made():
    rows = [len(path.read_text().splitlines()) - 1 for path in Path(ROOT, "docs", "results", "repro-fast").glob("*/seed*/evals.csv")]
    assert rows and len(set(rows)) == 1
    made, text = rows[0], " ".join(Path(ROOT, "docs", "results.md").read_text().split())
    assert f"| `medium` | 100,000 | {made} on the fast preset" in text and f"100,000 env steps a run, {made} evaluations of 5,000 steps" in text


def test_the_guides_seed_count_is_the_robust_presets_learning_curve():
    import json

    runs = [json.loads(line) for line in Path(ROOT, "docs", "results", "robust-preset-zen5", "learning_curve.jsonl").read_text().splitlines()]
    words = {3: "three", 4: "four", 5: "five", 2: "two", 1: "one"}
    phrase = f"{words[sum(r['robust'] for r in runs)]} of {words[len(runs)]} 30-minute seeds drive in 90 % of the suite"
    for doc in ("guide.md", "sim-to-real.md"):
        assert phrase in " ".join(Path(ROOT, "docs", doc).read_text().split()), doc
