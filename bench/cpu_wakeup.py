"""How this machine's CPU treats short bursts of work: the figure behind the lockstep and
runtime latencies.

Times one simulator step (``RoadEnv.step_twist``, about 30 numpy and cv2 calls): back to
back; right after sleeping ``--pause`` seconds; right after busy-waiting as long instead;
right after a byte from another process arrives on a pipe (one every ``--pause``), waited for
by blocking as a node does, or by polling without ever blocking; and back to back while
another process keeps a second core busy. On a quiet physical machine the medians are close;
on a virtual machine, a vCPU that halts or takes an interrupt can come back with its caches
and predictors cold, and the step after it runs slower. ``cpus_awake`` repeats the sleep and
the blocking wait with idle CPUs polling instead of halting (``--keep-cpus-awake``; needs root).
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpus_kept_awake, describe  # noqa: E402


def step_ms(steps: int, before_each=lambda: None) -> float:
    from sim import RoadEnv

    env = RoadEnv()
    env.reset(seed=0)
    table = env.config.motion.table()
    actions = np.random.default_rng(0).integers(0, len(table), steps)
    times = np.empty(steps)
    for i, action in enumerate(actions):
        before_each()
        linear, angular = table[action]
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step_twist(float(linear), float(angular))
        times[i] = time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    return round(1000 * float(np.median(times[50:])), 4)


def busy_wait(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def pinged(pause: float, blocking: bool):
    """A ``before_each`` that waits for the next byte a child process writes every ``pause`` s."""
    import os

    read_end, write_end = os.pipe()
    child = subprocess.Popen(
        [sys.executable, "-c", f"import os, time\nwhile True:\n    time.sleep({pause})\n    os.write({write_end}, b'x')"],
        pass_fds=(write_end,),
    )  # fmt: skip
    os.close(write_end)
    os.set_blocking(read_end, blocking)

    def wait() -> None:
        while True:
            try:
                if os.read(read_end, 1):
                    return
            except BlockingIOError:
                pass

    def close() -> None:
        child.kill()
        child.wait()
        os.close(read_end)

    return wait, close


def after_message(steps: int, pause: float, blocking: bool) -> float:
    wait, close = pinged(pause, blocking)
    try:
        return step_ms(steps, wait)
    finally:
        close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--pause", type=float, default=0.001, help="seconds between steps (default 0.001)")
    args = parser.parse_args()
    result = {"bench": "cpu_wakeup", **describe(), "steps": args.steps, "pause_s": args.pause}
    result["step_ms_back_to_back"] = step_ms(args.steps)
    result["step_ms_after_sleep"] = step_ms(args.steps, lambda: time.sleep(args.pause))
    result["step_ms_after_busy_wait"] = step_ms(args.steps, lambda: busy_wait(args.pause))
    result["step_ms_after_message_blocking"] = after_message(args.steps, args.pause, blocking=True)
    result["step_ms_after_message_polling"] = after_message(args.steps, args.pause, blocking=False)
    neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.2)
        result["step_ms_beside_a_busy_core"] = step_ms(args.steps)
    finally:
        neighbour.kill()
        neighbour.wait()
    awake = cpus_kept_awake()
    if isinstance(awake, str):
        result["cpus_awake"] = {"unavailable": awake}
    else:
        with awake:
            result["cpus_awake"] = {
                "step_ms_after_sleep": step_ms(args.steps, lambda: time.sleep(args.pause)),
                "step_ms_after_message_blocking": after_message(args.steps, args.pause, blocking=True),
            }
    result["after_sleep_over_back_to_back"] = round(result["step_ms_after_sleep"] / result["step_ms_back_to_back"], 2)
    result["beside_busy_over_back_to_back"] = round(result["step_ms_beside_a_busy_core"] / result["step_ms_back_to_back"], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
