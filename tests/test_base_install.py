"""``pip install .`` with no extras: the robot side works, and every other command names its extra."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT


@pytest.fixture(scope="module")
def base_install(tmp_path_factory):
    """A real install of the checkout, no extras, in a virtual environment of its own."""
    uv = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")
    if uv is None:
        pytest.skip("needs uv (make test installs it into .venv)")
    venv = tmp_path_factory.mktemp("base") / "venv"
    subprocess.run([uv, "venv", "--quiet", "--python", sys.executable, str(venv)], check=True)
    subprocess.run([uv, "pip", "install", "--quiet", "--python", str(venv / "bin" / "python"), ROOT], check=True, timeout=600)
    return venv / "bin" / "dqnbot"


def _run(dqnbot, *args):
    return subprocess.run([str(dqnbot), *args], capture_output=True, text=True, timeout=120)


@pytest.mark.timeout(900)
def test_a_base_install_has_no_torch_and_runs_the_robot_side(base_install):
    python = base_install.parent / "python"
    missing = subprocess.run([str(python), "-c", "import importlib.util as u; print([m for m in ('torch', 'pymunk', 'gymnasium', 'gpiozero') if u.find_spec(m)])"], capture_output=True, text=True)
    assert missing.stdout.strip() == "[]"
    for command in ("run", "score", "record", "replay", "bench-runtime", "calibrate-camera"):
        assert _run(base_install, command, "--help").returncode == 0, command
    # What scoring a robot from the wire needs, the reward and the track's length, without the sim extra:
    code = "import sim.reward; from sim.track import track_length; from sim.config import TrackConfig; print(round(track_length(TrackConfig()), 3))"
    scored = subprocess.run([str(python), "-c", code], capture_output=True, text=True)
    assert scored.returncode == 0 and float(scored.stdout) > 5.0, scored.stderr
    replay = _run(base_install, "replay", "missing.mcap")
    assert replay.returncode == 2 and "no such recording" in replay.stderr and "Traceback" not in replay.stderr


@pytest.mark.timeout(900)
@pytest.mark.parametrize(
    "args, extra",
    [(["train", "--steps", "10"], "train"), (["export", "runs/x", "-o", "x.onnx"], "train"), (["sim", "--max-steps", "1"], "sim"),
     (["eval", "--policy", "scripted"], "sim"), (["bridge", "--check"], "pi")],
)  # fmt: skip
def test_a_command_that_needs_an_extra_says_which_and_exits_2(base_install, args, extra, tmp_path):
    result = subprocess.run([str(base_install), *args], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert f'needs the {extra} extra: pip install "dqnbot[{extra}]"' in result.stderr
    assert "Traceback" not in result.stderr
