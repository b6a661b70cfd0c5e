"""``dqnbot``: one command line for the whole stack; each subcommand imports what it needs.

The subcommands that run on the robot (``run``, ``bridge``, ``bench-runtime``) never import
torch or pymunk, so they work on a ``pip install dqnbot[pi]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class UserError(Exception):
    """A mistake in what the user asked for: printed as one line, exit status 2."""


def _sim_config(args: argparse.Namespace):
    from robot_bridge.tomlconfig import load_toml, replace
    from sim.config import SimConfig

    config = load_toml(SimConfig, args.config, "sim") if getattr(args, "config", None) else SimConfig()
    if getattr(args, "track", None):
        config = replace(config, {"track": {"name": args.track}}, "sim")
    return config


def cmd_sim_view(args: argparse.Namespace) -> None:
    import numpy as np

    from sim import RoadEnv
    from sim.render import base_map, draw_robot, save_png, with_camera_view
    from sim.scripted import CentreKeeper

    env = RoadEnv(_sim_config(args))
    observation, _ = env.reset(seed=args.seed)
    policy = CentreKeeper()
    trail = [env.sim.poses()[0].copy()]
    for _ in range(args.steps):
        observation, _, terminated, truncated, _ = env.step(policy(observation))
        trail.append(env.sim.poses()[0].copy())
        if terminated or truncated:
            break
    world = draw_robot(
        base_map(env.sim.track),
        env.sim.track,
        env.sim.poses()[0],
        env.config.robot.body_radius_m,
        env.sim.range_angles,
        observation["range"],
        env.config.ranges.max_m,
        np.array(trail),
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, with_camera_view(world, observation["camera"]))
    print(f"wrote {out}: the {env.config.track.name} map after {len(trail) - 1} steps, and the camera view")


def cmd_eval(args: argparse.Namespace) -> None:
    import json

    from tqdm import tqdm

    from agent.evaluation import evaluate
    from sim import RoadEnv

    if args.target is None:
        from sim.scripted import CentreKeeper, RandomPolicy

        policy = CentreKeeper() if args.policy == "scripted" else RandomPolicy(args.seed)
        env = RoadEnv(_sim_config(args))
        label = f"{args.policy} policy"
    else:
        from agent.checkpoint import load_policy

        policy, env, label = load_policy(args.target, device=args.device, epsilon=args.epsilon)
    with tqdm(total=args.steps, desc=f"evaluating {label}", unit="step", leave=False, disable=not sys.stderr.isatty()) as bar:
        metrics = evaluate(env, policy, args.steps, seed=args.seed, progress=lambda _: bar.update())
    print(json.dumps(metrics.as_dict()) if args.json else f"{label}: {metrics.summary()}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dqnbot",
        description="Train a DQN to drive a two-wheeled robot from its camera, in simulation, and run it on a real robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def sim_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", metavar="FILE.toml", help="simulator settings: a [sim] table (see docs/config.md)")
        p.add_argument("--track", help="track name: figure8 (the paper's) or oval")

    p = sub.add_parser("sim-view", help="write a PNG of the world, the robot, its rays and its camera view")
    sim_options(p)
    p.add_argument("--seed", type=int, default=0, help="restart position seed (default 0)")
    p.add_argument("--steps", type=int, default=15, help="drive the scripted policy this many steps first (default 15)")
    p.add_argument("--out", "-o", default="sim-view.png", help="PNG to write (default sim-view.png)")
    p.set_defaults(func=cmd_sim_view)

    p = sub.add_parser("eval", help="score a policy over one evaluation (the paper's test run)")
    p.add_argument("target", nargs="?", help="a run folder or checkpoint; without it, --policy")
    sim_options(p)
    p.add_argument("--policy", choices=("scripted", "random"), default="scripted", help="built-in policy when no target is given")
    p.add_argument("--steps", type=int, default=5000, help="evaluation length in steps (default 5000, the paper's)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--epsilon", type=float, default=None, help="exploration during evaluation (default: the run's setting)")
    p.add_argument("--device", default="cpu", help="torch device for a checkpoint (default cpu)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON line")
    p.set_defaults(func=cmd_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from robot_bridge.tomlconfig import ConfigError

    try:
        args.func(args)
    except (UserError, ConfigError) as error:
        print(f"dqnbot {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dqnbot {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
