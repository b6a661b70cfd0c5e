"""Lockstep over zenoh on loopback: steps/s, and p50/p99 of one command-to-sensors round trip.

A ``dqnbot sim`` node in its own process; this process drives it with the over-zenoh env,
on zenoh's default transport and on its low-latency one (``--low-latency``, in
``low_latency``), first with both processes free to run on any CPU, then with both on one
shared core under SCHED_BATCH (``--cpus`` and ``--batch-scheduling``, in ``one_core`` and
``one_core_low_latency``), then free again with idle CPUs polling instead of halting
(``--keep-cpus-awake``, in ``cpus_awake`` and ``cpus_awake_low_latency``; needs root).
Prints one JSON line, with the size of each message on the wire.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpus_kept_awake, describe  # noqa: E402


def lockstep(steps: int, low_latency: bool, cpu: int | None = None, awake: bool = False) -> tuple[dict, dict]:
    """Drive a ``dqnbot sim`` node in its own process for ``steps`` lockstep steps; with ``cpu``,
    both processes run on that CPU only, under SCHED_BATCH; ``awake``: the node is started with
    ``--keep-cpus-awake`` (the caller holds the same request)."""
    from robot_bridge.scheduling import batch_scheduling, pin_process
    from robot_bridge.session import SessionOptions
    from sim.remote_env import RobotNotResponding, ZenohRoadEnv

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    flags = (["--low-latency"] if low_latency else []) + (["--keep-cpus-awake"] if awake else [])
    if cpu is not None:
        all_cpus = frozenset(os.sched_getaffinity(0))
        flags += ["--cpus", str(cpu), "--batch-scheduling"]
        pin_process(frozenset({cpu}))
        batch_scheduling()
    node = subprocess.Popen([sys.executable, "-m", "agent.cli", "sim", "--listen", endpoint, "--status-every", "0", *flags])
    try:
        env = ZenohRoadEnv(SessionOptions(connect=(endpoint,), low_latency=low_latency))
        deadline = time.monotonic() + 30
        while True:
            try:
                observation, info = env.reset(seed=0)
                break
            except RobotNotResponding:
                if time.monotonic() > deadline:
                    raise
        rng = np.random.default_rng(0)
        actions = rng.integers(0, 4, steps)
        round_trips = np.empty(steps)
        start = time.perf_counter()
        for i, action in enumerate(actions):
            t = time.perf_counter()
            _, _, terminated, truncated, info = env.step(int(action))
            round_trips[i] = time.perf_counter() - t
            if terminated or truncated:
                env.reset()
        seconds = time.perf_counter() - start
        env.close()
    finally:
        node.terminate()
        node.wait(10)
        if cpu is not None:
            pin_process(all_cpus)
            batch_scheduling(False)
    figures = {
        "lockstep_steps_per_s": round(steps / seconds, 1),
        "round_trip_ms_p50": round(1000 * float(np.percentile(round_trips, 50)), 3),
        "round_trip_ms_p99": round(1000 * float(np.percentile(round_trips, 99)), 3),
    }
    return figures, observation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()

    from robot_bridge import protocol

    default, observation = lockstep(args.steps, low_latency=False)
    low_latency, _ = lockstep(args.steps, low_latency=True)
    cpu = min(os.sched_getaffinity(0))
    one_core, _ = lockstep(args.steps, low_latency=False, cpu=cpu)
    one_core_low_latency, _ = lockstep(args.steps, low_latency=True, cpu=cpu)
    awake = cpus_kept_awake()
    if isinstance(awake, str):
        cpus_awake = cpus_awake_low_latency = {"unavailable": awake}
    else:
        with awake:
            cpus_awake, _ = lockstep(args.steps, low_latency=False, awake=True)
            cpus_awake_low_latency, _ = lockstep(args.steps, low_latency=True, awake=True)
    sizes = {
        "camera": len(protocol.encode(protocol.CameraFrame(observation["camera"]))[0]),
        "scan": len(protocol.encode(protocol.Scan(observation["range"]))[0]),
        "collision": len(protocol.encode(protocol.Flag(False))[0]),
        "odom": len(protocol.encode(protocol.Odometry(1.0, 1.0, 0.0))[0]),
        "progress": len(protocol.encode(protocol.Number(0.0))[0]),
        "cmd_vel": len(protocol.encode(protocol.Command(0.25, 0.0))[0]),
    }
    print(json.dumps({
        "bench": "zenoh_loop", **describe(), "steps": args.steps, **default, "low_latency": low_latency,
        "one_core": one_core, "one_core_low_latency": one_core_low_latency,
        "cpus_awake": cpus_awake, "cpus_awake_low_latency": cpus_awake_low_latency, "message_bytes": sizes, "bytes_per_step": sum(sizes.values()),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
