"""How fast does it learn? The fast preset against stable-baselines3's DQN, same env, same
network, the same settings where the library has them, 5 seeds each on a wall-time budget.

stable-baselines3 gets: 8 envs (a DummyVecEnv of RoadEnvs), 0.25 updates per env step (2
gradient steps per step of the 8), replay 100,000, learning from 2,000 steps, batch 32,
lr 5e-4, Huber loss, gradient clip 10, epsilon 1.0 -> 0.2 over 30,000 env steps, the target
copied every 2,000 env steps, the fast preset's reward (with its progress payment), 4 gray
frames stacked, the paper's CNN. It lacks Double DQN and the fast preset's switch to a slower
target copy after 32,000 steps. Both are scored by the project's own evaluation (5,000 steps of
the run's evaluation env, its epsilon and seed) at the same env steps: 2,000 + every 10,000,
the wall clock running through the evaluations of both alike.

Each finished run is kept in ``--out`` as JSON, and a second call only runs what is missing.
Prints one JSON line per learner (seeds at the bar, seconds and env steps to the bar, the last
evaluation's metres) and draws the learning curves.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

from agent.evaluation import drives  # noqa: E402

FIRST_EVAL, EVAL_EVERY = 2_000, 10_000  # env steps: where the fast preset's evaluations fall


def fast_config(seed: int, minutes: float):
    from agent.config import preset

    return preset("fast", {"seed": seed, "max_minutes": minutes})


def ours(seed: int, minutes: float, folder: Path) -> list[dict]:
    import csv
    import tempfile

    from agent.train import train

    with tempfile.TemporaryDirectory(dir=folder) as run_dir:
        train(fast_config(seed, minutes), Path(run_dir) / "run", device="cpu", show_progress=False)
        with open(Path(run_dir) / "run" / "evals.csv") as f:
            return [{k: float(row[k]) for k in ("env_steps", "wall_s", "progress_m", "far_fraction", "collisions_per_1000")} for row in csv.DictReader(f)]


def stable_baselines3(seed: int, minutes: float) -> list[dict]:
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agent.evaluation import evaluate
    from sb3 import GreedyPolicy, gray_stacks, paper_features
    from sim import RoadEnv

    config = fast_config(seed, minutes)
    d, total = config.dqn, config.total_steps
    envs = DummyVecEnv([lambda: gray_stacks(config.sim) for _ in range(config.num_envs)])
    model = DQN(
        "CnnPolicy", envs, buffer_size=d.buffer_size, learning_starts=d.learning_starts, batch_size=d.batch_size, gamma=d.gamma,
        train_freq=1, gradient_steps=int(config.num_envs * d.updates_per_step), target_update_interval=int(d.target_update_interval / d.updates_per_step),
        exploration_initial_eps=d.exploration.start, exploration_final_eps=d.exploration.end,
        exploration_fraction=d.exploration.decay_steps / total, learning_rate=d.learning_rate, max_grad_norm=d.max_grad_norm,
        policy_kwargs={"features_extractor_class": paper_features(), "net_arch": []}, seed=seed, device="cpu",
    )  # fmt: skip
    eval_env = RoadEnv(config.sim)
    rows: list[dict] = []
    start = time.perf_counter()

    class EvaluateAndStop(BaseCallback):
        next_eval = FIRST_EVAL + EVAL_EVERY

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += EVAL_EVERY
                policy = GreedyPolicy(model, config.evaluation.epsilon, seed=config.evaluation.seed)
                metrics = evaluate(eval_env, policy, config.evaluation.steps, seed=config.evaluation.seed)
                rows.append({"env_steps": float(self.num_timesteps), "wall_s": time.perf_counter() - start, "progress_m": metrics.progress_m,
                             "far_fraction": metrics.far_fraction, "collisions_per_1000": metrics.collisions_per_1000})  # fmt: skip
            return time.perf_counter() - start < minutes * 60

    model.learn(total_timesteps=total, callback=EvaluateAndStop())
    return rows


def summary(name: str, runs: dict[int, list[dict]]) -> dict:
    firsts = {seed: next((r for r in rows if drives(r)), None) for seed, rows in runs.items()}
    at_bar = [r for r in firsts.values() if r is not None]

    def spread(values):
        return {"median": round(float(np.median(values)), 1), "min": round(min(values), 1), "max": round(max(values), 1)} if values else None

    return {
        "learner": name, "seeds": len(runs), "seeds_at_bar": len(at_bar),
        "seconds_to_bar": spread([r["wall_s"] for r in at_bar]), "env_steps_to_bar": spread([r["env_steps"] for r in at_bar]),
        "last_eval_m": {seed: round(rows[-1]["progress_m"], 1) if rows else None for seed, rows in runs.items()},
    }  # fmt: skip


def plot(results: dict[str, dict[int, list[dict]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for (name, runs), colour in zip(results.items(), ("tab:blue", "tab:orange")):
        for ax, x_key, scale in ((axes[0], "env_steps", 1.0), (axes[1], "wall_s", 1 / 60)):
            length = min(len(rows) for rows in runs.values())
            if length == 0:
                continue
            x = np.median([[r[x_key] * scale for r in rows[:length]] for rows in runs.values()], axis=0)
            y = np.array([[r["progress_m"] for r in rows[:length]] for rows in runs.values()])
            ax.plot(x, np.median(y, axis=0), color=colour, marker=".", label=f"{name} (median of {len(runs)} seeds)")
            ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=colour, alpha=0.2)
    for ax, label in ((axes[0], "env steps"), (axes[1], "wall time (min)")):
        ax.axhline(50, color="gray", ls="--", lw=0.8)
        ax.set_xlabel(label)
        ax.set_ylabel("metres along the road per evaluation")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("fast preset against stable-baselines3's DQN, one 2-core CPU (band: min to max over seeds)")
    fig.tight_layout()
    fig.savefig(out, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--minutes", type=float, default=8.0, help="wall-time budget per run")
    parser.add_argument("--out", default="runs/learning-vs-peers", help="folder for the finished runs")
    parser.add_argument("--png", default="docs/img/learning_vs_sb3.png")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(2)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    learners = {"dqnbot fast preset": lambda seed: ours(seed, args.minutes, out), "stable-baselines3 DQN": lambda seed: stable_baselines3(seed, args.minutes)}
    results: dict[str, dict[int, list[dict]]] = {}
    for seed in args.seeds:  # seed by seed, so that a stopped bench holds whole pairs
        for name, learn in learners.items():
            done = out / f"{name.split()[0]}-seed{seed}-{args.minutes:g}min.json"
            if not done.exists():
                done.write_text(json.dumps(learn(seed)))
            results.setdefault(name, {})[seed] = json.loads(done.read_text())
    for name, runs in results.items():
        print(json.dumps({"bench": "learning_vs_peers", "minutes": args.minutes, **summary(name, runs), **describe()}), flush=True)
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    plot(results, Path(args.png))


if __name__ == "__main__":
    main()
