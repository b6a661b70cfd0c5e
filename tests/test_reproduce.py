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


@pytest.mark.slow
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
    assert "along the road: final" in output and "best-target - original, 5 paired seeds: last-5 metres" in output


@pytest.mark.slow
def test_a_partial_run_is_resumed(tmp_path, kill_at):
    from agent.config import preset
    from agent.reproduce import BUDGETS
    from agent.train import train

    out = tmp_path / "repro"
    first = run_specs(out, seeds=(0,))[0]
    config = preset("paper", {**BUDGETS["smoke"], "dqn": {**BUDGETS["smoke"]["dqn"], "method": first.group}, "seed": 0})
    with pytest.raises(RuntimeError, match="killed"):
        train(config, first.folder, device="cpu", show_progress=False, callbacks=[kill_at(250)])
    assert not progress_of(first)["done"]
    from agent.reproduce import reproduce

    reproduce("smoke", 1, out, seeds=(0,), show_progress=False)
    assert progress_of(first)["done"] and progress_of(first)["step"] == 400
    with pytest.raises(Exception, match="budget"):
        reproduce("huge", 1, out)


@pytest.mark.slow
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


@pytest.mark.slow
def test_any_preset_and_the_progress_watching_method(tmp_path):
    import json

    from agent.reproduce import reproduce

    out = tmp_path / "fast"
    runs = reproduce("smoke", 2, out, seeds=(0,), show_progress=False, preset_name="fast", methods=("original", "best-target-progress"))
    configs = {run.group: json.loads((run.folder / "config.json").read_text()) for run in runs}
    assert {c["preset"] for c in configs.values()} == {"fast"} and configs["original"]["num_envs"] == 8
    assert configs["original"]["dqn"]["method"] == "original"
    watched = configs["best-target-progress"]["dqn"]
    assert watched["method"] == "best-target" and watched["best_target"]["metric"] == "progress_m"
    assert set(load_runs(out)) == {"original", "best-target-progress"}
    with pytest.raises(Exception, match="holds runs of the fast preset: --preset fast continues them"):
        reproduce("smoke", 1, out, seeds=(0,), show_progress=False)
    with pytest.raises(Exception, match="--methods must name some of"):
        reproduce("smoke", 1, tmp_path / "other", methods=("best-ever",))
    _run("reproduce", "--budget", "smoke", "--preset", "fast", "--methods", "original", "--seeds", "3", "--out", str(out), "--quiet")
    assert sorted(p.name for p in (out / "original").iterdir() if p.is_dir()) == ["seed0", "seed3"]  # the one seed asked for, beside the earlier one


def _rows(progress):
    return [{"paper_score": "100", "score": str(100 + p), "progress_m": str(p), "far_fraction": "0.95", "collisions_per_1000": "0",
             "backward_fraction": "0"} for p in progress]  # fmt: skip


def test_paired_difference_and_the_table_on_hand_made_runs():
    from agent.plots import paired_difference

    runs = {
        "original": {0: _rows([10, 60, 200, 5, 5, 5, 5]), 1: _rows([10, 60, 200, 210, 220, 230, 240])},
        "best-target-progress": {0: _rows([10, 60, 200, 5, 150, 180, 190]), 1: _rows([10, 60, 200, 210, 220, 230, 240]), 2: _rows([1])},
    }
    pair = paired_difference(runs, "best-target-progress", "original", metric="progress_m", ratio=0.3)
    assert pair["seeds"] == [0, 1]  # seed 2 has no partner
    progress = pair["last5_progress_m"]
    assert progress["per_seed"] == [pytest.approx((200 + 5 + 150 + 180 + 190) / 5 - (200 + 5 * 4) / 5), 0.0]
    assert progress["ci95"][0] <= progress["mean"] <= progress["ci95"][1] and progress["ci95"] == [0.0, progress["per_seed"][0]]
    assert pair["collapses"]["per_seed"] == [1.0 - 4.0, 0.0]  # the original seed 0 stays collapsed for 4 evaluations
    table = {row["method"]: row for row in summary(runs, max_score=50000.0, metric="progress_m")}
    assert table["original"]["collapses"] == 4 and table["original"]["first_at_bar"] == "2.0 (2/2 seeds)"
    assert table["original"]["best_progress_m"] == 240 / 2 + 200 / 2 and table["original"]["final_progress_m"] == (5 + 240) / 2
