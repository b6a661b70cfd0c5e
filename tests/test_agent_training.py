"""Training end to end on tiny budgets: logs, checkpoints, exact resume, recovery from SIGKILL."""

import csv
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from agent import checkpoint
from agent.config import preset
from agent.train import RunExists, evaluation_env, train
from robot_bridge.errors import UserError

TINY = {
    "total_steps": 480,
    "num_envs": 2,
    "checkpoint_replay": True,
    "dqn": {"buffer_size": 2000, "learning_starts": 64, "updates_per_step": 0.5, "target_update_interval": 25},
    "evaluation": {"interval": 40, "steps": 60},
}


def _rows(run_dir):
    with open(run_dir / "evals.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_smoke_training_writes_logs_and_checkpoints(tmp_path):
    result = train(preset("fast", TINY), tmp_path / "run", device="cpu", show_progress=False)
    run = tmp_path / "run"
    assert result.env_steps == 480 and result.updates == (480 - 64) // 2 + 1
    assert {"checkpoint.pt", "best.pt", "evals.csv", "config.json", "replay.npz"} <= {p.name for p in run.iterdir()}
    assert any((run / "tensorboard").iterdir())
    rows = _rows(run)
    assert len(rows) == len(result.evaluations) == result.updates // 40
    assert [int(r["updates"]) for r in rows] == [40 * (i + 1) for i in range(len(rows))]
    payload = checkpoint.load(run / "checkpoint.pt")
    assert payload["step"] == 480 and set(payload["dqn"]) >= {"online", "target", "best_target", "optimizer"}
    with pytest.raises(RunExists):
        train(preset("fast", TINY), run, device="cpu", show_progress=False)
    with pytest.raises(UserError, match="is a file, not a run folder"):
        train(preset("fast", TINY), run / "evals.csv", device="cpu", show_progress=False)


@pytest.mark.slow
def test_resumed_run_equals_an_uninterrupted_one(tmp_path, kill_at):
    config = preset("fast", TINY)
    straight = train(config, tmp_path / "a", device="cpu", show_progress=False)
    with pytest.raises(RuntimeError, match="killed at step 300"):
        train(config, tmp_path / "b", device="cpu", show_progress=False, callbacks=[kill_at(300)])
    resumed = train(None, tmp_path / "b", device="cpu", resume=True, show_progress=False)
    assert resumed.env_steps == straight.env_steps and resumed.updates == straight.updates
    a, b = checkpoint.load(tmp_path / "a" / "checkpoint.pt"), checkpoint.load(tmp_path / "b" / "checkpoint.pt")
    for key in a["network"]:
        assert torch.equal(a["network"][key], b["network"][key]), key
    assert [r["score"] for r in _rows(tmp_path / "a")] == [r["score"] for r in _rows(tmp_path / "b")]


@pytest.mark.slow
@pytest.mark.parametrize("metric", ["progress_m", "driving_far_fraction"])
def test_n_step_returns_and_a_rule_watching_another_metric_train_end_to_end(tmp_path, metric):
    overrides = {**TINY, "dqn": {**TINY["dqn"], "n_step": 3, "best_target": {"metric": metric}}, "evaluation": {**TINY["evaluation"], "episode_steps": 20}}
    result = train(preset("fast", overrides), tmp_path / "run", device="cpu", show_progress=False)
    rows = _rows(tmp_path / "run")
    values = [float(r[metric]) for r in rows]
    best_scores = [float(r["best_score"]) for r in rows]
    assert best_scores == pytest.approx([max(values[: i + 1]) for i in range(len(rows))], abs=1e-4)  # the rule's best is by that metric
    assert result.best_score == pytest.approx(max(values), abs=1e-4)
    best = checkpoint.load(tmp_path / "run" / "best.pt")
    assert best["step"] == int(rows[values.index(max(values))]["env_steps"])


def test_the_evaluation_env_cuts_episodes_and_draws_fewer_changes_when_asked():
    config = preset("robust", {"evaluation": {"chance": 0.25}})
    env = evaluation_env(config)
    assert config.sim.randomization.chance == 0.5  # the robust preset draws each parameter in half of its episodes
    assert env.config.max_episode_steps == 500 and env.config.randomization.chance == 0.125  # a quarter of those
    assert evaluation_env(preset("robust")).config.randomization == config.sim.randomization  # as training by default


@pytest.mark.slow
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_run_trained_on_cuda_resumes_there_and_its_networks_evaluate_on_the_cpu(tmp_path, kill_at):
    config = preset("fast", TINY)
    with pytest.raises(RuntimeError, match="killed"):
        train(config, tmp_path / "run", device="cuda", show_progress=False, callbacks=[kill_at(300)])
    resumed = train(None, tmp_path / "run", device="cuda", resume=True, show_progress=False)
    assert resumed.env_steps == 480 and resumed.updates == (480 - 64) // 2 + 1
    from agent.policy import TorchPolicy

    best = checkpoint.load(tmp_path / "run" / "best.pt")
    assert all(tensor.device.type == "cpu" for tensor in best["network"].values())
    policy = TorchPolicy.from_state(config, best["network"], device="cpu")
    assert policy({"camera": np.zeros(config.sim.image_shape, np.uint8)}) in range(4)


@pytest.mark.slow
def test_a_stop_request_saves_that_step_and_resuming_equals_an_uninterrupted_run(tmp_path):
    config = preset("fast", TINY)
    straight = train(config, tmp_path / "a", device="cpu", show_progress=False)
    checks = iter(range(10**6))
    stopped = train(config, tmp_path / "b", device="cpu", show_progress=False, should_stop=lambda: next(checks) == 150)
    assert stopped.env_steps == 300 == checkpoint.load(tmp_path / "b" / "checkpoint.pt")["step"]
    resumed = train(None, tmp_path / "b", device="cpu", resume=True, show_progress=False)
    assert resumed.env_steps == straight.env_steps and resumed.updates == straight.updates
    a, b = checkpoint.load(tmp_path / "a" / "checkpoint.pt"), checkpoint.load(tmp_path / "b" / "checkpoint.pt")
    for key in a["network"]:
        assert torch.equal(a["network"][key], b["network"][key]), key


@pytest.mark.slow
def test_ctrl_c_stops_training_with_a_checkpoint_of_that_step(tmp_path):
    run = tmp_path / "run"
    command = [sys.executable, "-m", "agent.cli", "train", "--preset", "fast", "--steps", "100000", "--out", str(run), "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    progress = run / "progress.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (progress.exists() and json.loads(progress.read_text() or "{}").get("step", 0) > 0):
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr  # interrupted, after a clean stop
    saved = checkpoint.load(run / "checkpoint.pt")["step"]
    assert 0 < saved < 100000
    assert f"checkpoint saved at step {saved}: dqnbot train --resume --out {run} continues it" in stderr
    final = json.loads(progress.read_text())
    assert (final["step"], final["done"]) == (saved, False)
    assert "Traceback" not in stderr


def test_damaged_and_foreign_checkpoints_are_refused(tmp_path):
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(checkpoint.CheckpointError, match="damaged"):
        checkpoint.load(tmp_path / "garbage.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(checkpoint.CheckpointError, match="not a dqnbot checkpoint"):
        checkpoint.load(tmp_path / "foreign.pt")
    checkpoint.save(tmp_path / "ok.pt", {"step": 1})
    truncated = (tmp_path / "ok.pt").read_bytes()[:100]
    (tmp_path / "cut.pt").write_bytes(truncated)
    with pytest.raises(checkpoint.CheckpointError, match="damaged"):
        checkpoint.load(tmp_path / "cut.pt")
    # Text and random bytes make torch's unpickler fail in other ways (IndexError, struct.error).
    (tmp_path / "text.pt").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (tmp_path / "noise.pt").write_bytes(np.random.default_rng(0).integers(0, 256, 1000, dtype=np.uint8).tobytes())
    for name in ("text.pt", "noise.pt"):
        with pytest.raises(checkpoint.CheckpointError, match="damaged"):
            checkpoint.load(tmp_path / name)
    with pytest.raises(checkpoint.CheckpointError, match="without 'network'"):
        checkpoint.load(tmp_path / "ok.pt", needs=("step", "network"))
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left


def _dqnbot(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "agent.cli", *args], capture_output=True, text=True, **kwargs)


@pytest.mark.slow
def test_sigkill_then_resume_loses_at_most_one_evaluation_interval(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        "total_steps = 100000\nnum_envs = 2\n[dqn]\nbuffer_size = 4000\nlearning_starts = 64\n"
        "updates_per_step = 0.5\n[evaluation]\ninterval = 30\nsteps = 40\n"
    )
    run = tmp_path / "run"
    command = [sys.executable, "-m", "agent.cli", "train", "--preset", "fast", "--config", str(config), "--out", str(run), "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not (run / "evals.csv").exists() or len(_rows(run)) < 3):
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    rows_before = _rows(run)
    assert len(rows_before) >= 3
    saved = checkpoint.load(run / "checkpoint.pt")["step"]
    assert saved >= int(rows_before[-1]["env_steps"]) - 2 * 30 * 2  # at most one interval behind the log
    result = _dqnbot("train", "--resume", "--out", str(run), "--steps", "1", "--quiet", timeout=120)
    assert result.returncode == 0, result.stderr
    rows_after = _rows(run)
    assert all(int(r["env_steps"]) <= saved for r in rows_after)
    assert rows_after == [r for r in rows_before if int(r["env_steps"]) <= saved]


@pytest.mark.slow
def test_cli_train_then_eval(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text("[dqn]\nbuffer_size = 2000\nlearning_starts = 64\n[evaluation]\ninterval = 50\nsteps = 50\n")
    run = tmp_path / "run"
    result = _dqnbot("train", "--preset", "paper", "--steps", "200", "--config", str(config), "--out", str(run), "--quiet", "--device", "cpu")
    assert result.returncode == 0, result.stderr
    assert "200 env steps" in result.stdout
    result = _dqnbot("eval", str(run), "--steps", "100", "--json")
    assert result.returncode == 0, result.stderr
    assert '"paper_score"' in result.stdout
    # Evaluated as training evaluated it (same seed, same arithmetic), best.pt scores what evals.csv logged.
    result = _dqnbot("eval", str(run), "--steps", "50", "--json")
    assert json.loads(result.stdout)["score"] == pytest.approx(max(float(r["score"]) for r in _rows(run)), abs=1e-6)
    bad = _dqnbot("train", "--preset", "paper", "--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "no such config file" in bad.stderr and "Traceback" not in bad.stderr
    typo = tmp_path / "typo.toml"
    typo.write_text("[dqn]\ngama = 0.9\n")
    bad = _dqnbot("train", "--config", str(typo), "--out", str(tmp_path / "y"))
    assert bad.returncode == 2 and "dqn.gama: unknown key" in bad.stderr


@pytest.mark.slow
def test_a_callback_sees_each_update_and_evaluation_and_may_end_the_run(tmp_path):
    from agent.callbacks import Callback

    class StopAfterTwoEvaluations(Callback):
        def __init__(self):
            self.rows, self.updates = [], 0

        def on_update(self, run, loss):
            self.updates += 1

        def on_evaluation(self, run, row):
            self.rows.append(row)

        def on_step(self, run):
            return len(self.rows) < 2

    watcher = StopAfterTwoEvaluations()
    result = train(preset("fast", TINY), tmp_path / "run", device="cpu", show_progress=False, callbacks=[watcher])
    assert len(watcher.rows) == 2 == len(result.evaluations) and watcher.updates == result.updates == 80
    assert [r["score"] for r in _rows(tmp_path / "run")] == [str(r["score"]) for r in watcher.rows]
    state = checkpoint.TrainingState.load(tmp_path / "run" / "checkpoint.pt")
    assert state.step == result.env_steps < 480  # ended as a budget ends: a checkpoint of that step
    assert not json.loads((tmp_path / "run" / "progress.json").read_text())["done"]
    resumed = train(None, tmp_path / "run", device="cpu", resume=True, show_progress=False)
    assert resumed.env_steps == 480


@pytest.mark.slow
def test_a_checkpoint_of_an_older_format_evaluates_but_is_not_resumed(tmp_path):
    from agent.policy import TorchPolicy

    train(preset("fast", TINY), tmp_path / "run", device="cpu", show_progress=False)
    payload = checkpoint.load(tmp_path / "run" / "checkpoint.pt")
    old = {"format": checkpoint.FORMAT, "version": 1, **{k: payload[k] for k in ("config", "step", "dqn", "network", "torch_rng")}, "state": {}}
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(checkpoint.CheckpointError, match="older dqnbot"):
        checkpoint.TrainingState.load(tmp_path / "old.pt")
    policy = TorchPolicy.load(tmp_path / "old.pt")
    assert policy.label == f"{tmp_path / 'old.pt'} (step 480)"
    assert policy({"camera": np.zeros(policy.config.sim.image_shape, np.uint8)}) in range(4)


def test_a_run_picks_one_thread_per_idle_core_and_keeps_the_number_for_its_resumption(tmp_path, monkeypatch):
    import os

    monkeypatch.delenv("DQNBOT_TORCH_THREADS")
    run = tmp_path / "run"
    train(preset("fast", {**TINY, "total_steps": 96, "evaluation": {"interval": 10**6}}), run, device="cpu", show_progress=False)
    chosen = json.loads((run / "config.json").read_text())["torch_threads"]
    assert 1 <= chosen <= len(os.sched_getaffinity(0)) and torch.get_num_threads() == chosen
    assert checkpoint.TrainingState.load(run / "checkpoint.pt").config["torch_threads"] == chosen
