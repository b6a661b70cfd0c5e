"""Learner throughput: env steps/s and updates/s for the paper and fast presets, against
stable-baselines3's DQN with the same network on the same env, in the same run.

All runs learn from the first few dozen steps, so the figures are the steady state of
acting + learning (no evaluations inside the timed part). The paper preset and
stable-baselines3 run the same number of env steps, each in a fresh interpreter, alternating
for a few rounds, because a shared VM drifts by tens of per cent within minutes; the ratio is
of the medians. stable-baselines3 runs once more with the allocator setting our trainer makes
(agent.allocator), to show what that setting alone is worth. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

QUIET = {"evaluation": {"interval": 10**9}}
RUNS = ("paper", "sb3", "sb3-keep-freed-memory")


def summary(runs: list[dict]) -> dict:
    """The median run's figures, and every run's env steps/s."""
    steps_per_s = [run["env_steps_per_s"] for run in runs]
    median = sorted(runs, key=lambda run: run["env_steps_per_s"])[len(runs) // 2]
    return {**median, "runs": steps_per_s}


def ours(preset_name: str, steps: int, device: str) -> dict:
    from agent.config import preset
    from agent.train import train

    config = preset(preset_name, {"total_steps": steps, "dqn": {"learning_starts": 64, "buffer_size": 20_000}, **QUIET})
    with tempfile.TemporaryDirectory() as run_dir:
        result = train(config, Path(run_dir) / "run", device=device, show_progress=False)
    return {"env_steps_per_s": round(result.env_steps_per_s, 1), "updates_per_s": round(result.updates_per_s, 1)}


def update_latency_ms(baseline: bool, repeats: int = 50) -> tuple[str, float]:
    """(what ran, ms) of one batch-32 update: the plain fp32 NCHW baseline, or the update as the
    trainer runs it on this CPU (channels-last; bf16 autocast where the CPU has AMX)."""
    import torch

    from agent.config import DQNConfig
    from agent.dqn import DQN
    from agent.replay import Batch

    agent = DQN(DQNConfig(), (4, 30, 50), torch.device("cpu"), bf16=False if baseline else None)
    if baseline:
        agent.memory_format = torch.contiguous_format
        agent.online.to(memory_format=torch.contiguous_format)
        agent.target.to(memory_format=torch.contiguous_format)
    name = "fp32_nchw" if baseline else f"{'bf16' if agent.bf16 else 'fp32'}_channels_last"
    rng = np.random.default_rng(0)
    batch = Batch(
        rng.integers(0, 256, (32, 4, 30, 50), dtype=np.uint8), rng.integers(0, 4, 32), rng.random(32, dtype=np.float32),
        np.zeros(32, np.float32), rng.integers(0, 256, (32, 4, 30, 50), dtype=np.uint8),
    )  # fmt: skip
    for _ in range(10):
        agent.update(batch)
    start = time.perf_counter()
    for _ in range(repeats):
        agent.update(batch)
    return name, 1000 * (time.perf_counter() - start) / repeats


def in_fresh_interpreter(run: str, steps: int, device: str) -> dict:
    """One run in its own interpreter, so that nothing an earlier run set up (threads, the
    allocator, warm caches) carries over to it."""
    command = [sys.executable, __file__, "--run", run, "--paper-steps", str(steps), "--device", device]
    return json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout)


def stable_baselines3(steps: int) -> dict:
    from stable_baselines3 import DQN

    from sb3 import gray_stacks, paper_features

    model = DQN(
        "CnnPolicy", gray_stacks(), buffer_size=20_000, learning_starts=64, batch_size=32, gamma=0.99, train_freq=1, gradient_steps=1,
        target_update_interval=1000, exploration_initial_eps=0.2, exploration_final_eps=0.2, learning_rate=2.5e-4,
        policy_kwargs={"features_extractor_class": paper_features(), "net_arch": []}, seed=0, device="cpu",
    )  # fmt: skip
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    seconds = time.perf_counter() - start
    return {"env_steps_per_s": round(steps / seconds, 1), "updates_per_s": round((steps - 64) / seconds, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--paper-steps", type=int, default=1000, help="env steps of each paper-preset and stable-baselines3 run")
    parser.add_argument("--rounds", type=int, default=3, help="alternating paper-preset / stable-baselines3 runs")
    parser.add_argument("--fast-steps", type=int, default=6000)
    parser.add_argument("--no-sb3", action="store_true", help="skip stable-baselines3")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--run", choices=RUNS, help=argparse.SUPPRESS)  # one run, in a child interpreter
    args = parser.parse_args()
    import torch

    from agent.allocator import keep_freed_memory

    torch.set_num_threads(len(os.sched_getaffinity(0)))
    if args.run == "paper":
        print(json.dumps(ours("paper", args.paper_steps, args.device)))
        return
    if args.run is not None:
        if args.run == "sb3-keep-freed-memory":
            keep_freed_memory()
        print(json.dumps(stable_baselines3(args.paper_steps)))
        return

    result: dict = {"bench": "learner_throughput", **describe(), "torch": torch.__version__}
    paper, sb3 = [], []
    for _ in range(args.rounds):
        paper.append(in_fresh_interpreter("paper", args.paper_steps, args.device))
        if not args.no_sb3:
            sb3.append(in_fresh_interpreter("sb3", args.paper_steps, args.device))
    result["paper"] = summary(paper)
    if not args.no_sb3:
        result["sb3_paper_settings"] = summary(sb3)
        result["paper_vs_sb3"] = round(result["paper"]["env_steps_per_s"] / result["sb3_paper_settings"]["env_steps_per_s"], 2)
        result["paper_vs_sb3_each_round"] = [round(a["env_steps_per_s"] / b["env_steps_per_s"], 2) for a, b in zip(paper, sb3)]
        result["sb3_keep_freed_memory"] = in_fresh_interpreter("sb3-keep-freed-memory", args.paper_steps, args.device)
    name, ms = update_latency_ms(baseline=True)  # on the default allocator
    result[f"update_ms_{name}"] = round(ms, 2)
    keep_freed_memory()  # as agent.train does
    name, ms = update_latency_ms(baseline=False)
    result[f"update_ms_{name}"] = round(ms, 2)
    result["fast"] = ours("fast", args.fast_steps, args.device)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
