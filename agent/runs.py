"""Many training runs, one description: ``RunSpec``, and the local engine that runs them.

``dqnbot reproduce`` and ``dqnbot sweep`` describe their runs as RunSpecs (a preset, overrides
and a seed, in ``OUT/<group>/seed<N>``) and hand them to an engine: ``run_local`` here, one
``dqnbot train`` process per run, at most ``jobs`` at a time; or ``agent.ray_engine.run_ray``,
one Ray Tune trial per run, on one machine or a cluster. Finished runs are skipped and partial
ones resumed, so either can be stopped and started again at will.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from robot_bridge.errors import UserError
from robot_bridge.scheduling import usable_cores
from robot_bridge.tomlconfig import toml_text

ENGINES = ("local", "ray")


def check_engine(engine: str) -> None:
    if engine not in ENGINES:
        raise UserError(f"--engine must be local or ray, got {engine!r}")


@dataclass(frozen=True)
class RunSpec:
    group: str  # what the runs of one setting share: a method, a sweep's point
    seed: int
    folder: Path  # OUT/<group>/seed<N>
    preset: str = "paper"
    overrides: dict = field(default_factory=dict, hash=False)  # on top of the preset, as from a TOML file; the seed apart

    @property
    def label(self) -> str:
        return f"{self.group} seed {self.seed}"

    @property
    def config_file(self) -> Path:
        """The group's overrides as TOML, beside its seeds' folders: what ``dqnbot train --config`` reads."""
        return self.folder.parent / "config.toml"

    def train_config(self):
        from agent.config import preset

        return preset(self.preset, {**self.overrides, "seed": self.seed})

    def as_dict(self) -> dict:
        return {"group": self.group, "seed": self.seed, "folder": str(self.folder), "preset": self.preset, "overrides": self.overrides}

    @classmethod
    def from_dict(cls, data: dict) -> RunSpec:
        return cls(data["group"], int(data["seed"]), Path(data["folder"]), data["preset"], data["overrides"])


def progress_of(run: RunSpec) -> dict:
    try:
        return json.loads((run.folder / "progress.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {"step": 0, "total": None, "done": False}


def prepare(runs: list[RunSpec]) -> dict[RunSpec, int]:
    """Check every run's config before any starts (a ConfigError names the bad key); write each
    group's config.toml. Returns each run's total env steps."""
    totals = {run: run.train_config().total_steps for run in runs}
    for run in runs:
        run.config_file.parent.mkdir(parents=True, exist_ok=True)
        run.config_file.write_text(toml_text(run.overrides))
    return totals


def run_on(engine: str, runs: list[RunSpec], out: Path, jobs: int = 2, device: str = "cpu", show_progress: bool = True,
           should_stop=lambda: False, desc: str = "runs", ray_options: dict | None = None) -> None:  # fmt: skip
    """``runs`` on the named engine: "local" (``run_local``) or "ray" (agent.ray_engine.run_ray)."""
    check_engine(engine)
    if engine == "ray":
        from agent.ray_engine import run_ray

        run_ray(runs, out, device=device, show_progress=show_progress, **(ray_options or {}))
    else:
        run_local(runs, jobs, device, show_progress, should_stop, desc=desc)


def pending(runs: list[RunSpec]) -> list[RunSpec]:
    """The runs not yet done, seed by seed, so that a comparison stopped part way has whole sets
    of runs to compare."""
    groups = list(dict.fromkeys(run.group for run in runs))
    return sorted((r for r in runs if not progress_of(r).get("done")), key=lambda r: (r.seed, groups.index(r.group)))


def run_local(runs: list[RunSpec], jobs: int, device: str = "cpu", show_progress: bool = True, should_stop=lambda: False, desc: str = "runs") -> None:
    """Each run as its own ``dqnbot train`` process, at most ``jobs`` at a time, each with an
    equal share of the CPU threads. ``should_stop`` ends it cleanly: each running run is asked
    to stop and writes a checkpoint of the step it is at."""
    from agent.progress import progress_bar

    if jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {jobs}")
    totals = prepare(runs)
    waiting = pending(runs)
    threads = max(1, usable_cores() // jobs)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "DQNBOT_TORCH_THREADS": str(threads)}
    running: list[tuple[RunSpec, subprocess.Popen]] = []
    failed: list[str] = []
    bar = progress_bar(total=sum(totals.values()), unit="step", desc=f"{desc}, {len(runs)} runs, {len(runs) - len(waiting)} already done", disable=not show_progress)
    try:
        while (waiting or running) and not should_stop():
            while waiting and len(running) < jobs:
                run = waiting.pop(0)
                command = [sys.executable, "-m", "agent.cli", "train", "--out", str(run.folder), "--quiet", "--device", device]
                if (run.folder / "checkpoint.pt").exists():
                    command += ["--resume"]
                else:
                    command += ["--preset", run.preset, "--seed", str(run.seed), "--config", str(run.config_file)]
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
            bar.n = sum(min(progress_of(r)["step"], totals[r]) for r in runs)
            bar.set_postfix_str(", ".join(f"{r.label} {progress_of(r)['step']}" for r, _ in running), refresh=True)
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
