"""One evaluation (the paper's test run): a fixed number of steps, restarting after each episode.

Torch-free: a policy is any function from a batch of observations to actions, so the same
loop scores a torch network, an ONNX model or a scripted controller.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np


# What "drives" means for one evaluation: the robustness suite, the learning benches and the
# comparison of methods all judge by it.
BAR = {"progress_m": 50.0, "far_fraction": 0.90, "collisions_per_1000": 2.0}
BAR_STEPS = 5000  # the paper's evaluation, over which the bar's 50 m are driven


def bar_progress_m(steps: int, bar_steps: int = BAR_STEPS) -> float:
    """The bar's metres for a drive of ``steps`` steps: its 50 m in ``bar_steps``, in proportion."""
    return BAR["progress_m"] * steps / bar_steps


def drives(evaluation, progress_m: float = BAR["progress_m"]) -> bool:
    """Whether an evaluation (its EvalMetrics, or its row of evals.csv) meets the driving bar:
    at least ``progress_m`` (50 m) along the road, at least 90 % far steps, at most 2 collisions
    per 1,000 steps."""
    value = evaluation.__getitem__ if isinstance(evaluation, Mapping) else evaluation.__getattribute__
    return (
        float(value("progress_m")) >= progress_m
        and float(value("far_fraction")) >= BAR["far_fraction"]
        and float(value("collisions_per_1000")) <= BAR["collisions_per_1000"]
    )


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
    # each episode's far fraction where it drives by the bar's progress rate and collisions, 0
    # where it does not, averaged over episodes: the bar's far steps, counted only while driving
    driving_far_fraction: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def drives(self) -> bool:
        """Whether this drive meets the driving bar, its 50 m in 5,000 steps in proportion to its steps."""
        return drives(self, bar_progress_m(self.steps))

    def summary(self) -> str:
        bar = f"{bar_progress_m(self.steps):.0f} m, {100 * BAR['far_fraction']:.0f} % far, at most {BAR['collisions_per_1000']:.0f} collisions/1000"
        return (
            f"score {self.score:.0f} (paper {self.paper_score:.0f}) | collisions/1000 {self.collisions_per_1000:.2f} | "
            f"far {100 * self.far_fraction:.1f}% | progress {self.progress_m:.1f} m ({self.laps:.2f} laps) | "
            + ("drives (meets the bar: " if self.drives() else "does NOT drive (below the bar: ") + f"{bar})"
        )


class Tally:
    """One drive's steps summed into EvalMetrics: what each step adds, said once for the
    evaluation in-process and the scorer on the wire alike."""

    def __init__(self) -> None:
        self.steps = self.collisions = self.far = self.backward = 0
        self.score = self.paper_score = self.progress_m = self.laps = 0.0
        self.episodes, self.driving_far = 0, 0.0  # episodes ended, and the sum of their driving far fractions
        self._episode_start = (0, 0, 0, 0.0)  # steps, collisions, far steps and progress when the episode began

    def _episode_driving_far(self) -> float | None:
        """The episode since the last ``end_episode``: its far fraction if it drives, else 0 (None if empty)."""
        steps, collisions, far, progress_m = (now - then for now, then in zip(
            (self.steps, self.collisions, self.far, self.progress_m), self._episode_start))  # fmt: skip
        if steps == 0:
            return None
        driving = progress_m >= bar_progress_m(steps) and 1000.0 * collisions / steps <= BAR["collisions_per_1000"]
        return far / steps if driving else 0.0

    def end_episode(self) -> None:
        value = self._episode_driving_far()
        if value is not None:
            self.episodes += 1
            self.driving_far += value
        self._episode_start = (self.steps, self.collisions, self.far, self.progress_m)

    def add(self, reward: float, info: Mapping, track_length: float | None) -> None:
        """A step: its reward and the env's info (``paper_reward``, ``collision``, ``far``,
        ``backward``, ``progress_delta``); ``track_length`` None counts no laps."""
        self.steps += 1
        self.score += float(reward)
        self.paper_score += float(info["paper_reward"])
        self.collisions += bool(info["collision"])
        self.far += bool(info["far"])
        self.backward += bool(info["backward"])
        self.progress_m += float(info["progress_delta"])
        if track_length:
            self.laps += float(info["progress_delta"]) / track_length  # roads may change between episodes

    def metrics(self) -> EvalMetrics:
        """The drive so far; an episode still running counts as one."""
        steps = max(self.steps, 1)
        open_episode = self._episode_driving_far()
        episodes = self.episodes + (open_episode is not None)
        driving_far = self.driving_far + (open_episode or 0.0)
        return EvalMetrics(
            steps=self.steps, score=self.score, paper_score=self.paper_score, collisions=self.collisions,
            collisions_per_1000=1000.0 * self.collisions / steps, far_fraction=self.far / steps, progress_m=self.progress_m,
            laps=self.laps, backward_fraction=self.backward / steps, driving_far_fraction=driving_far / max(episodes, 1),
        )  # fmt: skip


def evaluate(env, policy: Policy, steps: int, seed: int | None = None, progress: Callable[[int], None] | None = None,
             on_step: Callable[[dict], None] | None = None, episodes: int | None = None) -> EvalMetrics:  # fmt: skip
    """Run ``policy`` on ``env`` (a RoadEnv, or one with the same info keys) for ``steps`` steps,
    or until ``episodes`` episodes have ended (the env then left as the last one ended).

    ``on_step(info)`` sees every step's info, and the info of each reset (a path, a recording)."""
    observation, info = env.reset(seed=seed)
    policy.reset()
    if on_step is not None:
        on_step(info)
    tally, ended = Tally(), 0
    for step in range(steps):
        action = policy(observation)
        observation, reward, terminated, truncated, info = env.step(action)
        tally.add(reward, info, env.unwrapped.track_length)
        if on_step is not None:
            on_step(info)
        if terminated or truncated:
            tally.end_episode()
            ended += 1
            if episodes is not None and ended >= episodes:
                break
            observation, info = env.reset()
            policy.reset()
            if on_step is not None:
                on_step(info)
        if progress is not None:
            progress(step)
    return tally.metrics()
