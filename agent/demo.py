"""``make demo``: the main job end to end on the built-in defaults."""

from __future__ import annotations

import sys

from agent.cli import main as dqnbot


def main() -> int:
    steps = [
        ["sim-view", "--out", "runs/demo/world.png"],
        ["eval", "--policy", "scripted", "--steps", "5000"],
    ]
    for argv in steps:
        print(f"$ dqnbot {' '.join(argv)}", flush=True)
        status = dqnbot(argv)
        if status:
            return status
    return 0


if __name__ == "__main__":
    sys.exit(main())
