"""The robot side in closed loop: ``models/robust.onnx`` (``dqnbot run``, its own process) driving
the SITL robot (the bridge's own drivers on a simulated robot, in this process) over loopback
zenoh for ``--decisions`` control periods in real time, scored from the wire as ``dqnbot
score`` scores it; beside it, ``dqnbot eval``'s in-process score of the same model in the same
world (the SITL world as the robot meets it: its capture size, its limits) for as many steps.

Timing is the bridge's own, p50 and p99 in ms: the camera frame's age when it is published,
when the runtime decided on it and when its duty cycle was set (capture stamp to PWM), and the
jitter of the sensing period. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

ROOT = Path(__file__).parent.parent


def free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(ROOT / "models" / "robust.onnx"))
    parser.add_argument("--world", help="a SITL world file (default: the paper's figure-8)")
    parser.add_argument("--robot", help="robot.toml (default: docs/hardware.md's robot)")
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from agent.evaluation import evaluate
    from agent.runtime import OnnxPolicy
    from agent.wire_score import WireScorer
    from robot_bridge.config import RobotConfig
    from robot_bridge.session import SessionOptions, open_session
    from robot_bridge.tomlconfig import load_toml
    from sim.env import RoadEnv
    from sim.sitl.bridge import SitlBridge
    from sim.sitl.config import load_world, world_for_robot
    from sim.track import build_track

    robot = load_toml(RobotConfig, args.robot) if args.robot else RobotConfig()
    world = load_world(args.world)
    endpoint = free_endpoint()
    stop = threading.Event()
    with open_session(SessionOptions(listen=(endpoint,))) as session, SitlBridge(session, SessionOptions().keys, robot, world, status_every_s=0) as node:
        bridge = threading.Thread(target=node.run, kwargs={"should_stop": stop.is_set})
        bridge.start()
        runtime = subprocess.Popen([sys.executable, "-m", "agent.cli", "run", "--model", args.model, "--connect", endpoint, "--status-every", "0"],
                                   cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            with open_session(SessionOptions(connect=(endpoint,))) as scoring:
                scorer = WireScorer(scoring, SessionOptions().keys, world.sim.reward, build_track(world.sim.track).length)
                with scorer:
                    wire = scorer.run(args.decisions, timeout_s=20).metrics
        finally:
            runtime.terminate()
            runtime.wait(20)
            stop.set()
            bridge.join()
        timing = node.bridge.timing.summary()
        physics = {"ticks": node.robot.physics_ticks, "overruns": node.robot.physics_overruns, "collisions": node.robot.collisions}
    in_process = evaluate(RoadEnv(world_for_robot(world.sim, robot)), OnnxPolicy(args.model), args.decisions, seed=args.seed)
    sitl, direct = wire.as_dict(), in_process.as_dict()
    print(json.dumps({
        "bench": "sitl", "model": Path(args.model).name, "world": args.world or "figure-8", "decisions": args.decisions,
        "sitl": {k: sitl[k] for k in ("far_fraction", "collisions_per_1000", "progress_m", "backward_fraction")},
        "in_process": {k: direct[k] for k in ("far_fraction", "collisions_per_1000", "progress_m", "backward_fraction")},
        "progress_ratio": round(sitl["progress_m"] / direct["progress_m"], 3) if direct["progress_m"] else None,
        "frame_age_ms": {k: timing[k] for k in ("publish", "decision", "duty") if k in timing}, "period_jitter_ms": timing.get("jitter"),
        "physics": physics, "machine": describe(),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
