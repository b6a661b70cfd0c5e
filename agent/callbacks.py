"""What hangs off the training loop: the log, progress, the budget, checkpoints and the curriculum.

Each is a ``Callback`` (after stable-baselines3's): ``train()`` calls its hooks at the start,
after each gradient update, after each evaluation, before the first env step and after each,
and at the end. An ``on_step`` that returns False ends the run as its budget does, with a
checkpoint of that step. They are called in list order, so the log row of an evaluation is written before the
checkpoint that follows it.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from agent import checkpoint
from agent.progress import progress_bar
from robot_bridge.tomlconfig import to_dict

if TYPE_CHECKING:
    from agent.train import TrainingRun

EVAL_COLUMNS = [
    "evaluation", "env_steps", "updates", "wall_s", "score", "paper_score", "collisions_per_1000", "far_fraction",
    "progress_m", "laps", "backward_fraction", "driving_far_fraction", "epsilon", "best_score", "decision",
]  # fmt: skip


class Callback:
    def on_start(self, run: TrainingRun) -> None:
        pass

    def on_update(self, run: TrainingRun, loss: torch.Tensor) -> None:
        pass

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        """``row``: the evaluation as evals.csv records it (EVAL_COLUMNS)."""

    def on_step(self, run: TrainingRun) -> bool:
        """Before the first env step and after each (of all envs at once); False ends the run."""
        return True

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        """``finished``: the run ended by its budget or a stop request, not by an exception."""


class Callbacks(Callback):
    def __init__(self, callbacks: list[Callback]):
        self.callbacks = callbacks

    def on_start(self, run: TrainingRun) -> None:
        for callback in self.callbacks:
            callback.on_start(run)

    def on_update(self, run: TrainingRun, loss: torch.Tensor) -> None:
        for callback in self.callbacks:
            callback.on_update(run, loss)

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        for callback in self.callbacks:
            callback.on_evaluation(run, row)

    def on_step(self, run: TrainingRun) -> bool:
        return all([callback.on_step(run) for callback in self.callbacks])  # a list: every callback sees every step

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        for callback in self.callbacks:
            callback.on_end(run, finished)


class Budget(Callback):
    """Ends the run at ``total_steps``, at ``max_minutes`` of wall time (over all its sittings), or
    when ``should_stop()`` says so."""

    def __init__(self, total_steps: int, max_minutes: float | None, should_stop=lambda: False):
        self.total_steps = total_steps
        self.budget_s = max_minutes * 60 if max_minutes else float("inf")
        self.should_stop = should_stop

    def on_step(self, run: TrainingRun) -> bool:
        return run.step < self.total_steps and run.wall_s < self.budget_s and not self.should_stop()

    def seconds_left(self, run: TrainingRun) -> float:
        return max(0.0, self.budget_s - run.wall_s)


class UntilDriving(Callback):
    """Ends the run at the first evaluation that meets the driving bar (``train --until-driving``)."""

    def __init__(self) -> None:
        self.reached: dict | None = None

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        from agent.evaluation import drives

        if self.reached is None and drives(row):
            self.reached = row

    def on_step(self, run: TrainingRun) -> bool:
        return self.reached is None


class RunLog(Callback):
    """evals.csv, TensorBoard scalars (evaluations, loss, speed) and the resolved config.json."""

    def __init__(self, run_dir: Path, scalars_every: int = 200):
        self.run_dir = run_dir
        self.csv_path = run_dir / "evals.csv"
        self.rows: list[dict] = []
        self.scalars_every = scalars_every
        self.losses: list[torch.Tensor] = []

    def on_start(self, run: TrainingRun) -> None:
        rows = []
        if run.resumed and self.csv_path.exists():
            with open(self.csv_path) as f:  # evaluations after the checkpoint are redone
                rows = [row for row in csv.DictReader(f) if int(row["env_steps"]) <= run.step]
        rewritten = self.run_dir / ".evals.csv.tmp"  # then renamed: a kill now cannot lose the rows read above
        with open(rewritten, "w", newline="") as f:
            writer = csv.DictWriter(f, EVAL_COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(rewritten, self.csv_path)
        self.rows = rows
        (self.run_dir / "config.json").write_text(json.dumps(to_dict(run.config), indent=2))
        from torch.utils.tensorboard import SummaryWriter

        self.tensorboard = SummaryWriter(str(self.run_dir / "tensorboard"), purge_step=run.step if run.resumed else None)

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, EVAL_COLUMNS).writerow(row)
        self.rows.append(row)
        for key in ("score", "paper_score", "collisions_per_1000", "far_fraction", "progress_m", "laps"):
            self.tensorboard.add_scalar(f"eval/{key}", float(row[key]), row["env_steps"])

    def on_update(self, run: TrainingRun, loss: torch.Tensor) -> None:
        self.losses.append(loss)
        if len(self.losses) >= self.scalars_every:
            steps_per_s, updates_per_s = run.speed()
            scalars = {"train/loss": torch.stack(self.losses).mean().item(), "train/epsilon": run.epsilon,
                       "speed/env_steps_per_s": steps_per_s, "speed/updates_per_s": updates_per_s}  # fmt: skip
            for key, value in scalars.items():
                self.tensorboard.add_scalar(key, value, run.step)
            self.losses.clear()

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        self.tensorboard.close()


class ProgressBar(Callback):
    """A tqdm bar of env steps, its postfix (speed, the last evaluation, time left) redrawn every
    ``postfix_every`` updates."""

    def __init__(self, budget: Budget, show: bool = True, postfix_every: int = 200):
        self.budget = budget
        self.show = show
        self.postfix_every = postfix_every
        self.last_eval = "-"

    def on_start(self, run: TrainingRun) -> None:
        config = run.config
        # A run on a time budget ends when its time is up, not at total_steps: no step-based ETA.
        timed = {"bar_format": "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"} if config.max_minutes else {}
        self.bar = progress_bar(total=config.total_steps, initial=run.step, unit="step", desc=f"{config.preset}/{config.dqn.method} seed {config.seed}",
                                disable=not self.show, **timed)  # fmt: skip
        self.shown_step = run.step

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        self.last_eval = f"{row['score']:.0f}"

    def on_update(self, run: TrainingRun, loss: torch.Tensor) -> None:
        if run.agent.updates % self.postfix_every == 0:
            steps_per_s, updates_per_s = run.speed()
            time_left = ""
            if run.config.max_minutes:
                left_s = int(self.budget.seconds_left(run))
                time_left = f", {left_s // 60}:{left_s % 60:02d} left"
            self.bar.set_postfix_str(f"{steps_per_s:.0f} steps/s, {updates_per_s:.0f} updates/s, eval {self.last_eval}{time_left}", refresh=False)

    def on_step(self, run: TrainingRun) -> bool:
        self.bar.update(run.step - self.shown_step)
        self.shown_step = run.step
        return True

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        self.bar.close()


class ProgressFile(Callback):
    """progress.json (step, total, updates, done), at most every ``every_s`` seconds and at the
    end, for ``dqnbot reproduce`` and anything else that watches a run from outside."""

    def __init__(self, run_dir: Path, every_s: float = 2.0):
        self.path = run_dir / "progress.json"
        self.every_s = every_s
        self.written = 0.0

    def write(self, run: TrainingRun, done: bool = False) -> None:
        self.path.write_text(json.dumps({"step": run.step, "total": run.config.total_steps, "updates": run.agent.updates, "done": done}))
        self.written = time.perf_counter()

    def on_step(self, run: TrainingRun) -> bool:
        if time.perf_counter() - self.written > self.every_s:
            self.write(run)
        return True

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        if finished:
            self.write(run, done=run.step >= run.config.total_steps)


class Checkpoints(Callback):
    """checkpoint.pt (and replay.npz, with ``checkpoint_replay``) after each evaluation and at the
    end; best.pt at each new best evaluation."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir

    def on_evaluation(self, run: TrainingRun, row: dict) -> None:
        if row["decision"] == "new-best":
            checkpoint.SavedNetwork(to_dict(run.config), run.step, run.agent.best_state, score=row["score"]).save(self.run_dir / "best.pt")
        self.save(run)

    def on_end(self, run: TrainingRun, finished: bool) -> None:
        if finished:
            self.save(run)

    def save(self, run: TrainingRun) -> None:
        if run.config.checkpoint_replay:
            run.buffer.save(self.run_dir / ".replay.npz.tmp.npz")
            os.replace(self.run_dir / ".replay.npz.tmp.npz", self.run_dir / "replay.npz")
        run.state().save(self.run_dir / "checkpoint.pt")


class WidenRandomization(Callback):
    """The simulator's randomisation ranges widened from the identity to their full width over
    the first ``steps`` env steps (a curriculum)."""

    def __init__(self, steps: int):
        self.steps = steps

    def on_step(self, run: TrainingRun) -> bool:
        if hasattr(run.envs, "sim"):
            run.envs.sim.randomization_scale = min(1.0, run.step / self.steps)
        return True
