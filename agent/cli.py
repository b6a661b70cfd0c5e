"""``dqnbot``: one command line for the whole stack; each subcommand imports what it needs.

The subcommands that run on the robot (``run``, ``bridge``, ``bench-runtime``) never import
torch or pymunk, so they work on a ``pip install dqnbot[pi]``.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import math
import os
import re
import signal
import sys
from pathlib import Path

from robot_bridge.errors import UserError
from robot_bridge.scheduling import batch_scheduling, keep_cpus_awake, pin_process, usable_cores


# argparse types: a bad number is refused by argparse itself, with the flag's name and usage.
def at_least(minimum: int):
    """A whole number of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def _real(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def device_name(text: str) -> str:
    """auto, cpu, cuda or cuda:N: the devices the learner supports (checked without importing torch)."""
    if text in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:\d+", text):
        return text
    raise argparse.ArgumentTypeError(f"expected auto, cpu, cuda or cuda:N, got {text!r}")


def positive(text: str) -> float:
    value = _real(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def size_text(size_bytes: int) -> str:
    """A file size as a person reads it: 21.3 kB, 4.20 MB."""
    if size_bytes < 1000:
        return f"{size_bytes} bytes"
    if size_bytes < 1_000_000:
        return f"{size_bytes / 1e3:.1f} kB"
    return f"{size_bytes / 1e6:.2f} MB"


def non_negative(text: str) -> float:
    value = _real(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be zero or positive, got {value}")
    return value


def probability(text: str) -> float:
    value = _real(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


ROBOT_TABLES = {"motors", "ranges", "camera", "safety", "period_s"}  # robot.toml's, which no world has


def read_world(file: str) -> dict:
    """A world file's tables, refusing any that neither a world nor a training run reads: a
    world's settings are its [sim] table, beside a training run's keys or SITL's [sitl]."""
    import dataclasses

    from agent.config import TrainConfig
    from robot_bridge.tomlconfig import ConfigError, read_toml

    data = read_toml(file)
    unknown = sorted(set(data) - {f.name for f in dataclasses.fields(TrainConfig)} - {"sitl"})
    if unknown and ROBOT_TABLES & set(data):
        raise ConfigError(f"{file}: a robot's file ([{'], ['.join(sorted(ROBOT_TABLES & set(data) - {'period_s'}))}]), not a world: give it to --robot")
    if unknown:
        raise ConfigError(f"{file}: {unknown[0]}: not a table of a world file (its settings go in [sim], e.g. [sim.appearance]; docs/config.md)")
    return data


def emit_json(target: str, data) -> None:
    """What ``--json [FILE]`` asks for: one JSON line on stdout ("-", the flag alone), or FILE written."""
    import json

    if target == "-":
        print(json.dumps(data))
        return
    Path(target).write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {target}")


def _sim_config(args: argparse.Namespace):
    from robot_bridge.tomlconfig import from_dict, replace
    from sim.config import SimConfig

    config = from_dict(SimConfig, read_world(args.config).get("sim", {}), "sim") if getattr(args, "config", None) else SimConfig()
    if getattr(args, "track", None):
        from sim.track import track_overrides

        config = replace(config, {"track": track_overrides(args.track)}, "sim")
    if getattr(args, "robot", None):
        config = replace(config, robot_overrides(args.robot), "sim")
    return config


def robot_overrides(file: str) -> dict:
    """The [sim] overrides of robot.toml ``file``'s [drive] (sim.config.drive_overrides)."""
    from robot_bridge.config import RobotConfig
    from robot_bridge.tomlconfig import load_toml
    from sim.config import drive_overrides

    return drive_overrides(load_toml(RobotConfig, file).drive)


def cmd_sim_view(args: argparse.Namespace) -> None:
    from agent.evaluation import evaluate
    from sim import RoadEnv
    from sim.render import save_png, with_camera_view
    from sim.scripted import CentreKeeper

    if args.compare and not Path(args.compare).is_file():
        raise UserError(f"{args.compare}: no such image file")
    env = RoadEnv(_sim_config(args), render_mode="rgb_array")
    if args.pose is not None:
        env.reset(seed=args.seed)
        try:
            observation = env.place(*args.pose)
        except ValueError as error:
            raise UserError(f"--pose: {error}") from None
        steps = 0
    else:  # the scripted driver, until its episode ends
        steps = evaluate(env, CentreKeeper(), args.steps, seed=args.seed, episodes=1).steps
        observation = env.observe()
    world = env.render()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.compare:
        import cv2

        from sim.render import side_by_side

        real = cv2.imread(args.compare, cv2.IMREAD_COLOR)
        if real is None:
            raise UserError(f"{args.compare}: not a readable image")
        h, w = observation["camera"].shape[:2]
        real = cv2.resize(cv2.cvtColor(real, cv2.COLOR_BGR2RGB), (w, h), interpolation=cv2.INTER_AREA)  # as the bridge shrinks it
        save_png(out, with_camera_view(world, side_by_side(real, observation["camera"], zoom=8), zoom=1))
        print(f"wrote {out}: the map, then {args.compare} shrunk to {w}x{h} beside the simulated view from the same pose")
        return
    save_png(out, with_camera_view(world, observation["camera"]))
    print(f"wrote {out}: the {env.config.track.name} map after {steps} steps, and the camera view")


def _pose(text: str) -> tuple[float, float, float]:
    from robot_bridge.snapshot import parse_pose

    try:
        return parse_pose(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _distances(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected metres, or several separated by commas, got {text!r}") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"distances must be positive, got {text!r}")
    return values


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS of inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"a chessboard needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def cmd_calibrate_camera(args: argparse.Namespace) -> None:
    from sim.calibration import calibrate, read_frames, write_calibration

    frames = read_frames(args.source)
    result = calibrate(frames, args.board, args.square_m)
    i = result.intrinsics
    write_calibration(args.out, i, args.name)
    print(
        f"wrote {args.out}: {i.width}x{i.height}, fx {i.fx:.1f} fy {i.fy:.1f} cx {i.cx:.1f} cy {i.cy:.1f} px "
        f"(horizontal field of view {i.hfov_deg:.1f} deg), distortion {', '.join(f'{d:+.3f}' for d in i.distortion)}; "
        f"reprojection error {result.rms_px:.2f} px over {result.frames_used} of {result.frames_seen} frames"
    )


EXPOSURE_CHANGE = 1.15  # fit-world warns where the floor is this much brighter in one frame than in another


def cmd_fit_world(args: argparse.Namespace) -> None:
    import time

    import cv2
    import numpy as np

    import shutil

    from robot_bridge.snapshot import parse_pose
    from robot_bridge.tomlconfig import merge, toml_text
    from sim.fitting import TEXTURE_RMS, apply_fit, fit_world

    frames, poses = [], []
    for image, pose in args.frame:
        try:
            x, y, heading = parse_pose(pose)
        except ValueError as error:
            raise UserError(f"--frame {image} {pose}: {error}") from None
        if not Path(image).is_file():
            raise UserError(f"{image}: no such image file")
        frame = cv2.imread(image, cv2.IMREAD_COLOR)
        if frame is None:
            raise UserError(f"{image}: not a readable image")
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        poses.append((x, y, math.radians(heading)))
    config = _sim_config(args)
    fit_names = None if args.fit is None else () if args.fit == "none" else tuple(name.strip() for name in args.fit.split(","))
    h, w = frames[0].shape[:2]
    frames_text = f"{len(frames)} frame{'s' if len(frames) > 1 else ''} of {w}x{h}"
    print(f"fitting the simulator to {frames_text} (a few seconds a frame)", flush=True)
    started = time.perf_counter()
    fit = fit_world(config, frames, np.array(poses), fit_names)
    camera = config.cameras[0]
    print(f"fitted to {frames_text} in {time.perf_counter() - started:.1f} s ({fit.evaluations} renders of each)")
    if fit.mount:
        print("  camera  " + ", ".join(f"{k} {getattr(camera, k):g} -> {v:g}" for k, v in fit.mount.items()))
    print("  colours " + ", ".join(f"{k} {list(v)} ({100 * fit.shares[k]:.0f} % of the pixels)" for k, v in fit.colours.items()))
    print(f"  the frames' spread about those colours: {fit.rms_before:.1f} levels (RMS) from the configured mount, {fit.rms_after:.1f} from the fitted one")
    print(f"  the floor's gray levels spread {fit.floor_spread:.1f} (RMS): at most [sim.appearance] texture = {fit.floor_spread / TEXTURE_RMS:.0f}, "
          "if that is the floor's pattern and not the camera's noise (not written)")
    print(f"  mean gray {fit.mean_gray:.1f}: [sim.exposure] target_gray, if the camera runs auto exposure")
    grays = [g for g in fit.floor_grays if math.isfinite(g)]
    if grays and max(grays) > EXPOSURE_CHANGE * min(grays):
        print(f"  warning: the floor's mean gray differs between the frames ({', '.join(f'{g:.0f}' for g in fit.floor_grays)}): "
              "was the exposure locked? The colours are means over all of them")  # fmt: skip
    data = read_world(args.config) if args.config else {}
    if args.track:
        from sim.track import track_overrides

        data = merge(data, {"sim": {"track": track_overrides(args.track)}})
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():  # the world it started from, most often: kept, with its comments, beside the fitted one
        kept = out.with_name(out.name + ".bak")
        shutil.copyfile(out, kept)
        print(f"kept the {out} before the fit as {kept}")
    sources = ", ".join(f"{image} at {pose}" for image, pose in args.frame)
    out.write_text(f"# The simulator fitted by dqnbot fit-world to {sources}\n" + toml_text(apply_fit(data, fit)))
    first_image, first_pose = args.frame[0]
    print(f"wrote {out}; compare: dqnbot sim-view --config {out} --compare {first_image} --pose {first_pose} -o compare.png")


def cmd_eval(args: argparse.Namespace) -> None:
    import json

    from agent.evaluation import evaluate
    from agent.progress import progress_bar
    from sim import RoadEnv

    run_seed = 0  # a run's own evaluation seed, for a checkpoint
    if args.target is None:
        from sim.scripted import CentreKeeper, RandomPolicy

        policy = CentreKeeper() if args.policy == "scripted" else RandomPolicy(0 if args.seed is None else args.seed)
        env = RoadEnv(_sim_config(args))
        label = f"{args.policy} policy"
    elif args.target.endswith(".onnx"):
        from agent.runtime import OnnxPolicy

        policy = OnnxPolicy(args.target)
        env = RoadEnv(_sim_config(args))
        label = args.target
    else:
        from agent.policy import TorchPolicy

        policy = TorchPolicy.load(args.target, device=args.device, epsilon=args.epsilon)
        env, label, run_seed = RoadEnv(policy.config.sim), policy.label, policy.config.evaluation.seed
    seed = run_seed if args.seed is None else args.seed
    with progress_bar(total=args.steps, desc=f"evaluating {label}", unit="step", leave=False, disable=not sys.stderr.isatty()) as bar:
        metrics = evaluate(env, policy, args.steps, seed=seed, progress=lambda _: bar.update())
    if args.json != "-":
        print(f"{label}: {metrics.summary()}")
    if args.json:
        emit_json(args.json, metrics.as_dict())


def _train_config(args: argparse.Namespace):
    from agent.config import preset
    from robot_bridge.tomlconfig import read_toml

    overrides = read_world(args.config) if args.config else {}
    overrides.pop("sitl", None)  # a SITL world's robot: nothing a training run simulates
    if args.robot:
        from robot_bridge.tomlconfig import merge

        overrides["sim"] = merge(overrides.get("sim", {}), robot_overrides(args.robot))
    for key, value in (("seed", args.seed), ("total_steps", args.steps), ("max_minutes", args.minutes), ("num_envs", args.envs)):
        if value is not None:
            overrides[key] = value
    if args.method:
        overrides.setdefault("dqn", {})["method"] = args.method
    if args.env == "zenoh":
        if args.envs not in (None, 1):
            raise UserError("--env zenoh drives one robot: drop --envs")
        overrides["num_envs"] = 1
    if args.track:
        from sim.track import track_overrides

        overrides.setdefault("sim", {}).setdefault("track", {}).update(track_overrides(args.track))
    return preset(args.preset or "paper", overrides)


def _zenoh_envs(args: argparse.Namespace, config):
    """The over-zenoh env as a one-env vector env with same-step autoreset, like VectorRoadEnv."""
    import gymnasium as gym

    from robot_bridge.session import SessionOptions
    from sim.remote_env import ZenohRoadEnv

    if config is None:
        raise UserError("--env zenoh cannot --resume: the robot's state is not in the checkpoint")
    options = SessionOptions.from_args(args)
    return gym.vector.SyncVectorEnv([lambda: ZenohRoadEnv(options, config.sim)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def cmd_train(args: argparse.Namespace) -> None:
    from agent.train import train

    out = Path(args.out or f"runs/{args.preset or 'paper'}-{args.method or 'best-target'}-seed{args.seed or 0}")
    extend = {key: value for key, value in (("total_steps", args.steps), ("max_minutes", args.minutes)) if value is not None}
    if args.resume:
        given = (("--preset", args.preset), ("--config", args.config), ("--method", args.method), ("--seed", args.seed), ("--envs", args.envs), ("--track", args.track), ("--robot", args.robot))
        ignored = [flag for flag, value in given if value is not None]
        if ignored:
            raise UserError(f"--resume continues the run as it was configured; drop {', '.join(ignored)} (only --steps and --minutes may change)")
    config = None if args.resume else _train_config(args)
    envs = None
    if args.env == "zenoh":
        envs = _zenoh_envs(args, config)
    stop = _stop_on_signals()
    callbacks = []
    if args.until_driving:
        from agent.callbacks import UntilDriving

        callbacks.append(UntilDriving())
    result = train(config, out, device=args.device, resume=args.resume, show_progress=not args.quiet, envs=envs, extend=extend,
                   should_stop=stop.is_set, callbacks=callbacks)  # fmt: skip
    best = f"{result.best_score:.0f}" if result.best_score is not None else "none yet"
    print(
        f"{out}: {result.env_steps} env steps, {result.updates} updates in {result.wall_s:.0f} s "
        f"({result.env_steps_per_s:.0f} env steps/s, {result.updates_per_s:.1f} updates/s); "
        f"{len(result.evaluations)} evaluations, best score {best}"
    )
    print(f"{out}: {learnt_text(result)}")
    if stop.is_set():
        print(f"dqnbot train: stopped; checkpoint saved at step {result.env_steps}: dqnbot train --resume --out {out} continues it", file=sys.stderr)


def learnt_text(result) -> str:
    """Whether the run has learnt to drive: its first evaluation at the driving bar, or why there is none yet."""
    from agent.evaluation import BAR, drives

    driving = [row for row in result.evaluations if drives(row)]
    if driving:
        first = driving[0]
        return (f"it drives: evaluation {int(first['evaluation'])} met the driving bar ({float(first['progress_m']):.0f} m, "
                f"{100 * float(first['far_fraction']):.0f} % far) after {int(first['env_steps'])} env steps, {float(first['wall_s']):.0f} s; "
                f"{len(driving)} of {len(result.evaluations)} evaluations at the bar")  # fmt: skip
    text = (f"it has NOT learnt to drive yet: no evaluation met the driving bar ({BAR['progress_m']:.0f} m along the road, "
            f"{100 * BAR['far_fraction']:.0f} % far steps, at most {BAR['collisions_per_1000']:.0f} collisions per 1,000 steps)")  # fmt: skip
    if not result.evaluations:
        text += ", and none was made: the run stopped before its first evaluation"
    load, cores = busy_load()
    if load is not None:
        text += (f". This machine was busy (load average {load:.1f} on {cores} cores): training ran at {result.env_steps_per_s:.0f} "
                 "env steps/s, a share of what it reaches alone (docs/benchmarks.md); train on a quiet machine")  # fmt: skip
    return text + f"; to train on: dqnbot train --resume --out {result.run_dir} --minutes 10"


def busy_load() -> tuple[float | None, int]:
    """The last minute's load average if more than this process's own training kept the cores busy, else None."""
    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except OSError:
        return None, cores
    return (load, cores) if load > cores + 0.75 else (None, cores)


def cmd_sim(args: argparse.Namespace) -> None:
    from robot_bridge.session import SessionOptions, open_session
    from sim.node import SimNode

    options = SessionOptions.from_args(args)
    config = _sim_config(args)
    options.check_camera_images(config.image_shape)
    stop = _stop_on_signals()
    with open_session(options) as session, SimNode(session, options.keys, config, lockstep=not args.realtime, seed=args.seed,
                                                   speedup=args.speedup, status_every_s=args.status_every) as node:  # fmt: skip
        mode = "real-time" if args.realtime else "lockstep"
        print(f"dqnbot sim: {mode} on {', '.join(options.listen + options.connect) or 'default endpoints'}, namespace {options.namespace}", file=sys.stderr, flush=True)
        node.run(max_steps=args.max_steps, should_stop=stop.is_set)


INTERRUPTED = []  # the SIGINT that stopped a command cleanly: it still exits 130, as an interrupted command does


def _stop_on_signals():
    """An event set by the first SIGINT or SIGTERM, for a clean stop; a second one acts at once.
    A command stopped by Ctrl-C (SIGINT) exits 130 once it has stopped; by SIGTERM (a service
    manager's stop), 0."""
    import threading

    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        if signum == signal.SIGINT:
            INTERRUPTED.append(signum)
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    return stop


def cmd_record(args: argparse.Namespace) -> None:
    import time

    from robot_bridge.recording import Recorder
    from robot_bridge.session import SessionOptions, open_session

    options = SessionOptions.from_args(args)
    stop = _stop_on_signals()
    with open_session(options) as session:
        recorder = Recorder(session, options.keys, args.out)
        print(f"dqnbot record: {options.keys.all} -> {args.out} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        deadline = time.monotonic() + args.duration if args.duration else float("inf")
        try:
            while not stop.is_set() and time.monotonic() < deadline:
                recorder.drain(0.1)
        finally:
            recorder.close()
    s = recorder.stats
    on_disk = os.path.getsize(args.out)
    print(f"wrote {args.out}: {s.messages} messages, {size_text(on_disk)} on disk" + (f" ({s.skipped} not CDR, skipped)" if s.skipped else ""))


def cmd_replay(args: argparse.Namespace) -> None:
    from robot_bridge.recording import read_messages, replay
    from robot_bridge.session import SessionOptions, open_session

    messages, closed = read_messages(args.file)
    if not closed:
        print(f"dqnbot replay: {args.file} was not closed (its recorder was killed?): replaying it up to its last complete chunk", file=sys.stderr)
    options = SessionOptions.from_args(args)
    stop = _stop_on_signals()
    remap = (args.from_namespace, options.namespace) if args.from_namespace else None
    with open_session(options) as session:
        sent = replay(session, messages, speed=args.speed, namespace=remap, should_stop=stop.is_set)
    print(f"replayed {sent} messages from {args.file}")


def cmd_export(args: argparse.Namespace) -> None:
    from agent.export import export

    report = export(args.target, args.out, samples=args.samples)
    spec = report.spec
    print(
        f"wrote {report.path} ({size_text(report.path.stat().st_size)}): {spec.preset}/{spec.method} seed {spec.seed}, "
        f"{spec.steps:,} steps, evaluation score {'n/a' if spec.score is None else f'{spec.score:,.0f}'}\n"
        f"verified on {report.samples} simulator observations: onnxruntime vs torch max |dQ| {report.max_abs_diff:.2e}, "
        f"argmax agreement {100 * report.argmax_agreement:.1f}%"
    )


def cmd_run(args: argparse.Namespace) -> None:
    from agent.runtime import NoFrames, OnnxPolicy, Runtime, latency_text
    from robot_bridge.session import SessionOptions, open_session

    policy = OnnxPolicy(args.model, threads=args.threads)
    options = SessionOptions.from_args(args)
    stop = _stop_on_signals()
    with open_session(options) as session, Runtime(session, options.keys, policy, status_every_s=args.status_every) as runtime:
        print(f"dqnbot run: {args.model} driving {options.namespace} every {1000 * policy.spec.period_s:.0f} ms", file=sys.stderr, flush=True)
        try:
            stats = runtime.run(max_steps=args.max_steps, should_stop=stop.is_set, first_frame_timeout_s=args.timeout)
        except NoFrames as error:
            raise UserError(f"{error} (on {options.endpoints_text}, namespace {options.namespace}): is the robot's bridge or simulator running, "
                            "and are --connect and --namespace the robot's?") from None  # fmt: skip
    over = f" over the last {len(stats.latencies_ms):,}" if len(stats.latencies_ms) < stats.decisions else ""
    print(f"dqnbot run: {stats.decisions} decisions, {latency_text(stats.latencies_ms)}{over}, robot stopped")


def cmd_view(args: argparse.Namespace) -> None:
    from agent.view import LiveView
    from robot_bridge.session import SessionOptions, open_session

    options = SessionOptions.from_args(args)
    stop = _stop_on_signals()
    with open_session(options) as session:
        track = None
        if args.track or args.config or any(reply.ok is not None for reply in session.liveliness().get(options.keys.alive("sim"), timeout=1.0)):
            from sim.track import build_track

            track = build_track(_sim_config(args).track)  # a simulator's road (or the one named) is drawn in the 3D panel
        with LiveView(session, options.keys, host=args.host, port=args.port, track=track) as view:
            drawn = f", {track.config.name} track drawn" if track is not None else ""
            print(f"dqnbot view: {options.namespace} on ws://{args.host}:{view.port}{drawn}; in Foxglove: Open connection, "
                  f"Foxglove WebSocket, that address; layout: docs/foxglove-layout.json", file=sys.stderr, flush=True)  # fmt: skip
            while not stop.is_set():
                view.step(0.05)
    print(f"dqnbot view: forwarded {view.forwarded} messages")


def cmd_bench_runtime(args: argparse.Namespace) -> None:
    import json

    from agent.runtime import OnnxPolicy, decision_latency

    print(json.dumps({"bench": "runtime_decision", "model": str(args.model), "threads": args.threads, "repeats": args.repeats,
                      **decision_latency(OnnxPolicy(args.model, threads=args.threads), args.repeats)}))  # fmt: skip


def cmd_robustness(args: argparse.Namespace) -> None:
    from agent import robustness
    from agent.progress import progress_bar

    for target in args.models:
        if not Path(target).exists():
            raise UserError(f"{target}: no such model file or run folder")
    if args.chart:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UserError('--chart needs matplotlib, in the train extra: pip install "dqnbot[train]"') from None
    suite = robustness.suite(args.suite)
    world = _sim_config(args) if args.config or args.track or args.robot else None  # None: the paper's
    with progress_bar(total=len(suite) * len(args.models), desc="robustness", unit="condition", disable=not sys.stderr.isatty()) as bar:
        rows = robustness.run_suite(args.models, suite, args.steps, args.seed, args.workers, progress=bar.update, world=world)
    if args.json != "-":
        if world is not None:
            print(f"each condition on top of the world of {', '.join(filter(None, (args.config, args.track and f'--track {args.track}', args.robot)))}")
        print(robustness.table(rows))
    if args.json:
        emit_json(args.json, robustness.result(rows, world))
    if args.chart:
        robustness.chart(rows, args.chart)
        print(f"wrote {args.chart}")


def cmd_score(args: argparse.Namespace) -> None:
    import json

    from agent.wire_score import WireScorer
    from robot_bridge.session import SessionOptions, open_session
    from sim.track import track_length

    config = _sim_config(args)
    options = SessionOptions.from_args(args)
    with open_session(options) as session, WireScorer(session, options.keys, config.reward, track_length(config.track)) as scorer:
        result = scorer.run(args.steps, timeout_s=args.timeout)
    if args.path_png:
        from agent.plots import draw_path
        from sim.render import base_map, save_png
        from sim.track import build_track

        save_png(args.path_png, draw_path(base_map(build_track(config.track)), build_track(config.track), result.path))
    if args.json != "-":
        print(f"over the wire: {result.metrics.summary()}")
    if args.json:
        emit_json(args.json, result.metrics.as_dict())


def cmd_bridge(args: argparse.Namespace) -> None:
    from robot_bridge.bridge import Bridge
    from robot_bridge.config import RobotConfig
    from robot_bridge.session import SessionOptions, open_session
    from robot_bridge.tomlconfig import load_toml

    config = load_toml(RobotConfig, args.config) if args.config else RobotConfig()
    if args.fake_hardware and args.sitl:
        raise UserError("--fake-hardware and --sitl are two different robots: choose one")
    if (args.camera_source or args.fake_range) and not args.fake_hardware:
        raise UserError("--camera-source and --fake-range go with --fake-hardware")
    if args.world and not args.sitl:
        raise UserError("--world goes with --sitl (the world the simulated robot drives in)")
    world = None
    if args.sitl:
        from sim.sitl import load_world

        world = load_world(args.world)
    if args.check or args.snapshot:
        _look_at_hardware(args, config, world)
        return
    options = SessionOptions.from_args(args)
    options.check_camera_images((config.camera.height, config.camera.width, 3))
    stop = _stop_on_signals()
    if args.sitl:
        from sim.sitl.bridge import SitlBridge

        with open_session(options) as session, SitlBridge(session, options.keys, config, world, status_every_s=args.status_every) as node:
            print(f"dqnbot bridge: {options.namespace} every {1000 * config.period_s:.0f} ms, SITL: a simulated robot under the bridge's drivers", file=sys.stderr, flush=True)
            node.run(max_steps=args.max_steps, should_stop=stop.is_set)
        return
    hardware = _hardware_factory(args, None, [])(config)
    try:
        with open_session(options) as session, Bridge(session, options.keys, config, hardware, status_every_s=args.status_every) as bridge:
            print(f"dqnbot bridge: {options.namespace} every {1000 * config.period_s:.0f} ms", file=sys.stderr, flush=True)
            bridge.run(max_steps=args.max_steps, should_stop=stop.is_set)
    finally:
        hardware.close()


def _hardware_factory(args: argparse.Namespace, world, simulated: list):
    """How ``bridge`` opens its hardware from robot.toml: faked (--fake-hardware), simulated in
    ``world`` (--sitl; each robot appended to ``simulated``, for the caller to close) or real."""
    if args.fake_hardware:
        from robot_bridge.fake import open_fake_hardware

        return lambda config: open_fake_hardware(config, args.camera_source, args.fake_range or (0.30,))
    if world is not None:
        from sim.sitl import open_sitl

        def simulated_hardware(config):
            simulated.append(open_sitl(config, world))
            return simulated[-1].hardware

        return simulated_hardware
    from robot_bridge.bridge import open_hardware

    return open_hardware


def _look_at_hardware(args: argparse.Namespace, config, world) -> None:
    """``bridge --check`` and ``--snapshot``: the hardware (real, fake or simulated) looked at, the motors still."""
    from robot_bridge.bridge import check
    from robot_bridge.drivers import open_camera
    from robot_bridge.fake import fake_camera
    from robot_bridge.snapshot import snapshots

    simulated = []
    hardware_factory = _hardware_factory(args, world, simulated)
    try:
        if args.check:
            if not check(config, hardware_factory):
                raise UserError("hardware check failed")
            return
        if world is not None:  # the simulated camera needs its world: the whole robot
            hardware = hardware_factory(config)
            camera = hardware.camera
        else:
            hardware, camera = None, fake_camera(config.camera, args.camera_source) if args.fake_hardware else open_camera(config.camera)
        try:
            snapshots(camera, config.camera, Path(args.snapshot))
        finally:
            (hardware or camera).close()
    finally:
        for robot in simulated:
            robot.close()


def cmd_estop(args: argparse.Namespace) -> None:
    from robot_bridge.estop import send_estop
    from robot_bridge.session import SessionOptions, open_session

    options = SessionOptions.from_args(args)
    what = "release" if args.release else "stop"
    with open_session(options) as session:
        reached = send_estop(session, options.keys, engage=not args.release, wait_s=args.timeout)
    if not reached:
        raise UserError(f"sent the {what} on {options.keys.estop}, but no robot listened there within {args.timeout:g} s "
                        f"(on {options.endpoints_text}): is the bridge running, and are --connect and --namespace the robot's?")  # fmt: skip
    print(f"dqnbot estop: {options.keys.estop}: " + ("released: the robot obeys cmd_vel again" if args.release else "STOP latched until 'dqnbot estop --release'"))


def cmd_reproduce(args: argparse.Namespace) -> None:
    from agent.reproduce import reproduce

    options = _ray_options(args)
    stop = _stop_for_engine(args.engine)
    runs = reproduce(args.budget, args.jobs, args.out, seeds=tuple(dict.fromkeys(args.seeds)), device=args.device, show_progress=not args.quiet,
                     should_stop=stop.is_set, preset_name=args.preset, methods=tuple(args.methods), engine=args.engine, ray_options=options)  # fmt: skip
    if stop.is_set():
        print("dqnbot reproduce: stopped; each run saved a checkpoint: the same command resumes them", file=sys.stderr)
        return
    print(f"{args.out}: {len(runs)} runs done; draw them with: dqnbot plot {args.out} -o {args.out}/figure6.png")


def cmd_sweep(args: argparse.Namespace) -> None:
    from agent.sweep import sweep

    options = _ray_options(args)
    stop = _stop_for_engine(args.engine)
    runs = sweep(args.file, args.out, engine=args.engine, jobs=args.jobs, device=args.device, show_progress=not args.quiet,
                 should_stop=stop.is_set, ray_options=options)  # fmt: skip
    if stop.is_set():
        print("dqnbot sweep: stopped; each run saved a checkpoint: the same command resumes them", file=sys.stderr)
        return
    print(f"{args.out}: {len(runs)} runs done; compare them with: dqnbot plot {args.out} -o {args.out}/sweep.png")


def cmd_plot(args: argparse.Namespace) -> None:
    import numpy as np

    from agent import plots

    if not 0 < args.ratio < 1:
        raise UserError(f"--ratio must be between 0 and 1, got {args.ratio}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.trajectory:
        from agent.evaluation import evaluate
        from agent.policy import TorchPolicy
        from sim import RoadEnv

        policy = TorchPolicy.load(args.runs, epsilon=0.0)
        env, label = RoadEnv(policy.config.sim), policy.label
        path = []
        seed = policy.config.evaluation.seed if args.seed is None else args.seed
        metrics = evaluate(env, policy, args.steps, seed=seed, on_step=lambda info: path.append(info["pose"]))
        plots.plot_trajectory(env.sim.track, np.array(path), out, f"{args.steps} steps, paper score {metrics.paper_score:.0f}")
        print(f"{label}: {args.steps} steps, paper score {metrics.paper_score:.0f}")
    else:
        runs = plots.load_runs(args.runs)
        if not runs:
            raise UserError(f"{args.runs}: no run folders with evaluations (evals.csv) under it")
        plots.plot_scores(runs, out, max_score=args.max_score, metric=args.metric)
        table = plots.summary(runs, args.max_score, metric=args.metric, ratio=args.ratio)
        paired = [plots.paired_difference(runs, method, "original", args.metric, args.ratio) for method in sorted(runs) if method != "original" and "original" in runs]
        if args.json != "-":
            print(plots.summary_text(table, paired))
        if args.json:
            emit_json(args.json, {"metric": args.metric, "ratio": args.ratio, "methods": table, "paired": paired})
    print(f"wrote {out}")


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """Where many runs run: this machine (--engine local) or Ray (--engine ray)."""
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local (default): dqnbot train processes on this machine, --jobs at a time; ray: one Ray Tune trial per run (docs/cluster.md)")  # fmt: skip
    p.add_argument("--jobs", type=at_least(1), default=2, help="local: runs at a time (default 2)")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda or cuda:N, for every run (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    ray = p.add_argument_group("ray engine")
    ray.add_argument("--address", help="auto or HOST:PORT: a running Ray cluster (default: start one on this machine alone)")
    ray.add_argument("--storage", metavar="URI", help="where trials keep their checkpoints: a path every node sees (NFS) or s3://... (default OUT/.ray)")
    ray.add_argument("--cpus-per-run", type=positive, default=1.0, help="CPUs per trial, and its torch threads (default 1)")
    ray.add_argument("--gpus-per-run", type=non_negative, default=0.0, help="GPUs per trial; above 0 the trial trains with --device cuda (default 0)")
    ray.add_argument("--max-failures", type=at_least(0), default=3, help="times a trial is resumed elsewhere after its node is lost (default 3)")


def _stop_for_engine(engine: str):
    """The local engine stops its runs on the first Ctrl-C; Ray Tune handles Ctrl-C itself
    (the first stops the experiment with its state saved, for the same command to resume)."""
    import threading

    return _stop_on_signals() if engine == "local" else threading.Event()


def _ray_options(args: argparse.Namespace) -> dict | None:
    given = [flag for flag, value in (("--address", args.address), ("--storage", args.storage)) if value is not None]
    if args.engine != "ray":
        if given:
            raise UserError(f"{' and '.join(given)} {'go' if len(given) > 1 else 'goes'} with --engine ray")
        return None
    return {"address": args.address, "storage": args.storage, "cpus_per_run": args.cpus_per_run, "gpus_per_run": args.gpus_per_run,
            "max_failures": args.max_failures}  # fmt: skip


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dqnbot")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dqnbot",
        description="Train a DQN to drive a two-wheeled robot from its camera, in simulation, and run it on a real robot. "
        "Exit codes: 0 done, 1 a system error (a file, the disk), 2 a mistake in the command or its input, 130 interrupted (Ctrl-C).",
    )
    parser.add_argument("--version", action="version", version=f"dqnbot {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, description: str | None = None) -> argparse.ArgumentParser:
        """A subcommand whose --help opens with what it does: its longer description, or its one-line help."""
        return sub.add_parser(name, help=help, description=description or f"{help[0].upper()}{help[1:]}.")

    from robot_bridge.session import add_session_arguments

    def sim_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", metavar="FILE.toml", help="simulator settings: a [sim] table (see docs/config.md)")
        p.add_argument("--track", help="figure8 (the paper's), oval, random (a new random road every episode) or random:SEED (that road)")
        p.add_argument("--robot", metavar="robot.toml", help="the robot's limits (speeds, acceleration, wheel base) from the bridge's robot.toml")

    p = command("sim-view", help="write a PNG of the world, the robot, its rays and its camera view")
    sim_options(p)
    p.add_argument("--seed", type=at_least(0), default=0, help="restart position seed (default 0)")
    p.add_argument("--steps", type=at_least(0), default=15, help="drive the scripted policy this many steps first (default 15)")
    p.add_argument("--out", "-o", default="sim-view.png", help="PNG to write (default sim-view.png)")
    p.add_argument("--pose", type=_pose, metavar="X,Y,HEADING", help="put the robot here instead (metres from the arena's corner, degrees from +x)")
    p.add_argument("--compare", metavar="REAL.png", help="a frame from the robot's camera, shown shrunk as the bridge shrinks it beside the simulated view")
    p.set_defaults(func=cmd_sim_view)

    p = command(
        "calibrate-camera",
        help="find a camera's intrinsics from chessboard views and write a CameraInfo YAML for the simulator",
        description="OpenCV's chessboard calibration over a folder of images, a video or an MCAP recording of "
        "the robot's camera (use frames at the capture resolution, not the 50x30 the bridge sends). Writes the "
        "sensor_msgs/CameraInfo YAML that a [[sim.cameras]] table names with calibration = \"FILE\".",
    )
    p.add_argument("source", help="a folder of images, a video file, or an .mcap recording")
    p.add_argument("--board", type=_board, default=(9, 6), metavar="COLSxROWS", help="inner corners of the chessboard (default 9x6)")
    p.add_argument("--square-m", type=positive, default=0.025, help="side of one square in metres (default 0.025)")
    p.add_argument("--name", default="front", help="camera_name in the file (default front)")
    p.add_argument("--out", "-o", default="camera.yaml", help="YAML to write (default camera.yaml)")
    p.set_defaults(func=cmd_calibrate_camera)

    p = command(
        "fit-world",
        help="fit the simulator's colours and camera mount to frames from your robot's camera at known poses",
        description="Set the robot on the real track at measured poses and save a frame of its camera at each "
        "(at the capture resolution, not the 50x30 the bridge sends). From the configured world (--config), the fit "
        "moves the camera's mount until the simulator's view from each pose lines up with the frame, and takes "
        "the floor's, line's, walls' (and the robot's body's and what is over the walls') colours from the frames. "
        "Writes the config with the fitted values; everything else in it is kept (its comments are not).",
    )
    p.add_argument("--frame", nargs=2, action="append", required=True, metavar=("IMAGE", "X,Y,HEADING"),
                   help="a frame and the pose it was taken at (metres from the arena's corner, degrees from +x); "
                   "repeat for more frames: six or more from different places, as each pose's errors go into the mount")  # fmt: skip
    p.add_argument("--config", metavar="FILE.toml", help="the world to start from: a [sim] table (default: the paper's)")
    p.add_argument("--track", help="the track the frames show, if not the config's: figure8, oval or random:SEED")
    p.add_argument("--fit", metavar="LIST", help="the camera values to fit, comma-separated, of height, forward, pitch, yaw, roll "
                   "and hfov (an uncalibrated lens's field of view); default height,pitch,yaw,roll and, for a lens without a calibration, "
                   "hfov; none: the colours alone")  # fmt: skip
    p.add_argument("--out", "-o", default="world.toml", help="the world file to write: the --config world with the fit on top (default world.toml; it may be the --config file itself: "
                   "a file it replaces is kept as FILE.bak)")
    p.set_defaults(func=cmd_fit_world)

    p = command(
        "eval",
        help="score a policy over one evaluation (the paper's test run)",
        description="Drive a run's best network, a checkpoint, an exported model or a built-in policy in the simulator "
        "for one evaluation and print its metrics: the score, the paper's score, collisions per 1,000 steps, far steps, "
        "progress along the road and laps of the track.",
    )
    p.add_argument("target", nargs="?", help="a run folder, a checkpoint or an exported .onnx model; without it, --policy")
    sim_options(p)
    p.add_argument("--policy", choices=("scripted", "random"), default="scripted", help="built-in policy when no target is given")
    p.add_argument("--steps", type=at_least(1), default=5000, help="evaluation length in steps (default 5000, the paper's)")
    p.add_argument("--seed", type=at_least(0), default=None, help="evaluation seed (default: a run's own, as in its evals.csv; 0 otherwise)")
    p.add_argument("--epsilon", type=probability, default=None, help="exploration during evaluation (default: the run's setting)")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda or cuda:N, for a checkpoint (default cpu)")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="the metrics as JSON: one line on stdout, or written to FILE")
    p.set_defaults(func=cmd_eval)

    p = command(
        "train",
        help="train a DQN (the paper's preset, the fast one, or the robust one for a real robot)",
        description="Train a DQN in the simulator. Writes evals.csv, config.json, TensorBoard scalars, "
        "checkpoint.pt (each evaluation) and best.pt to the run folder.",
    )
    p.add_argument("--preset", choices=("paper", "fast", "robust"), help="paper (default): the paper's settings; fast: batched envs, tuned to learn in minutes; "
                   "robust: fast in a randomised world, for a policy that drives a real robot (docs/sim-to-real.md)")
    p.add_argument("--method", choices=("original", "best-target"), help="DQN as published, or with the paper's best-target rule (default)")
    p.add_argument("--seed", type=at_least(0), help="seed for everything (default 0)")
    p.add_argument("--steps", type=at_least(1), help="env steps to train, over all envs (default: the preset's)")
    p.add_argument("--minutes", type=non_negative, help="stop after this much wall time (default: no limit; 0 means no limit, as max_minutes = 0 does in a config)")
    p.add_argument("--envs", type=at_least(1), help="robots simulated in parallel (default: the preset's)")
    p.add_argument("--out", "-o", help="run folder (default runs/PRESET-METHOD-seedN)")
    p.add_argument("--config", metavar="FILE.toml", help="overrides on top of the preset (see docs/config.md)")
    p.add_argument("--track", help="figure8 (the paper's), oval, random (a new random road every episode) or random:SEED (that road)")
    p.add_argument("--robot", metavar="robot.toml", help="train with your robot's limits (speeds, acceleration, wheel base) from the bridge's robot.toml")
    p.add_argument("--device", type=device_name, default="auto", help="auto (cuda when available), cpu, cuda or cuda:N")
    p.add_argument("--env", choices=("sim", "zenoh"), default="sim", help="train in-process (sim) or through a robot node over zenoh")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--until-driving", action="store_true", help="stop at the first evaluation that meets the driving bar "
                   "(50 m along the road, 90 %% far steps, at most 2 collisions per 1,000 steps), or at the budget, whichever comes first")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_session_arguments(p)
    p.set_defaults(func=cmd_train)

    from agent.reproduce import DEFAULT_METHODS, METHODS, SEEDS

    p = command("reproduce", help="the paper's comparison: 5 seeds x {original, best-target}, paper preset (or another), in parallel")
    p.add_argument("--budget", choices=("smoke", "short", "medium", "full"), default="short",
                   help="full: the paper's length (about 13 h on 2 cores); short: 60,000 steps a run (about 75 min on 2 cores, paper preset); "
                   "medium: 100,000 steps a run; smoke: seconds")  # fmt: skip
    p.add_argument("--preset", choices=("paper", "fast", "robust"), default="paper", help="the learner compared (default paper)")
    p.add_argument("--methods", nargs="+", choices=tuple(METHODS), default=list(DEFAULT_METHODS), metavar="METHOD",
                   help="original, best-target (the paper's rule, on the score), best-target-progress (the rule on metres along the road); "
                   "default: original best-target")  # fmt: skip
    p.add_argument("--seeds", type=at_least(0), nargs="+", default=list(SEEDS), metavar="SEED",
                   help=f"the seeds each method runs (default {' '.join(map(str, SEEDS))}): a comparison spread over sittings can run a seed's methods side by side")  # fmt: skip
    p.add_argument("--out", "-o", default="runs/repro", help="folder for the runs (default runs/repro)")
    add_engine_arguments(p)
    p.set_defaults(func=cmd_reproduce)

    p = command(
        "sweep",
        help="a grid or random search over config keys, times seeds, on this machine or a Ray cluster",
        description="Train one run per point of the search and seed (SWEEP.toml: preset, seeds, [base] overrides, and [grid] "
        "or [random] over dotted config keys; the format is in agent/sweep.py and docs/cluster.md). Runs go to OUT/<point>/seed<N>; "
        "dqnbot plot OUT compares the points. Stop it at any time; the same command resumes it.",
    )
    p.add_argument("file", metavar="SWEEP.toml")
    p.add_argument("--out", "-o", default="runs/sweep", help="folder for the runs (default runs/sweep)")
    add_engine_arguments(p)
    p.set_defaults(func=cmd_sweep)

    p = command("plot", help="Figure 6 (scores per evaluation by method) or, with --trajectory, Figure 7 (a path)")
    p.add_argument("runs", help="a folder of runs (Figure 6), or one run or checkpoint (--trajectory)")
    p.add_argument("--out", "-o", "--output", dest="out", required=True, metavar="FILE.png", help="PNG to write")
    p.add_argument("--trajectory", action="store_true", help="draw the best network's path during one evaluation")
    p.add_argument("--steps", type=at_least(1), default=5000, help="--trajectory: steps to drive (default 5000)")
    p.add_argument("--seed", type=at_least(0), default=None, help="--trajectory: evaluation seed (default: the run's own)")
    p.add_argument("--max-score", type=positive, default=50000.0, help="the best possible paper score of one evaluation (default 10 x 5000)")
    p.add_argument("--metric", choices=("paper_score", "score", "progress_m"), default="paper_score",
                   help="what the figure shows and collapses are counted by: the paper's score (default), the score as trained, or metres along the road")
    p.add_argument("--ratio", type=positive, default=0.3, help="a collapse is an evaluation below this share of the running best (default 0.3, the paper's)")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="the table and the paired comparisons with original as JSON: one line on stdout, or written to FILE")
    p.set_defaults(func=cmd_plot)

    p = command(
        "export",
        help="export a trained network to ONNX with its metadata, and verify it",
        description="Write the Q-network as ONNX (uint8 frames in, Q-values out, any batch size) with everything the "
        "runtime needs in its metadata, check it with onnx.checker, then compare onnxruntime with torch on simulator "
        "observations and print the difference.",
    )
    p.add_argument("target", help="a run folder (its best.pt) or a checkpoint file")
    p.add_argument("--out", "-o", "--output", dest="out", required=True, metavar="FILE.onnx", help="model file to write, e.g. models/fast.onnx")
    p.add_argument("--samples", type=at_least(1), default=1000, help="simulator observations to verify onnxruntime against torch (default 1000)")
    p.set_defaults(func=cmd_export)

    p = command(
        "robustness",
        help="score models under the conditions a real robot brings: light, lens, mount, motors, latency, floors",
        description="Drive each model (an .onnx file or a run folder) through a named suite of conditions, each "
        "scored by the evaluation of 'dqnbot eval' on the paper's figure-8 with a few things changed, or on the world "
        "of --config (the simulator matched to your robot) with the same things changed. A model drives "
        "under a condition when it goes at least 50 m along the road in 3,000 steps (in proportion for other --steps) with at "
        "least 90 % of steps far from the walls and at most 2 collisions per 1,000 steps. Prints a table; --json and --chart write the results "
        "(docs/sim-to-real.md lists the suite).",
    )
    sim_options(p)
    p.add_argument("models", nargs="+", metavar="MODEL", help="exported .onnx models or run folders, compared side by side")
    p.add_argument("--suite", choices=("standard", "edges", "draws", "tiny"), default="standard",
                   help="standard (42 conditions, docs/sim-to-real.md; default), edges (49 at the edges of the robust preset's ranges and past them), "
                   "draws (30 worlds drawn from the robust preset's ranges, everything changed at once, as in its training) or tiny (3, for a quick check)")
    p.add_argument("--steps", type=at_least(100), default=3000, help="steps per condition (default 3000)")
    p.add_argument("--seed", type=at_least(0), default=0, help="evaluation seed (default 0)")
    p.add_argument("--workers", type=at_least(1), default=1, help="processes scoring conditions in parallel (one per core)")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="every condition's metrics as JSON: one line on stdout, or written to FILE")
    p.add_argument("--chart", metavar="FILE.png", help="write a bar chart of metres per condition (needs matplotlib)")
    p.set_defaults(func=cmd_robustness)

    p = command(
        "sim",
        help="run the simulator as a robot node on zenoh (same keys and messages as the robot)",
        description="The simulator on the wire. Lockstep (default): one control step per cmd_vel, sensors carry "
        "the command's sequence number, episodes start with a query on <ns>/sim/reset. --realtime: runs at 1/T like "
        "the hardware, holds the last command, stops the robot when commands stop coming.",
    )
    sim_options(p)
    add_session_arguments(p)
    p.add_argument("--realtime", action="store_true", help="free-running at 1/T instead of lockstep")
    p.add_argument("--speedup", type=positive, default=1.0, help="real-time mode: run this many times faster than real time")
    p.add_argument("--seed", type=at_least(0), default=None, help="seed of the first episode (later ones continue its generator)")
    p.add_argument("--max-steps", type=at_least(1), default=None, help="exit after this many steps")
    p.add_argument("--status-every", type=non_negative, default=5.0, help="seconds between status lines (0: none)")
    p.set_defaults(func=cmd_sim)

    p = command(
        "run",
        help="drive a robot (simulated or real) with an exported model; no torch needed",
        description="Subscribes camera and scan, decides with onnxruntime on every new frame, publishes cmd_vel. "
        "Stops the robot when frames stop, and on Ctrl-C or SIGTERM. Before a real robot, check the model with "
        "'dqnbot robustness' (docs/sim-to-real.md): models/robust.onnx was trained in a randomised world, models/fast.onnx "
        "in the simulator's one clean world.",
    )
    p.add_argument("--model", required=True, metavar="FILE.onnx", help="a model written by 'dqnbot export', e.g. models/robust.onnx")
    add_session_arguments(p)
    p.add_argument("--threads", type=at_least(1), default=1, help="onnxruntime threads (default 1; 2 decides about 0.1 ms sooner where a core is free)")
    p.add_argument("--max-steps", type=at_least(1), default=None, help="exit after this many decisions")
    p.add_argument("--timeout", type=positive, default=30.0, help="give up when no camera frame has come this many seconds after the start "
                   "(default 30); once frames have come, a robot whose frames stop is stopped until they return")
    p.add_argument("--status-every", type=non_negative, default=1.0, help="seconds between status lines (0: none)")
    p.set_defaults(func=cmd_run)

    p = command(
        "view",
        help="watch a robot live in Foxglove: camera, scan, path, commands and the policy's Q-values",
        description="Listens to a robot's namespace (the simulator's or a real robot's, or 'dqnbot replay' of a recording) and "
        "serves it over Foxglove's WebSocket protocol: the camera and what the policy sees, the range scan, the path from "
        "odometry in a 3D scene (with the track when the source is the simulator), the commanded twist, and each decision's "
        "Q-values, action and latency. Open docs/foxglove-layout.json in Foxglove for panels ready to go.",
    )
    add_session_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds (default 127.0.0.1; 0.0.0.0 for other machines)")
    p.add_argument("--port", type=at_least(0), default=8765, help="WebSocket port (default 8765, Foxglove's; 0: any free port)")
    p.add_argument("--config", metavar="FILE.toml", help="the simulator's [sim] table, for the track to draw")
    p.add_argument("--track", help="the track to draw: figure8, oval or random:SEED (default: the simulator's figure8, when a simulator is alive)")
    p.set_defaults(func=cmd_view)

    p = command(
        "score",
        help="score a robot over the wire: the paper's score from its scan, collision and odom",
        description="Listen to a robot's scan, collision and odom (the simulator's or the real one's) for a number of "
        "control steps and print the paper's metrics for that drive. It only listens: run 'dqnbot run' to drive.",
    )
    sim_options(p)
    add_session_arguments(p)
    p.add_argument("--steps", type=at_least(1), default=5000, help="control steps to score (default 5000)")
    p.add_argument("--timeout", type=positive, default=5.0, help="give up after this many seconds without sensors")
    p.add_argument("--path-png", metavar="FILE.png", help="also draw the robot's path on the map")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="the metrics as JSON: one line on stdout, or written to FILE")
    p.set_defaults(func=cmd_score)

    p = command(
        "bench-runtime",
        help="time one decision (preprocess + inference) of a model on this machine",
        description="Time the runtime's decision (preprocessing and onnxruntime inference) on synthetic camera images, "
        "back to back (p50, p99) and after an idle control period as on a robot (p50); prints one JSON line, in milliseconds.",
    )
    p.add_argument("--model", required=True, metavar="FILE.onnx")
    p.add_argument("--threads", type=at_least(1), default=1, help="onnxruntime threads (default 1)")
    p.add_argument("--repeats", type=at_least(1), default=2000, help="decisions to time (default 2000)")
    p.set_defaults(func=cmd_bench_runtime)

    p = command(
        "bridge",
        help="run the Raspberry Pi robot on zenoh: camera, range sensors, motors (same keys as the sim)",
        description="Publishes camera, scan and collision every period and drives the motors from cmd_vel, "
        "with a command watchdog, an e-stop on <ns>/estop and limits from robot.toml (docs/hardware.md).",
    )
    p.add_argument("--config", metavar="robot.toml", help="pins, buses, geometry and limits (default: docs/hardware.md's wiring)")
    p.add_argument("--check", action="store_true", help="list the hardware found and a few live readings, then exit (motors stay still)")
    p.add_argument("--snapshot", metavar="FOLDER", help="save frames as the camera captures them (not shrunk) into FOLDER, one each "
                   "time you press Enter, for dqnbot calibrate-camera and fit-world; type the pose first to get the fit-world "
                   "command; nothing else runs")  # fmt: skip
    p.add_argument("--fake-hardware", action="store_true", help="try it before you wire it: gpiozero's mock pins (with PWM) for the motors, "
                   "a fake camera and range sensors; the status line shows the duty cycles the motors would get")
    p.add_argument("--camera-source", metavar="VIDEO|FOLDER", help="with --fake-hardware: frames from a video file or a folder of images (default: a synthetic road)")
    p.add_argument("--fake-range", type=_distances, metavar="M[,M...]", help="with --fake-hardware: what every range sensor reads, metres; a list is played one per period (default 0.3)")
    p.add_argument("--sitl", action="store_true", help="software in the loop: the bridge's own drivers drive a simulated robot in a world "
                   "that runs in real time (motors on mock pins, the camera rendered at its capture size, VL53L0X on a simulated "
                   "I2C bus); also publishes the ground truth (odom, progress) that 'dqnbot score' needs")
    p.add_argument("--world", metavar="WORLD.toml", help="with --sitl: the world ([sim] tables, randomisation included) and the simulated "
                   "robot's motors ([sitl]); default: the paper's figure-8 (docs/hardware.md)")
    add_session_arguments(p)
    p.add_argument("--max-steps", type=at_least(1), default=None, help="exit after this many periods")
    p.add_argument("--status-every", type=non_negative, default=5.0, help="seconds between status lines (0: none)")
    p.set_defaults(func=cmd_bridge)

    p = command(
        "estop",
        help="latch a robot's stop (its e-stop), or release it",
        description="Publish true on <ns>/estop: the bridge (or simulator) stops its motors and ignores cmd_vel until released. "
        "Any well-formed Bool true stops it, so 'z_put -k dqnbot/estop -p true' or a ROS 2 std_msgs/Bool does too; only this "
        "command's --release (a CDR Bool false with dqnbot's attachment) releases it (docs/hardware.md).",
    )
    p.add_argument("--release", action="store_true", help="release the stop instead: the robot obeys cmd_vel again")
    p.add_argument("--timeout", type=positive, default=3.0, help="seconds to wait for the robot's subscription (default 3)")
    add_session_arguments(p)
    p.set_defaults(func=cmd_estop)

    p = command(
        "record",
        help="record a robot's namespace to MCAP (ROS 2 profile; Foxglove opens it)",
        description="Write every sample published under the namespace to an MCAP file (ROS 2 profile, CDR messages "
        "with their schemas) until Ctrl-C or --duration. Foxglove Studio and ROS 2 tools open it; 'dqnbot replay' plays it.",
    )
    add_session_arguments(p)
    p.add_argument("--out", "-o", required=True, metavar="FILE.mcap", help="file to write")
    p.add_argument("--duration", type=positive, default=None, help="stop after this many seconds (default: Ctrl-C)")
    p.set_defaults(func=cmd_record)

    p = command("replay", help="publish an MCAP recording again with its original timing")
    p.add_argument("file", metavar="FILE.mcap")
    add_session_arguments(p)
    p.add_argument("--speed", type=positive, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--from-namespace", help="namespace in the recording to move to --namespace")
    p.set_defaults(func=cmd_replay)

    return parser


# Which extra of pyproject.toml brings each optional import, for a message instead of a traceback.
EXTRA_OF_MODULE = {
    "torch": "train", "onnx": "train", "onnxscript": "train", "tensorboard": "train", "matplotlib": "train",
    "gymnasium": "sim", "pymunk": "sim", "shapely": "sim", "gpiozero": "pi", "smbus2": "pi", "foxglove": "view",
}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:  # kill -USR1 PID prints where each thread is, for a process that seems stuck
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    except (AttributeError, ValueError):  # no SIGUSR1 (Windows), or stderr is not a file (called from Python)
        pass
    try:
        if getattr(args, "cpus", None):
            pin_process(args.cpus)
        if getattr(args, "batch_scheduling", False):
            batch_scheduling()
        with keep_cpus_awake() if getattr(args, "keep_cpus_awake", False) else contextlib.nullcontext():  # for the command's length
            args.func(args)
    except UserError as error:
        print(f"dqnbot {args.command}: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:
        extra = EXTRA_OF_MODULE.get((error.name or "").partition(".")[0])
        if extra is None:
            raise
        print(f'dqnbot {args.command} needs the {extra} extra: pip install "dqnbot[{extra}]"', file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of the output went away (| head): stop quietly, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so that nothing fails again flushing at exit
        return 1
    except OSError as error:  # a file that cannot be read or written, a full disk: in the system's words
        print(f"dqnbot {args.command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"dqnbot {args.command}: interrupted", file=sys.stderr)
        return 130
    return 130 if INTERRUPTED else 0


if __name__ == "__main__":
    sys.exit(main())
