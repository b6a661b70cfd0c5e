"""``dqnbot reproduce``: the paper's comparison, 5 seeds x {original, best-target}, on any preset.

Runs go to ``OUT/<method>/seed<N>`` as separate ``dqnbot train`` processes, at most ``jobs`` at
a time, each with an equal share of the CPU threads. Finished runs are skipped and partial
ones resumed, so the command can be stopped and started again at will.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from robot_bridge.errors import UserError

# The compared methods, each as overrides of the preset. The best-target rule watches the
# evaluation's score (the paper's rule) or, where a collapse to rocking in place keeps most of
# that score, the metres driven along the road.
METHODS: dict[str, dict] = {
    "original": {"dqn": {"method": "original"}},
    "best-target": {"dqn": {"method": "best-target"}},
    "best-target-progress": {"dqn": {"method": "best-target", "best_target": {"metric": "progress_m"}}},
}
DEFAULT_METHODS = ("original", "best-target")
SEEDS = (0, 1, 2, 3, 4)

# Overrides of the paper preset per budget. "full" is the paper's setting; "short" takes about
# 75 minutes on a 2-core CPU with --jobs 2; "smoke" checks the whole path in seconds. The long
# budgets checkpoint the replay buffer too, so a resumed run is the run it would have been.
BUDGETS: dict[str, dict] = {
    "full": {"total_steps": 510_000, "checkpoint_replay": True},
    "short": {"total_steps": 60_000, "checkpoint_replay": True},
    "medium": {"total_steps": 100_000, "checkpoint_replay": True},
    "smoke": {
        "total_steps": 400,
        "dqn": {"buffer_size": 2000, "learning_starts": 100, "target_update_interval": 50},
        "evaluation": {"interval": 60, "steps": 60},
    },
}


@dataclass
class RunSpec:
    method: str
    seed: int
    folder: Path

    @property
    def label(self) -> str:
        return f"{self.method} seed {self.seed}"


def run_specs(out: Path, seeds=SEEDS, methods=DEFAULT_METHODS) -> list[RunSpec]:
    return [RunSpec(method, seed, out / method / f"seed{seed}") for method in methods for seed in seeds]


def method_of(config: dict) -> str:
    """The name in METHODS of a run's resolved config (config.json)."""
    dqn = config["dqn"]
    if dqn["method"] == "original":
        return "original"
    metric = dqn.get("best_target", {}).get("metric", "score")
    return "best-target" if metric == "score" else f"best-target-{metric.removesuffix('_m').replace('_', '-')}"


