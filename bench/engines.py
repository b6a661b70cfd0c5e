"""The smoke budget of ``dqnbot reproduce`` through both engines: this machine's processes
(``--engine local --jobs N``) and Ray Tune (``--engine ray``, a local cluster of this machine,
one CPU per trial). Prints one JSON line: each engine's wall time, and Ray's overhead per
trial (its extra wall time, times the trials running at once, over the trials).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402


def timed(engine: str, jobs: int, out: Path) -> tuple[float, int]:
    from agent.reproduce import reproduce

    start = time.perf_counter()
    runs = reproduce("smoke", jobs, out, show_progress=False, engine=engine, ray_options={"cpus_per_run": 1} if engine == "ray" else None)
    return time.perf_counter() - start, len(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time on the local engine; the Ray cluster gets as many CPUs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        local_s, runs = timed("local", args.jobs, Path(folder) / "local")
        ray_s, _ = timed("ray", args.jobs, Path(folder) / "ray")
    print(json.dumps({
        "bench": "engines", "budget": "smoke", "runs": runs, "jobs": args.jobs, "local_s": round(local_s, 1), "ray_s": round(ray_s, 1),
        "ray_overhead_per_trial_s": round((ray_s - local_s) * args.jobs / runs, 2), **describe(),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
