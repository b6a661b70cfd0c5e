"""The paper's comparison end to end on the smoke budget, and the figures."""

import math
import struct

import pytest

from agent.plots import collapses, load_runs, summary
from agent.reproduce import progress_of, run_specs
from conftest import dqnbot_process


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_collapse_count_on_a_scripted_score_sequence():
    assert collapses([100, 200, 150, 59, 61, 300, 89, 95, -10]) == 3  # 59 < 60; 89 < 90; -10
    assert collapses([-100, -150, -171, -50, -100]) == 2  # -171 < -170; then -100 < -85 (best -50)
    assert collapses([]) == 0


def _run(*args):
    process = dqnbot_process(*args)
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output
    return output


def test_smoke_reproduction_plots_and_resume(tmp_path):
    out = tmp_path / "repro"
    _run("reproduce", "--budget", "smoke", "--jobs", "2", "--out", str(out), "--quiet")
    runs = run_specs(out)
    assert len(runs) == 10 and all(progress_of(r)["done"] for r in runs)
    mtimes = {r.folder: (r.folder / "checkpoint.pt").stat().st_mtime_ns for r in runs}
    _run("reproduce", "--budget", "smoke", "--jobs", "2", "--out", str(out), "--quiet")  # all finished: nothing reruns
    assert all((r.folder / "checkpoint.pt").stat().st_mtime_ns == mtimes[r.folder] for r in runs)
    other_budget = dqnbot_process("reproduce", "--budget", "short", "--out", str(out), "--quiet")  # not smoke's runs, extended
    output, _ = other_budget.communicate(timeout=120)
    assert other_budget.returncode == 2 and "holds runs of the smoke budget: --budget smoke continues them" in output, output
    assert all((r.folder / "checkpoint.pt").stat().st_mtime_ns == mtimes[r.folder] for r in runs)

    output = _run("plot", str(out), "-o", str(tmp_path / "figure6.png"))
    assert "original: 5 seeds" in output and "best-target: 5 seeds" in output
    assert _png_size(tmp_path / "figure6.png") == (1200, 420)
    _run("plot", "--trajectory", str(runs[-1].folder), "--steps", "200", "-o", str(tmp_path / "figure7.png"))
    assert _png_size(tmp_path / "figure7.png") == (640, 600)

    table = summary(load_runs(out), max_score=600.0)
    assert [row["method"] for row in table] == ["best-target", "original"] and all(row["seeds"] == 5 for row in table)
    assert all(math.isfinite(row["last5_progress_m"]) and 0 <= row["last5_backward"] <= 1 for row in table)
    assert "m along the road" in output


def test_a_partial_run_is_resumed(tmp_path):
    from agent.config import preset
    from agent.reproduce import BUDGETS
    from agent.train import train

    out = tmp_path / "repro"
    first = run_specs(out, seeds=(0,))[0]
    config = preset("paper", {**BUDGETS["smoke"], "dqn": {**BUDGETS["smoke"]["dqn"], "method": first.method}, "seed": 0})
    train(config, first.folder, device="cpu", show_progress=False, stop_after_steps=250)  # "killed" part way
    assert not progress_of(first)["done"]
    from agent.reproduce import reproduce

    reproduce("smoke", 1, out, seeds=(0,), show_progress=False)
    assert progress_of(first)["done"] and progress_of(first)["step"] == 400
    with pytest.raises(Exception, match="budget"):
        reproduce("huge", 1, out)


def test_stopping_the_comparison_stops_each_run_with_a_checkpoint(tmp_path, monkeypatch):
    from agent import checkpoint
    from agent.reproduce import BUDGETS, reproduce

    monkeypatch.setitem(BUDGETS, "smoke", {**BUDGETS["smoke"], "total_steps": 100_000})
    out = tmp_path / "repro"
    run = run_specs(out, seeds=(0,))[0]
    reproduce("smoke", 1, out, seeds=(0,), show_progress=False, should_stop=lambda: progress_of(run)["step"] > 0)
    saved = checkpoint.load(run.folder / "checkpoint.pt")["step"]
    progress = progress_of(run)
    assert 0 < saved < 100_000 and (progress["step"], progress["done"]) == (saved, False)
