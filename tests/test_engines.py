"""Many runs on either engine: sweeps on this machine, and on a real local Ray cluster whose
driver is killed and whose worker node is lost part way."""

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from agent.sweep import Sweep, nested, point_name
from conftest import wait_until
from robot_bridge.tomlconfig import ConfigError

TINY_BASE = """
[base]
total_steps = {steps}
num_envs = 2
checkpoint_replay = true
[base.dqn]
buffer_size = 2000
learning_starts = 64
updates_per_step = 0.5
target_update_interval = 25
[base.evaluation]
interval = 40
steps = 60
"""


def _sweep_file(tmp_path, steps=480, seeds="[0]", search='[grid]\n"dqn.best_target.ratio" = [0.3, 0.6]\n') -> Path:
    file = tmp_path / "sweep.toml"
    file.write_text(f'preset = "fast"\nseeds = {seeds}\n' + TINY_BASE.format(steps=steps) + search)
    return file


def _rows(folder: Path) -> list[dict]:
    with open(folder / "evals.csv") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


RAY_STEPS = 800  # long enough that a trial is still running when the test kills something


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The two-point sweep, straight through on the local engine with one torch thread a run
    (as a one-CPU trial has): the rows every interrupted Ray trial must end up with."""
    from agent.cli import main

    root = tmp_path_factory.mktemp("local")
    sweep_file = _sweep_file(root, steps=RAY_STEPS)
    out = root / "out"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--jobs", str(len(os.sched_getaffinity(0))), "--quiet"]) == 0
    return out


def _uninterrupted_rows(local_sweep: Path, run) -> list[dict]:
    return _rows(local_sweep / run.folder.parent.name / run.folder.name)


def test_a_sweep_file_describes_its_points_and_refuses_what_it_cannot_run(tmp_path):
    grid = Sweep.load(_sweep_file(tmp_path, seeds="[0, 1]", search='[grid]\n"dqn.learning_rate" = [1e-4, 5e-4]\n"dqn.n_step" = [1, 3]\n'))
    assert len(grid.points()) == 4 and len(grid.runs(tmp_path / "out")) == 8
    assert nested({"dqn.best_target.ratio": 0.6}) == {"dqn": {"best_target": {"ratio": 0.6}}}
    assert point_name({"dqn.learning_rate": 1e-4, "dqn.n_step": 3}) == "dqn.learning_rate=0.0001,dqn.n_step=3"
    draws = '[random]\nsamples = 5\n"dqn.learning_rate" = { loguniform = [1e-4, 1e-3] }\n"sim.randomization.brightness" = { choice = [[0.7, 1.3], [0.5, 3.0]] }\n'
    random = Sweep.load(_sweep_file(tmp_path, search=draws))
    points = random.points()
    assert len(points) == 5 and points == Sweep.load(_sweep_file(tmp_path, search=draws)).points()  # seeded
    assert all(1e-4 <= p["dqn.learning_rate"] <= 1e-3 and p["sim.randomization.brightness"] in ([0.7, 1.3], [0.5, 3.0]) for p in points)
    for search, message in [
        ('[grid]\n"dqn.gama" = [0.9]\n', "dqn.gama: unknown key"),
        ('[grid]\n"dqn.gamma" = [1.5]\n', "dqn.gamma"),
        ('[grid]\n"dqn.gamma" = 0.9\n', "must be a list"),
        ('[random]\nsamples = 2\n"dqn.gamma" = { normal = [0, 1] }\n', "must be one of"),
        ('[random]\nsamples = 2\n"dqn.learning_rate" = { loguniform = [0, 1] }\n', "positive bounds"),
        ("", "either [grid] or [random]"),
    ]:
        with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
            Sweep.load(_sweep_file(tmp_path, search=search))


@pytest.mark.slow
def test_a_sweep_on_this_machine_lays_out_its_points_and_plot_compares_them(local_sweep, tmp_path):
    from agent.cli import main
    from agent.plots import load_runs

    out = local_sweep
    assert {p.name for p in out.iterdir() if p.is_dir()} == {"dqn.best_target.ratio=0.3", "dqn.best_target.ratio=0.6"}
    configs = {p.name: json.loads((p / "seed0" / "config.json").read_text()) for p in out.iterdir() if p.is_dir()}
    assert {name: c["dqn"]["best_target"]["ratio"] for name, c in configs.items()} == {"dqn.best_target.ratio=0.3": 0.3, "dqn.best_target.ratio=0.6": 0.6}
    assert set(load_runs(out)) == set(configs)  # grouped by point, not by method
    assert main(["plot", str(out), "-o", str(tmp_path / "sweep.png"), "--metric", "progress_m"]) == 0
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    other = _sweep_file(tmp_path, search='[grid]\n"dqn.n_step" = [1, 2]\n')
    assert main(["sweep", str(other), "--out", str(out), "--quiet"]) == 2  # another sweep's folder is refused


def _kill_ray_leftovers(marker: str) -> None:
    """Ray processes left behind by a killed driver (its agents outlive it), found by their temp dir."""
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                if marker in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"):
                    os.kill(int(pid), signal.SIGKILL)
            except (OSError, ProcessLookupError):
                pass


def _trials_with_a_checkpoint(storage: Path) -> int:
    """Trials whose checkpoint the experiment's saved state names: what a restore resumes from."""
    states = sorted(storage.glob("dqnbot-*/experiment_state-*.json"), key=lambda p: p.stat().st_mtime)
    try:
        trials = json.loads(states[-1].read_text())["trial_data"] if states else []
    except (json.JSONDecodeError, OSError):  # caught while it is being written
        return 0
    return sum('"checkpoint_dir_name": "checkpoint_' in run_metadata for _, run_metadata in trials)


