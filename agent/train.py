"""The training loop: batched simulator, epsilon-greedy acting, replay, DQN updates, evaluations.

Read top to bottom: set up (or resume), then one loop in which all envs act in one forward
pass, their transitions go to the replay buffer, and learning updates follow at the
configured replay ratio; every ``evaluation.interval`` updates, a test run scores the online
network, the best-target rule runs, and a checkpoint is written.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from agent import checkpoint
from agent.allocator import keep_freed_memory
from agent.config import TrainConfig
from agent.dqn import DQN, resolve_device
from agent.evaluation import EvalMetrics, evaluate
from agent.policy import TorchPolicy
from agent.preprocess import FrameStack, Preprocessor
from agent.progress import progress_bar
from agent.replay import ReplayBuffer
from robot_bridge.errors import UserError
from robot_bridge.tomlconfig import from_dict, merge, to_dict

EVAL_COLUMNS = [
    "evaluation", "env_steps", "updates", "wall_s", "score", "paper_score", "collisions_per_1000", "far_fraction",
    "progress_m", "laps", "backward_fraction", "epsilon", "best_score", "decision",
]  # fmt: skip


class RunExists(UserError):
    """The output folder already holds a run, and --resume was not given."""


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    updates: int
    wall_s: float
    evaluations: list[dict] = field(default_factory=list)
    best_score: float | None = None
    env_steps_per_s: float = 0.0
    updates_per_s: float = 0.0


class RunLog:
    """evals.csv, TensorBoard scalars and the resolved config, in the run folder."""

    def __init__(self, run_dir: Path, config: TrainConfig, resume_step: int | None):
        self.run_dir = run_dir
        self.csv_path = run_dir / "evals.csv"
        rows = []
        if resume_step is not None and self.csv_path.exists():
            with open(self.csv_path) as f:  # evaluations after the checkpoint are redone
                rows = [row for row in csv.DictReader(f) if int(row["env_steps"]) <= resume_step]
        rewritten = run_dir / ".evals.csv.tmp"  # then renamed: a kill now cannot lose the rows read above
        with open(rewritten, "w", newline="") as f:
            writer = csv.DictWriter(f, EVAL_COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(rewritten, self.csv_path)
        self.rows = rows
        (run_dir / "config.json").write_text(json.dumps(to_dict(config), indent=2))
        from torch.utils.tensorboard import SummaryWriter

        self.tensorboard = SummaryWriter(str(run_dir / "tensorboard"), purge_step=resume_step)

    def evaluation(self, row: dict) -> None:
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, EVAL_COLUMNS).writerow(row)
        self.rows.append(row)
        for key in ("score", "paper_score", "collisions_per_1000", "far_fraction", "progress_m", "laps"):
            self.tensorboard.add_scalar(f"eval/{key}", float(row[key]), row["env_steps"])

    def scalars(self, step: int, values: dict[str, float]) -> None:
        for key, value in values.items():
            self.tensorboard.add_scalar(key, value, step)

    def close(self) -> None:
        self.tensorboard.close()


def _seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def _tensors(tree):
    """numpy arrays as tensors and RNG states as JSON, so torch.load(weights_only=True) reads them."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree.copy())
    if isinstance(tree, dict) and "bit_generator" in tree:
        return json.dumps(tree)
    if isinstance(tree, dict):
        return {k: _tensors(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [_tensors(v) for v in tree]
    return tree


def _arrays(tree):
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, str) and tree.startswith("{"):
        return json.loads(tree)
    if isinstance(tree, dict):
        return {k: _arrays(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_arrays(v) for v in tree]
    return tree


def make_envs(config: TrainConfig):
    from sim import VectorRoadEnv

    return VectorRoadEnv(config.num_envs, config.sim)


def train(
    config: TrainConfig,
    run_dir: str | Path,
    device: str = "auto",
    resume: bool = False,
    show_progress: bool = True,
    envs=None,
    stop_after_steps: int | None = None,
    extend: dict | None = None,
    should_stop=lambda: False,
) -> TrainResult:
    """Train (or, with ``resume``, continue) the run in ``run_dir``.

    ``extend`` changes a resumed run's budget (``total_steps``, ``max_minutes``); ``stop_after_steps``
    ends this call early, as a kill would, leaving the latest checkpoint behind. ``should_stop``
    (checked before each env step) ends it as the budget does: with a checkpoint of that step,
    which ``resume`` continues."""
    run_dir = Path(run_dir)
    latest = run_dir / "checkpoint.pt"
    payload = None
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"{run_dir} is a file, not a run folder: choose another --out")
    if resume:
        payload = checkpoint.load(checkpoint.find(latest), needs=("config", "step", "dqn", "state", "torch_rng"))
        config = from_dict(TrainConfig, merge(payload["config"], extend or {}))
    elif latest.exists():
        raise RunExists(f"{run_dir} already holds a run: pass --resume to continue it, or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    torch.set_num_threads(int(os.environ.get("DQNBOT_TORCH_THREADS", cores)))
    keep_freed_memory()

    dqn_cfg, n = config.dqn, config.num_envs
    rng = _seed_everything(config.seed)
    envs = envs if envs is not None else make_envs(config)
    preprocess = Preprocessor(config.observation, config.sim.image_shape)
    k = config.observation.frame_stack
    frames = FrameStack(n, k, preprocess.frame_shape)
    buffer = ReplayBuffer(dqn_cfg.buffer_size, n, preprocess.frame_shape, k, seed=config.seed)
    agent = DQN(dqn_cfg, (k, *preprocess.frame_shape), resolve_device(device))
    eval_env = None

    step, credit, wall_s, learn_from = 0, 0.0, 0.0, dqn_cfg.learning_starts
    if payload is None:
        observations, _ = envs.reset(seed=config.seed)
        first = preprocess(observations["camera"])
        frames.reset(first)
        buffer.start(first)
    else:
        state = _arrays(payload["state"])
        step, credit, wall_s = state["step"], state["credit"], state["wall_s"]
        agent.load_state_dict(payload["dqn"])
        frames.stack[:] = state["frames"]
        if state["envs"] is not None and hasattr(envs, "set_state"):
            envs.set_state(state["envs"])
        else:  # an env whose state cannot be saved (a robot over zenoh): start fresh episodes
            observations, _ = envs.reset(seed=config.seed + step)
            frames.reset(preprocess(observations["camera"]))
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(payload["torch_rng"])
        replay_file = run_dir / "replay.npz"
        if config.checkpoint_replay and replay_file.exists():
            buffer.load(replay_file)
        else:  # refill the replay buffer before learning again
            buffer.start(frames.stack[:, -1])
            learn_from = step + dqn_cfg.learning_starts
    log = RunLog(run_dir, config, step if payload is not None else None)

    def save_checkpoint() -> None:
        env_state = envs.get_state() if hasattr(envs, "get_state") else None
        state = {"step": step, "credit": credit, "wall_s": wall_s, "envs": env_state, "frames": frames.stack, "rng": rng.bit_generator.state}
        if config.checkpoint_replay:
            buffer.save(run_dir / ".replay.npz.tmp.npz")
            os.replace(run_dir / ".replay.npz.tmp.npz", run_dir / "replay.npz")
        checkpoint.save(
            latest,
            {
                "config": to_dict(config),
                "step": step,
                "dqn": agent.state_dict(),
                "network": agent.online.state_dict(),
                "state": _tensors(state),
                "torch_rng": torch.get_rng_state(),
            },
        )

    def run_evaluation() -> EvalMetrics:
        nonlocal eval_env
        from sim import RoadEnv

        if eval_env is None:
            episode_steps = config.evaluation.episode_steps or config.sim.max_episode_steps
            eval_env = RoadEnv(replace(config.sim, max_episode_steps=episode_steps))
        policy = TorchPolicy(config, agent.q_values, config.evaluation.epsilon, seed=config.evaluation.seed)
        metrics = evaluate(eval_env, policy, config.evaluation.steps, seed=config.evaluation.seed)
        decision = agent.after_evaluation(getattr(metrics, dqn_cfg.best_target.metric))
        row = {
            "evaluation": len(log.rows) + 1, "env_steps": step, "updates": agent.updates, "wall_s": round(wall_s, 2),
            **{key: round(value, 4) if isinstance(value, float) else value for key, value in metrics.as_dict().items() if key in EVAL_COLUMNS},
            "epsilon": round(dqn_cfg.exploration.at(step), 4), "best_score": agent.rule.best_score, "decision": decision,
        }  # fmt: skip
        log.evaluation(row)
        if decision == "new-best":
            checkpoint.save(run_dir / "best.pt", {"config": to_dict(config), "step": step, "score": metrics.score, "network": agent.best_state})
        save_checkpoint()
        return metrics

    budget_s = config.max_minutes * 60 if config.max_minutes else float("inf")
    # A run on a time budget ends when its time is up, not at total_steps: no step-based ETA.
    timed = {"bar_format": "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"} if config.max_minutes else {}
    bar = progress_bar(total=config.total_steps, initial=step, unit="step", desc=f"{config.preset}/{dqn_cfg.method} seed {config.seed}",
                       disable=not show_progress, **timed)  # fmt: skip
    last_eval = log.rows[-1]["score"] if log.rows else "-"
    losses: list[torch.Tensor] = []
    session_start, wall_at_start, steps_at_start, updates_at_start = time.perf_counter(), wall_s, step, agent.updates

    def elapsed() -> float:
        return time.perf_counter() - session_start

    progress_file, last_progress = run_dir / "progress.json", 0.0

    def write_progress(final: bool = False) -> None:
        nonlocal last_progress
        if final or time.perf_counter() - last_progress > 2.0:
            done = final and step >= config.total_steps
            progress_file.write_text(json.dumps({"step": step, "total": config.total_steps, "updates": agent.updates, "done": done}))
            last_progress = time.perf_counter()

    try:
        while step < config.total_steps and wall_at_start + elapsed() < budget_s and not should_stop():
            epsilon = dqn_cfg.exploration.at(step)
            if config.randomization_widen_steps and hasattr(envs, "sim"):
                envs.sim.randomization_scale = min(1.0, step / config.randomization_widen_steps)
            actions = agent.act(frames.stack, epsilon, rng)
            observations, rewards, terminated, truncated, infos = envs.step(actions)
            done = terminated | truncated
            current = preprocess(observations["camera"])
            last = current.copy()
            for i in np.flatnonzero(done):
                last[i] = preprocess(infos["final_obs"][i]["camera"][None])[0]
            buffer.add(actions, rewards, terminated, last, done, current)
            frames.push(current)
            if done.any():
                frames.reset(current[done], np.flatnonzero(done))
            step += n
            bar.update(n)
            write_progress()

            if step >= learn_from:
                credit += n * dqn_cfg.updates_per_step
                while credit >= 1.0:
                    credit -= 1.0
                    losses.append(agent.update(buffer.sample(dqn_cfg.batch_size, dqn_cfg.n_step, dqn_cfg.gamma), step))
                    if agent.updates % config.evaluation.interval == 0:
                        wall_s = wall_at_start + elapsed()
                        last_eval = f"{run_evaluation().score:.0f}"
            if len(losses) >= 200:
                seconds = max(elapsed(), 1e-9)
                steps_per_s = (step - steps_at_start) / seconds
                updates_per_s = (agent.updates - updates_at_start) / seconds
                log.scalars(step, {"train/loss": torch.stack(losses).mean().item(), "train/epsilon": epsilon,
                                   "speed/env_steps_per_s": steps_per_s, "speed/updates_per_s": updates_per_s})  # fmt: skip
                losses.clear()
                time_left = ""
                if config.max_minutes:
                    left_s = int(max(0.0, budget_s - wall_at_start - seconds))
                    time_left = f", {left_s // 60}:{left_s % 60:02d} left"
                bar.set_postfix_str(f"{steps_per_s:.0f} steps/s, {updates_per_s:.0f} updates/s, eval {last_eval}{time_left}", refresh=False)
            if stop_after_steps is not None and step >= stop_after_steps:
                break
    finally:
        bar.close()
        wall_s = wall_at_start + elapsed()
        log.close()
    if stop_after_steps is None:
        save_checkpoint()
        write_progress(final=True)
    seconds = max(elapsed(), 1e-9)
    return TrainResult(
        run_dir, step, agent.updates, wall_s, log.rows, agent.rule.best_score,
        env_steps_per_s=(step - steps_at_start) / seconds, updates_per_s=(agent.updates - updates_at_start) / seconds,
    )  # fmt: skip
