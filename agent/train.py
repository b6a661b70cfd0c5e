"""The training loop: batched simulator, epsilon-greedy acting, replay, DQN updates, evaluations.

``train()`` sets up (or resumes) a ``TrainingRun`` and then runs one loop: all envs act in one
forward pass, their transitions go to the replay buffer, learning updates follow at the
configured replay ratio, and every ``evaluation.interval`` updates a test run scores the online
network and the best-target rule runs. The log, the progress bar, the budget, checkpoints and
the randomisation curriculum hang off that loop as callbacks (agent.callbacks).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent.allocator import keep_freed_memory
from agent.callbacks import EVAL_COLUMNS, Budget, Callback, Callbacks, Checkpoints, ProgressBar, ProgressFile, RunLog, WidenRandomization
from agent.checkpoint import TrainingState, find
from agent.config import TrainConfig
from agent.dqn import DQN, resolve_device
from agent.evaluation import evaluate
from agent.policy import TorchPolicy
from agent.preprocess import FrameStack, Preprocessor
from agent.replay import ReplayBuffer
from robot_bridge.errors import UserError
from robot_bridge.scheduling import usable_cores
from robot_bridge.tomlconfig import from_dict, merge, to_dict


class RunExists(UserError):
    """The output folder already holds a run, and --resume was not given."""


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    updates: int
    wall_s: float
    evaluations: list[dict] = field(default_factory=list)
    best_score: float | None = None
    env_steps_per_s: float = 0.0
    updates_per_s: float = 0.0


@dataclass
class TrainingRun:
    """A run's state as ``train()`` steps it and its callbacks see it."""

    config: TrainConfig
    run_dir: Path
    agent: DQN
    envs: Any
    preprocess: Preprocessor
    frames: FrameStack
    buffer: ReplayBuffer
    rng: np.random.Generator
    resumed: bool = False
    step: int = 0
    credit: float = 0.0  # updates owed to the replay ratio
    learn_from: int = 0  # the env step at which updates begin
    epsilon: float = 1.0
    wall_at_start: float = 0.0  # of the earlier sittings of a resumed run
    started: float = field(default_factory=time.perf_counter)
    steps_at_start: int = 0
    updates_at_start: int = 0

    @property
    def wall_s(self) -> float:
        """Wall time of the whole run, over all its sittings."""
        return self.wall_at_start + time.perf_counter() - self.started

    def speed(self) -> tuple[float, float]:
        """(env steps, updates) per second in this sitting."""
        seconds = max(time.perf_counter() - self.started, 1e-9)
        return (self.step - self.steps_at_start) / seconds, (self.agent.updates - self.updates_at_start) / seconds

    def state(self) -> TrainingState:
        return TrainingState(
            config=to_dict(self.config), step=self.step, dqn=self.agent.state_dict(), network=self.agent.online.state_dict(),
            credit=self.credit, wall_s=self.wall_s, frames=self.frames.stack, rng=self.rng.bit_generator.state,
            torch_rng=torch.get_rng_state(), envs=self.envs.get_state() if hasattr(self.envs, "get_state") else None,
        )  # fmt: skip

    def restore(self, state: TrainingState) -> None:
        self.step, self.credit, self.wall_at_start = state.step, state.credit, state.wall_s
        self.steps_at_start = self.step
        self.agent.load_state_dict(state.dqn)
        self.updates_at_start = self.agent.updates
        self.frames.stack[:] = state.frames
        if state.envs is not None and hasattr(self.envs, "set_state"):
            self.envs.set_state(state.envs)
        else:  # an env whose state cannot be saved (a robot over zenoh): start fresh episodes
            observations, _ = self.envs.reset(seed=self.config.seed + self.step)
            self.frames.reset(self.preprocess(observations["camera"]))
        self.rng.bit_generator.state = state.rng
        torch.set_rng_state(state.torch_rng)
        replay_file = self.run_dir / "replay.npz"
        if self.config.checkpoint_replay and replay_file.exists():
            self.buffer.load(replay_file)
        else:  # refill the replay buffer before learning again
            self.buffer.start(self.frames.stack[:, -1])
            self.learn_from = self.step + self.config.dqn.learning_starts


