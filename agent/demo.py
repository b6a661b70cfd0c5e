"""``make demo``: the whole pipeline on the built-in defaults, end to end.

Train the fast preset until its first evaluation that meets the driving bar (at most
``--minutes``), export the best network to ONNX, start the simulator as a real-time robot node
and the torch-free runtime as separate processes talking zenoh on loopback, score the drive
from the wire, and draw the path. It ends by saying whether the policy has learnt to drive.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from agent.cli import at_least, positive
from agent.cli import main as dqnbot


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _step(argv: list[str]) -> None:
    print(f"\n$ dqnbot {' '.join(argv)}", flush=True)
    status = dqnbot(argv)
    if status:
        sys.exit(status)


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m agent.demo", description=__doc__)
    parser.add_argument("--minutes", type=positive, default=10.0, help="at most this much training, if no evaluation meets the driving bar sooner (default 10)")
    parser.add_argument("--steps", type=at_least(1), default=1000, help="control steps to drive and score over the wire (default 1000)")
    parser.add_argument("--speedup", type=positive, default=5.0, help="run the real-time simulator this much faster than real time")
    parser.add_argument("--out", default="runs/demo", help="folder for the run, the model and the pictures (default runs/demo)")
    args = parser.parse_args()
    out = Path(args.out)
    run = out / "train"

    _step(["sim-view", "--out", str(out / "world.png")])
    if (run / "checkpoint.pt").exists():
        print(f"\n{run} already trained: using it (delete it to train again)")
    else:
        print(f"\ntraining until the policy drives by the bar, at most {args.minutes:g} minutes", flush=True)
        _step(["train", "--preset", "fast", "--minutes", str(args.minutes), "--until-driving", "--out", str(run)])
    _step(["export", str(run), "-o", str(out / "policy.onnx")])

    endpoint = _free_endpoint()
    python = [sys.executable, "-m", "agent.cli"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    print(f"\n$ dqnbot sim --realtime --speedup {args.speedup} --listen {endpoint} &\n$ dqnbot run --model {out / 'policy.onnx'} --connect {endpoint} &", flush=True)
    sim = subprocess.Popen([*python, "sim", "--realtime", "--speedup", str(args.speedup), "--listen", endpoint, "--seed", "0", "--status-every", "0"], env=env)
    runtime = subprocess.Popen([*python, "run", "--model", str(out / "policy.onnx"), "--connect", endpoint, "--status-every", "10", "--timeout", "120"], env=env)
    try:
        time.sleep(2.0)
        _step(["score", "--connect", endpoint, "--steps", str(args.steps), "--path-png", str(out / "path.png")])
        _step(["eval", str(out / "policy.onnx"), "--steps", str(args.steps)])
    finally:
        for process in (runtime, sim):
            process.terminate()
        for process in (runtime, sim):
            process.wait(20)
    print(f"\nthe map: {out / 'world.png'}; the drive over zenoh: {out / 'path.png'}; the policy: {out / 'policy.onnx'}")
    print(verdict(run))
    return 0


def verdict(run: Path) -> str:
    """The demo's last line: whether the trained policy has learnt to drive, and if not, what to do."""
    import csv

    from agent.cli import busy_load
    from agent.evaluation import drives

    rows = []
    if (run / "evals.csv").exists():
        with open(run / "evals.csv") as f:
            rows = list(csv.DictReader(f))
    if any(drives(row) for row in rows):
        return "the policy has learnt to drive: an evaluation met the driving bar"
    load, cores = busy_load()
    why = (f"this machine was busy (load average {load:.1f} on {cores} cores), so training ran slower than it does alone"
           if load is not None else "its training budget ran out first")  # fmt: skip
    return (f"the policy has NOT learnt to drive yet: no evaluation met the driving bar; {why}. Run make demo again on a quiet "
            f"machine, or train on: dqnbot train --resume --out {run} --minutes 10")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