def progress_of(run: RunSpec) -> dict:
    try:
        return json.loads((run.folder / "progress.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {"step": 0, "total": None, "done": False}


def _toml(overrides: dict, prefix: str = "") -> str:
    """A tiny TOML writer for nested tables of scalars (the budgets)."""
    scalars = [f"{k} = {json.dumps(v)}" for k, v in overrides.items() if not isinstance(v, dict)]
    tables = [_toml(v, f"{prefix}{k}.") for k, v in overrides.items() if isinstance(v, dict)]
    head = [f"[{prefix[:-1]}]"] if prefix and scalars else []
    return "\n".join(head + scalars + tables) + "\n"


def _preset_of(out: Path) -> str | None:
    """The preset of the runs already in ``out``, if any."""
    for config in sorted(out.glob("*/seed*/config.json")):
        return json.loads(config.read_text()).get("preset")
    return None


def reproduce(budget: str, jobs: int, out: str | Path, seeds=SEEDS, device: str = "cpu", show_progress: bool = True,
              should_stop=lambda: False, preset_name: str = "paper", methods=DEFAULT_METHODS) -> list[RunSpec]:  # fmt: skip
    """Run (or resume) every run of the comparison, ``jobs`` at a time. ``should_stop`` ends it
    cleanly: each running run is asked to stop and writes a checkpoint of the step it is at."""
    from agent.config import PRESETS, preset
    from agent.progress import progress_bar
    from robot_bridge.tomlconfig import merge

    if budget not in BUDGETS:
        raise UserError(f"--budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    if preset_name not in PRESETS:
        raise UserError(f"--preset must be one of {', '.join(PRESETS)}, got {preset_name!r}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise UserError(f"--methods must name some of {', '.join(METHODS)}, got {', '.join(methods) or 'none'}")
    if jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {jobs}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    existing = _preset_of(out)
    if existing is not None and existing != preset_name:
        raise UserError(f"{out} holds runs of the {existing} preset: --preset {existing} continues them; choose another --out for {preset_name}")
    for method in methods:
        preset(preset_name, merge(BUDGETS[budget], METHODS[method]))  # validate before starting anything
    runs = run_specs(out, seeds, methods)
    config_file = out / f"budget-{budget}.toml"
    others = [f for f in sorted(out.glob("budget-*.toml")) if f.name != config_file.name]
    if others and any((run.folder / "checkpoint.pt").exists() for run in run_specs(out, methods=tuple(METHODS))):
        name = others[0].stem.removeprefix("budget-")
        raise UserError(f"{out} holds runs of the {name} budget: --budget {name} continues them; choose another --out for {budget}")
    for other in others:
        other.unlink()  # its runs are gone
    config_file.write_text(_toml(BUDGETS[budget]))
    method_files = {}
    for method in methods:  # what a new run of each method trains with: the budget and the method
        method_files[method] = out / method / "config.toml"
        method_files[method].parent.mkdir(parents=True, exist_ok=True)
        method_files[method].write_text(_toml(merge(BUDGETS[budget], METHODS[method])))
    # seed by seed, so that a comparison stopped part way has whole pairs of runs to compare
    pending = sorted((r for r in runs if not progress_of(r).get("done")), key=lambda r: (r.seed, methods.index(r.method)))
    skipped = len(runs) - len(pending)
    threads = max(1, (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1) // jobs)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "DQNBOT_TORCH_THREADS": str(threads)}
    total = len(runs) * int(BUDGETS[budget]["total_steps"])
    running: list[tuple[RunSpec, subprocess.Popen]] = []
    failed: list[str] = []
    bar = progress_bar(total=total, unit="step", desc=f"reproduce ({budget}, {len(runs)} runs, {skipped} already done)", disable=not show_progress)
    try:
        while (pending or running) and not should_stop():
            while pending and len(running) < jobs:
                run = pending.pop(0)
                resume = (run.folder / "checkpoint.pt").exists()
                command = [sys.executable, "-m", "agent.cli", "train", "--out", str(run.folder), "--quiet", "--device", device]
                command += ["--resume"] if resume else ["--preset", preset_name, "--seed", str(run.seed), "--config", str(method_files[run.method])]
                run.folder.parent.mkdir(parents=True, exist_ok=True)
                # Its own session: a Ctrl-C reaches this process only, which then stops each run once.
                with open(run.folder.parent / f"seed{run.seed}.log", "a") as log:
                    process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
                running.append((run, process))
            time.sleep(1.0)
            for run, process in list(running):
                if process.poll() is not None:
                    running.remove((run, process))
                    if process.returncode != 0:
                        failed.append(f"{run.label} (exit {process.returncode}, see {run.folder.parent / f'seed{run.seed}.log'})")
            bar.n = sum(min(progress_of(r)["step"], int(BUDGETS[budget]["total_steps"])) for r in runs)
            active = ", ".join(f"{r.label} {progress_of(r)['step']}" for r, _ in running)
            bar.set_postfix_str(active, refresh=True)
    finally:
        for _, process in running:
            process.terminate()  # a run stops at its next step and writes its checkpoint
        for _, process in running:
            try:
                process.wait(timeout=120)
            except subprocess.TimeoutExpired:
                process.kill()
        bar.close()
    if failed:
        raise UserError("runs failed: " + "; ".join(failed))
    return runs