def make_envs(config: TrainConfig):
    from sim import VectorRoadEnv

    return VectorRoadEnv(config.num_envs, config.sim)


def idle_cores(sample_s: float = 0.25) -> int:
    """How many of this process's cores the rest of the machine leaves idle, over ``sample_s``:
    torch's intra-op threads, one per idle core. Its threads spin while they wait for work, so
    one per core on a machine where another process keeps a core busy runs at a third of the
    speed one thread reaches there (bench/busy_machine.py); alone, one per core is fastest."""
    cores = usable_cores()

    def idle_and_total() -> tuple[int, int]:
        with open("/proc/stat") as stat:
            fields = [int(v) for v in stat.readline().split()[1:]]
        return fields[3] + fields[4], sum(fields[:8])  # idle + iowait; user .. steal

    try:
        idle0, total0 = idle_and_total()
        time.sleep(sample_s)
        idle1, total1 = idle_and_total()
    except (OSError, ValueError, IndexError):  # not Linux: every core
        return cores
    idle_share = (idle1 - idle0) / max(1, total1 - total0)  # of the whole machine's CPUs
    idle = idle_share * (os.cpu_count() or cores)
    return max(1, min(cores, round(idle)))


def train(
    config: TrainConfig | None,
    run_dir: str | Path,
    device: str = "auto",
    resume: bool = False,
    show_progress: bool = True,
    envs=None,
    extend: dict | None = None,
    should_stop=lambda: False,
    callbacks: list[Callback] = (),
) -> TrainResult:
    """Train (or, with ``resume``, continue) the run in ``run_dir``.

    ``extend`` changes a resumed run's budget (``total_steps``, ``max_minutes``). ``should_stop``
    ends the run as its budget does, with a checkpoint of that step, which ``resume`` continues;
    so does a callback's ``on_step`` returning False. ``callbacks`` run after the built-in ones."""
    run_dir = Path(run_dir)
    saved = None
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"{run_dir} is a file, not a run folder: choose another --out")
    if resume:
        saved = TrainingState.load(find(run_dir / "checkpoint.pt"))
        config = from_dict(TrainConfig, merge(saved.config, extend or {}))
    elif (run_dir / "checkpoint.pt").exists():
        raise RunExists(f"{run_dir} already holds a run: pass --resume to continue it, or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    threads = int(os.environ.get("DQNBOT_TORCH_THREADS", 0)) or config.torch_threads or idle_cores()
    config = replace(config, torch_threads=threads)  # saved with the run: its resumption computes alike
    torch.set_num_threads(threads)
    keep_freed_memory()

    dqn_cfg, n = config.dqn, config.num_envs
    torch.manual_seed(config.seed)
    preprocess = Preprocessor(config.observation, config.sim.image_shape)
    k = config.observation.frame_stack
    envs = envs if envs is not None else make_envs(config)
    frames = FrameStack(n, k, preprocess.frame_shape)
    buffer = ReplayBuffer(dqn_cfg.buffer_size, n, preprocess.frame_shape, k, seed=config.seed)
    agent = DQN(dqn_cfg, (k, *preprocess.frame_shape), resolve_device(device))
    run = TrainingRun(config, run_dir, agent, envs, preprocess, frames, buffer, np.random.default_rng(config.seed),
                      resumed=saved is not None, learn_from=dqn_cfg.learning_starts)  # fmt: skip
    if saved is None:
        observations, _ = run.envs.reset(seed=config.seed)
        first = preprocess(observations["camera"])
        run.frames.reset(first)
        run.buffer.start(first)
    else:
        run.restore(saved)

    budget = Budget(config.total_steps, config.max_minutes, should_stop)
    log = RunLog(run_dir)
    hooks = [log, ProgressBar(budget, show_progress), ProgressFile(run_dir), Checkpoints(run_dir), budget]
    if config.randomization_widen_steps:
        hooks.insert(0, WidenRandomization(config.randomization_widen_steps))
    hooks = Callbacks(hooks + list(callbacks))
    score = evaluator(config)

    hooks.on_start(run)
    run.started = time.perf_counter()  # this sitting's clock starts at its first step, after the set-up
    finished = False
    try:
        while hooks.on_step(run):
            run.epsilon = dqn_cfg.exploration.at(run.step)
            actions = agent.act(frames.stack, run.epsilon, run.rng)  # act
            observations, rewards, terminated, truncated, infos = envs.step(actions)
            done = terminated | truncated
            current, last = next_frames(preprocess, observations, infos, done)
            buffer.add(actions, rewards, terminated, last, done, current)  # store
            frames.push(current)
            frames.reset(current[done], np.flatnonzero(done))
            run.step += n

            if run.step >= run.learn_from:  # learn
                run.credit += n * dqn_cfg.updates_per_step
                while run.credit >= 1.0:
                    run.credit -= 1.0
                    hooks.on_update(run, agent.update(buffer.sample(dqn_cfg.batch_size, dqn_cfg.n_step, dqn_cfg.gamma), run.step))
                    if agent.updates % config.evaluation.interval == 0:  # evaluate; the best-target rule
                        metrics = score(agent)
                        decision = agent.after_evaluation(getattr(metrics, dqn_cfg.best_target.metric))
                        hooks.on_evaluation(run, evaluation_row(run, metrics, decision, len(log.rows) + 1))
        finished = True
    finally:
        hooks.on_end(run, finished)
    steps_per_s, updates_per_s = run.speed()
    return TrainResult(run_dir, run.step, agent.updates, run.wall_s, log.rows, agent.rule.best_score, steps_per_s, updates_per_s)


def next_frames(preprocess: Preprocessor, observations: dict, infos: dict, done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the frames the envs show now, the frames each transition ended on): an env whose episode
    ended shows its next episode's first frame, and its transition ends on the final frame."""
    current = preprocess(observations["camera"])
    last = current.copy()
    for i in np.flatnonzero(done):
        last[i] = preprocess(infos["final_obs"][i]["camera"][None])[0]
    return current, last


def evaluation_env(config: TrainConfig):
    """The run's evaluation env: the training world, its episodes cut to ``evaluation.episode_steps``
    and its randomised parameters drawn in ``evaluation.chance`` of the episodes that training draws them in."""
    from sim import RoadEnv

    randomization = config.sim.randomization
    randomization = replace(randomization, chance=randomization.chance * config.evaluation.chance)
    episode_steps = config.evaluation.episode_steps or config.sim.max_episode_steps
    return RoadEnv(replace(config.sim, max_episode_steps=episode_steps, randomization=randomization))


def evaluator(config: TrainConfig):
    """A function that scores a DQN's online network as ``dqnbot eval`` would (the run's
    evaluation env, seed and epsilon), on an env built at its first call."""
    env = None

    def score(agent: DQN):
        nonlocal env
        if env is None:
            env = evaluation_env(config)
        policy = TorchPolicy(config, agent.q_values, config.evaluation.epsilon, seed=config.evaluation.seed)
        return evaluate(env, policy, config.evaluation.steps, seed=config.evaluation.seed)

    return score


def evaluation_row(run: TrainingRun, metrics, decision: str, number: int) -> dict:
    """One evaluation as evals.csv records it."""
    return {
        "evaluation": number, "env_steps": run.step, "updates": run.agent.updates, "wall_s": round(run.wall_s, 2),
        **{key: round(value, 4) if isinstance(value, float) else value for key, value in metrics.as_dict().items() if key in EVAL_COLUMNS},
        "epsilon": round(run.config.dqn.exploration.at(run.step), 4), "best_score": run.agent.rule.best_score, "decision": decision,
    }  # fmt: skip
