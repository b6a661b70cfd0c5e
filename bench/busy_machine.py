"""Training on a busy machine: the fast preset's env steps/s alone and beside one CPU-bound
process (a Python busy loop, as another user's job), with torch's intra-op threads as the
trainer picks them (``auto``: one per idle core, ``agent.train.idle_cores``), one per core, or
one, and with one per core and OpenMP's idle threads sleeping (``OMP_WAIT_POLICY=PASSIVE``)
instead of spinning. Each run is a fresh interpreter training ``--steps`` env steps without
evaluations. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

ROOT = Path(__file__).parent.parent
TRAIN = """
import json, sys, tempfile
from pathlib import Path
from agent.config import preset
from agent.train import train
config = preset("fast", {"total_steps": int(sys.argv[1]), "evaluation": {"interval": 10**9}})
with tempfile.TemporaryDirectory() as run_dir:
    result = train(config, Path(run_dir) / "run", device="cpu", show_progress=False)
print(json.dumps({"env_steps_per_s": round(result.env_steps_per_s, 1)}))
"""


def one(steps: int, threads: int | None, passive: bool, busy: bool) -> float:
    env = {**os.environ}
    env.pop("OMP_WAIT_POLICY", None)
    if threads is not None:
        env["DQNBOT_TORCH_THREADS"] = str(threads)
    if passive:
        env["OMP_WAIT_POLICY"] = "PASSIVE"
    neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    if neighbour is not None:
        time.sleep(1.0)  # running before the training looks at the machine
    try:
        out = subprocess.run([sys.executable, "-c", TRAIN, str(steps)], cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout
    finally:
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()
    return json.loads(out.strip().splitlines()[-1])["env_steps_per_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=8000)
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    result = {"bench": "busy_machine", "steps": args.steps}
    for busy in (False, True):
        for threads, passive in ((None, False), (cores, False), (1, False), (cores, True)):
            name = f"{'busy' if busy else 'alone'}_threads_{threads or 'auto'}" + ("_passive" if passive else "")
            result[name] = one(args.steps, threads, passive, busy)
    print(json.dumps({**result, "machine": describe()}))


if __name__ == "__main__":
    main()
