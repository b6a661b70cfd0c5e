"""Simulator throughput: single env and batched robots, against gymnasium's CarRacing-v3, and
the same with the robust preset's domain randomisation on.

Prints one JSON line. Every figure is a full step: physics, 8 ranges, camera, reward,
with random actions and restarts after collisions, on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402


def single_env_rate(env, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.action_space.n, steps)
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def batched_rate(num_envs: int, steps: int, seed: int = 0, config=None) -> float:
    from sim import VectorRoadEnv

    env = VectorRoadEnv(num_envs, config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 4, (steps, num_envs))
    start = time.perf_counter()
    for batch in actions:
        env.step(batch)
    return steps * num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=5000, help="single-env steps to time")
    parser.add_argument("--batch", type=int, default=16, help="robots in the batched env")
    parser.add_argument("--carracing-steps", type=int, default=500, help="CarRacing-v3 steps (0 to skip)")
    args = parser.parse_args()
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    import gymnasium as gym

    import sim  # noqa: F401  (registers the envs)

    from robot_bridge.tomlconfig import from_dict
    from sim import RoadEnv, SimConfig
    from sim.randomization import ROBUST_RANGES

    # Best of three runs: the machine's neighbours only ever slow a run down. The clean and the
    # randomised runs take turns, so that a slow spell of the machine falls on both alike.
    randomized = from_dict(SimConfig, {"randomization": ROBUST_RANGES})
    batch_steps = max(1, args.steps // args.batch)
    single_env_rate(RoadEnv(randomized), 10)  # loads (or first compiles) the frames' effects outside the timing
    runs = {"clean": [], "randomized": [], "clean_batched": [], "randomized_batched": []}
    for seed in range(3):
        runs["clean"].append(single_env_rate(gym.make("dqnbot/Figure8-v0").unwrapped, args.steps, seed))
        runs["randomized"].append(single_env_rate(RoadEnv(randomized), args.steps, seed))
        runs["clean_batched"].append(batched_rate(args.batch, batch_steps, seed))
        runs["randomized_batched"].append(batched_rate(args.batch, batch_steps, seed, randomized))
    ours, ours_randomized, batched, batched_randomized = (max(rates) for rates in runs.values())
    result = {
        "bench": "sim_throughput",
        **describe(),
        "single_env_steps_per_s": round(ours, 1),
        f"batched_{args.batch}_robot_steps_per_s": round(batched, 1),
        "randomized_single_env_steps_per_s": round(ours_randomized, 1),
        f"randomized_batched_{args.batch}_robot_steps_per_s": round(batched_randomized, 1),
        "randomized_slowdown_single": round(ours / ours_randomized, 2),
        "randomized_slowdown_batched": round(batched / batched_randomized, 2),
    }
    if args.carracing_steps > 0:
        carracing = single_env_rate(gym.make("CarRacing-v3", continuous=False), args.carracing_steps)
        result["carracing_v3_steps_per_s"] = round(carracing, 1)
        result["single_vs_carracing"] = round(ours / carracing, 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
