"""What every command and every doc keeps to: versions, exit codes, waits that end, install lines that work."""

import re
import subprocess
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
