"""The paper's modification as a rule on evaluation scores: keep the best, restore on collapse."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from agent.config import BestTargetConfig

Decision = Literal["new-best", "keep", "restore"]


def collapse_threshold(reference: float, ratio: float) -> float:
    """Scores below this have collapsed: ``ratio * reference`` when positive, and as far below a
    negative reference as ``ratio`` allows (``reference - (1 - ratio) * |reference|``)."""
    return reference - (1.0 - ratio) * abs(reference)


@dataclass
class BestTargetRule:
    config: BestTargetConfig
    best_score: float | None = None
    previous_score: float | None = None

    def decide(self, score: float) -> Decision:
        """What to do after an evaluation that scored ``score``."""
        reference = self.best_score if self.config.rule == "best-fraction" else self.previous_score
        self.previous_score = score
        if self.best_score is None or score > self.best_score:
            self.best_score = score
            return "new-best"
        if reference is not None and score < collapse_threshold(reference, self.config.ratio):
            return "restore"
        return "keep"