def _trial_results(storage: Path) -> dict[str, list[dict]]:
    """Each trial's reported results, as Tune keeps them in storage."""
    return {p.parent.name: [json.loads(line) for line in p.read_text().splitlines() if line.strip()] for p in storage.glob("dqnbot-*/*/result.json")}


@pytest.mark.slow
def test_ray_driver_killed_after_the_first_checkpoint_then_the_same_command_resumes_every_trial(local_sweep, tmp_path):
    pytest.importorskip("ray.tune")
    sweep_file = _sweep_file(tmp_path, steps=RAY_STEPS)
    out = tmp_path / "out"
    short_tmp = Path(tempfile.mkdtemp(prefix="dq", dir="/tmp"))  # Ray's socket paths must stay short
    env = {**os.environ, "TMPDIR": str(short_tmp), "TUNE_GLOBAL_CHECKPOINT_S": "1"}  # the experiment's state saved every second
    command = [sys.executable, "-m", "agent.cli", "sweep", str(sweep_file), "--out", str(out), "--engine", "ray", "--quiet"]
    try:
        driver = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        storage = out / ".ray"
        reached = wait_until(lambda: _trials_with_a_checkpoint(storage) == 2 or driver.poll() is not None, timeout=240, every=0.2)
        assert reached and driver.poll() is None, driver.stderr.read() if driver.poll() is not None else "no checkpoints in time"
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        _kill_ray_leftovers(str(short_tmp))
        assert not list(out.glob("*/seed0/evals.csv"))  # nothing laid out yet
        again = subprocess.run(command, env=env, capture_output=True, text=True, timeout=400)
        assert again.returncode == 0, again.stderr[-3000:]
    finally:
        _kill_ray_leftovers(str(short_tmp))
    results = _trial_results(storage)
    assert len(results) == 2 and all(rows[-1]["done"] and rows[-1]["resumed_from"] > 0 for rows in results.values())
    runs = Sweep.load(sweep_file).runs(out)
    for run in runs:
        rows = _rows(run.folder)
        assert [int(r["evaluation"]) for r in rows] == list(range(1, (RAY_STEPS - 64) // 2 // 40 + 1))  # none missing, none doubled
        assert rows == _uninterrupted_rows(local_sweep, run)  # the very rows of an uninterrupted run
        assert json.loads((run.folder / "progress.json").read_text())["done"]


@pytest.mark.slow
def test_ray_a_lost_worker_node_s_trial_resumes_from_its_checkpoint_on_another(local_sweep, tmp_path):
    pytest.importorskip("ray.tune")
    from ray.cluster_utils import Cluster

    from agent.ray_engine import OBJECT_STORE_BYTES, run_ray

    sweep_file = _sweep_file(tmp_path, steps=RAY_STEPS, search='[grid]\n"dqn.best_target.ratio" = [0.3]\n')
    out = tmp_path / "out"
    runs = Sweep.load(sweep_file).runs(out)
    short_tmp = Path(tempfile.mkdtemp(prefix="dq", dir="/tmp"))
    (short_tmp / "ray").mkdir()
    old_tmp = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = str(short_tmp)
    health_checks = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500, "health_check_failure_threshold": 2}  # a lost node noticed in about a second
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "object_store_memory": OBJECT_STORE_BYTES, "_system_config": health_checks})
    workers = [cluster.add_node(num_cpus=1, object_store_memory=OBJECT_STORE_BYTES) for _ in range(2)]
    errors: list[BaseException] = []

    def drive() -> None:
        try:
            run_ray(runs, out, show_progress=False, address=cluster.address)
        except BaseException as error:  # noqa: BLE001 - handed to the test's thread
            errors.append(error)

    thread = threading.Thread(target=drive)
    try:
        thread.start()
        storage = out / ".ray"
        assert wait_until(lambda: _trials_with_a_checkpoint(storage) == 1, timeout=240, every=0.2), "no checkpoint in time"
        node_id = _trial_results(storage).popitem()[1][0]["node_id"]
        lost = next(node for node in workers if node.node_id == node_id)
        cluster.remove_node(lost, allow_graceful=False)
        thread.join(timeout=400)
        assert not thread.is_alive() and not errors, errors
    finally:
        cluster.shutdown()
        if old_tmp is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = old_tmp
        _kill_ray_leftovers(str(short_tmp))
    (rows,) = _trial_results(storage).values()
    assert {r["node_id"] for r in rows} == {node_id, next(n.node_id for n in workers if n is not lost)}
    assert rows[-1]["done"] and rows[-1]["resumed_from"] > 0
    assert _rows(runs[0].folder) == _uninterrupted_rows(local_sweep, runs[0])
