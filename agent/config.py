"""The learner's configuration and its presets: ``paper``, ``fast`` and ``robust``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from agent.preprocess import ObservationConfig
from robot_bridge.tomlconfig import check, check_positive, from_dict
from sim.config import SimConfig


@dataclass(frozen=True)
class ExplorationConfig:
    """Epsilon-greedy: constant (the paper: 0.2) or linear from ``start`` to ``end``."""

    schedule: Literal["constant", "linear"] = "constant"
    epsilon: float = 0.2
    start: float = 1.0
    end: float = 0.05
    decay_steps: int = 20_000

    def validate(self, path: str) -> None:
        for name in ("epsilon", "start", "end"):
            value = getattr(self, name)
            check(0.0 <= value <= 1.0, f"{path}.{name}", f"must be in [0, 1], got {value}")
        check(self.decay_steps >= 1, f"{path}.decay_steps", f"must be at least 1, got {self.decay_steps}")

    def at(self, step: int) -> float:
        if self.schedule == "constant":
            return self.epsilon
        fraction = min(1.0, step / self.decay_steps)
        return self.start + fraction * (self.end - self.start)


@dataclass(frozen=True)
class BestTargetConfig:
    """The paper's modification: restore the best target network when an evaluation collapses.

    ``best-fraction``: an evaluation collapses when its ``metric`` is below the best so far minus
    ``(1 - ratio) * |best|``, i.e. below ``ratio * best`` for a positive best. ``previous-fraction``
    compares with the previous evaluation instead of the best. ``metric`` is the evaluation's
    score as trained (the paper's choice), its paper score (no progress payment), its metres
    along the road (``progress_m``) or its far steps while driving (``driving_far_fraction``:
    each episode's far fraction where it drives by the bar, 0 where it does not, averaged); the
    best network kept, and best.pt, are the best by it.
    """

    rule: Literal["best-fraction", "previous-fraction"] = "best-fraction"
    ratio: float = 0.3
    restore_online: bool = False
    metric: Literal["score", "paper_score", "progress_m", "driving_far_fraction"] = "score"

    def validate(self, path: str) -> None:
        check(0.0 < self.ratio < 1.0, f"{path}.ratio", f"must be in (0, 1), got {self.ratio}")


@dataclass(frozen=True)
class DQNConfig:
    method: Literal["original", "best-target"] = "best-target"
    gamma: float = 0.99
    n_step: int = 1  # rewards summed over this many steps before bootstrapping (1: the paper's one-step target)
    batch_size: int = 32
    buffer_size: int = 100_000
    learning_starts: int = 10_000  # env steps of collection before the first update
    updates_per_step: float = 1.0  # learning updates per env step (summed over envs)
    target_update_interval: int = 1000  # C, in learning updates
    slow_target_from_step: int = 0  # env steps; from then on C is slow_target_update_interval (0: never)
    slow_target_update_interval: int = 2000
    loss: Literal["squared", "huber"] = "squared"
    reward_scale: float = 0.01  # the learner's Q-values are in units of this times the reward
    double_dqn: bool = False
    optimizer: Literal["adam", "rmsprop", "sgd"] = "adam"
    learning_rate: float = 2.5e-4
    max_grad_norm: float = 10.0  # 0 turns clipping off
    augment_shift_px: int = 0  # each sampled stack shifted by up to this many pixels each way (DrQ); 0: off
    best_target: BestTargetConfig = field(default_factory=BestTargetConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)

    def validate(self, path: str) -> None:
        check(0.0 <= self.gamma <= 1.0, f"{path}.gamma", f"must be in [0, 1], got {self.gamma}")
        check(1 <= self.n_step <= 10, f"{path}.n_step", f"must be in [1, 10], got {self.n_step}")
        check(0 <= self.augment_shift_px <= 8, f"{path}.augment_shift_px", f"must be in [0, 8], got {self.augment_shift_px}")
        check(self.batch_size >= 1, f"{path}.batch_size", f"must be at least 1, got {self.batch_size}")
        check(self.buffer_size >= 100, f"{path}.buffer_size", f"must be at least 100, got {self.buffer_size}")
        check(self.learning_starts >= self.batch_size, f"{path}.learning_starts", "must be at least the batch size")
        for name in ("target_update_interval", "slow_target_update_interval"):
            check(getattr(self, name) >= 1, f"{path}.{name}", f"must be at least 1, got {getattr(self, name)}")
        check_positive(self, path, "updates_per_step", "learning_rate", "reward_scale")
        check_positive(self, path, "slow_target_from_step", "max_grad_norm", zero_ok=True)

    def target_update_interval_at(self, step: int) -> int:
        """C for the updates made at env step ``step``."""
        if self.slow_target_from_step and step >= self.slow_target_from_step:
            return self.slow_target_update_interval
        return self.target_update_interval


@dataclass(frozen=True)
class EvaluationConfig:
    """The paper's test run: every ``interval`` learning updates, ``steps`` steps on its own env.

    ``episode_steps`` cuts its episodes shorter than the simulator's ``max_episode_steps`` (0:
    as long), so that one run meets more starts and, in a randomised world, more conditions;
    ``chance`` below 1 changes only some of the randomised parameters in each episode, as a
    real robot differs from the simulator in a few ways rather than in all at once."""

    interval: int = 5000
    steps: int = 5000
    epsilon: float = 0.0
    seed: int = 12345
    episode_steps: int = 0
    chance: float = 1.0  # each randomised parameter drawn in this share of the episodes that training draws it in

    def validate(self, path: str) -> None:
        check(self.interval >= 1, f"{path}.interval", f"must be at least 1, got {self.interval}")
        check(self.steps >= 1, f"{path}.steps", f"must be at least 1, got {self.steps}")
        check(0.0 <= self.epsilon <= 1.0, f"{path}.epsilon", f"must be in [0, 1], got {self.epsilon}")
        check(self.seed >= 0, f"{path}.seed", f"must be zero or positive, got {self.seed}")
        check(self.episode_steps >= 0, f"{path}.episode_steps", f"must be zero or positive, got {self.episode_steps}")
        check(0.0 <= self.chance <= 1.0, f"{path}.chance", f"must be in [0, 1], got {self.chance}")


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "paper"
    seed: int = 0
    total_steps: int = 500_000  # env steps, summed over envs
    num_envs: int = 1
    max_minutes: float = 0.0  # stop after this much wall time; 0 for no limit
    checkpoint_replay: bool = False  # save the replay buffer with each checkpoint (exact resume)
    randomization_widen_steps: int = 0  # env steps over which sim.randomization's ranges widen from none to full (0: full at once)
    # torch's intra-op threads; 0: one per core the rest of the machine leaves idle when the run
    # starts. The run saves the number it used, so that its resumption computes alike.
    torch_threads: int = 0
    sim: SimConfig = field(default_factory=SimConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    def validate(self, path: str) -> None:
        check(self.seed >= 0, f"{path}.seed", f"must be zero or positive, got {self.seed}")
        check(self.total_steps >= 1, f"{path}.total_steps", f"must be at least 1, got {self.total_steps}")
        check(1 <= self.num_envs <= 256, f"{path}.num_envs", f"must be in [1, 256], got {self.num_envs}")
        check(self.max_minutes >= 0, f"{path}.max_minutes", f"must be zero or positive, got {self.max_minutes}")
        check(self.randomization_widen_steps >= 0, f"{path}.randomization_widen_steps", f"must be zero or positive, got {self.randomization_widen_steps}")
        check(self.torch_threads >= 0, f"{path}.torch_threads", f"must be zero (one per idle core) or positive, got {self.torch_threads}")


def _fast() -> dict[str, Any]:
    return {
        "preset": "fast",
        "total_steps": 300_000,
        "num_envs": 8,
        "sim": {"reward": {"progress_per_m": 100.0}},
        "dqn": {
            "learning_starts": 2000,
            "updates_per_step": 0.25,
            # the target copied often while the robot learns to drive, then seldom (docs/paper.md)
            "target_update_interval": 500,
            "slow_target_from_step": 32_000,
            "slow_target_update_interval": 2000,
            "loss": "huber",
            "double_dqn": True,
            "learning_rate": 5e-4,
            "exploration": {"schedule": "linear", "start": 1.0, "end": 0.2, "decay_steps": 30_000},
        },
        "evaluation": {"interval": 2500, "steps": 5000},
    }


def _robust() -> dict[str, Any]:
    """The fast preset in a randomised world (sim.randomization.ROBUST_RANGES, widening over the
    first 60,000 env steps), each parameter drawn in half of the episodes and left at its
    identity in the others: training then meets worlds changed in a few ways, as a real robot's
    is, and worlds near the clean one, which networks that only ever saw everything changed at
    once could not drive. Half of its episodes on a pool of random roads; paid more for progress
    so that rocking in place never pays as well as driving when the view is hard to read, and
    charged for each step close to a wall, so that the robot keeps a margin that a camera mounted
    a little differently does not use up. Episodes of at most 500 steps, so that a run meets
    four times as many draws of the conditions; every sampled stack shifted by up to 2 pixels
    (DrQ), so that the network does not hang on where exactly the road lies in the image, which
    the camera's mount moves; three-step returns, which carry the cost of a drift towards a wall
    back to the steering that began it. Evaluations draw their worlds as training does, in ten
    500-step episodes, and score them by their far steps while driving
    (``driving_far_fraction``): what a network in a hard world falls short of is far steps, not
    metres, and a network that rocks in place scores nothing by it. One below 0.6 of the best
    restores the best target network."""
    from robot_bridge.tomlconfig import merge
    from sim.randomization import ROBUST_RANGES

    return merge(
        _fast(),
        {
            "preset": "robust",
            "total_steps": 400_000,
            "randomization_widen_steps": 60_000,
            "sim": {
                "max_episode_steps": 500,
                "reward": {"progress_per_m": 200.0, "otherwise": -10.0},
                "randomization": {**ROBUST_RANGES, "chance": 0.5},
                "track": {"random_fraction": 0.5},
            },
            "dqn": {"n_step": 3, "augment_shift_px": 2, "best_target": {"ratio": 0.6, "metric": "driving_far_fraction"}},
            "evaluation": {"episode_steps": 500},
        },
    )


PRESETS: dict[str, dict[str, Any]] = {"paper": {"preset": "paper"}, "fast": _fast(), "robust": _robust()}


def preset(name: str, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """A preset with ``overrides`` (nested, as from a TOML file) applied on top."""
    from robot_bridge.tomlconfig import ConfigError, merge

    if name not in PRESETS:
        raise ConfigError(f"preset: unknown preset {name!r} (known: {', '.join(PRESETS)})")
    return from_dict(TrainConfig, merge(PRESETS[name], overrides or {}))
