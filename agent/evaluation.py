"""One evaluation (the paper's test run): a fixed number of steps, restarting after each episode.

Torch-free: a policy is any function from a batch of observations to actions, so the same
loop scores a torch network, an ONNX model or a scripted controller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, observation: dict[str, np.ndarray]) -> int: ...


@dataclass(frozen=True)
class EvalMetrics:
    steps: int
    score: float  # reward accumulated over the run, as the learner was paid
    paper_score: float  # the same without any progress payment: the paper's figure
    collisions: int
    collisions_per_1000: float
    far_fraction: float  # fraction of steps with every range sensor reading far
    progress_m: float  # signed metres along the centre line, summed over episodes
    laps: float  # progress over each episode's track length, summed
    backward_fraction: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        return (
            f"score {self.score:.0f} (paper {self.paper_score:.0f}) | collisions/1000 {self.collisions_per_1000:.2f} | "
            f"far {100 * self.far_fraction:.1f}% | progress {self.progress_m:.1f} m ({self.laps:.2f} laps)"
        )


def evaluate(env, policy: Policy, steps: int, seed: int | None = None, progress: Callable[[int], None] | None = None) -> EvalMetrics:
    """Run ``policy`` on ``env`` (a RoadEnv, or one with the same info keys) for ``steps`` steps."""
    observation, _ = env.reset(seed=seed)
    policy.reset()
    score = paper_score = collisions = far = backward = 0
    progress_m = laps = 0.0
    for step in range(steps):
        action = policy(observation)
        observation, reward, terminated, truncated, info = env.step(action)
        score += reward
        paper_score += info["paper_reward"]
        collisions += bool(info["collision"])
        far += bool(info["far"])
        backward += action == 3
        progress_m += info["progress_delta"]
        laps += info["progress_delta"] / env.unwrapped.track_length  # roads may change between episodes
        if terminated or truncated:
            observation, _ = env.reset()
            policy.reset()
        if progress is not None:
            progress(step)
    return EvalMetrics(
        steps=steps,
        score=float(score),
        paper_score=float(paper_score),
        collisions=int(collisions),
        collisions_per_1000=1000.0 * collisions / steps,
        far_fraction=far / steps,
        progress_m=float(progress_m),
        laps=float(laps),
        backward_fraction=backward / steps,
    )
