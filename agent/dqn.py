"""DQN: the online and target Q-networks, the TD update, and the best-target snapshot.

``method = "original"`` is the DQN of Mnih et al.; ``"best-target"`` adds the paper's rule
(agent.best_target): after each evaluation, the online network that scored best so far is
kept, and when a score collapses, the target network is replaced by it.
"""

from __future__ import annotations

import copy
from contextlib import nullcontext

import numpy as np
import torch
import torch.nn.functional as F

from agent.best_target import BestTargetRule, Decision
from agent.config import DQNConfig
from agent.network import QNetwork
from agent.replay import Batch
from robot_bridge.actions import ACTION_NAMES
from robot_bridge.errors import UserError


def td_targets(rewards, terminals, next_q_target, gamma: float, next_q_online=None, steps=None):
    """y = r for terminal transitions, else r + gamma^steps * Q_target(s', a*) with a* = argmax of
    Q_target (DQN) or of Q_online (Double DQN, when ``next_q_online`` is given); ``steps`` (1 when
    None) counts the env steps from s to s' of an n-step return."""
    if next_q_online is None:
        best_next = next_q_target.max(dim=1).values
    else:
        best_next = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    discount = gamma if steps is None else gamma**steps
    return rewards + discount * (1.0 - terminals) * best_next


def random_shift(frames: torch.Tensor, pad: int) -> torch.Tensor:
    """Each stack of the batch moved by up to ``pad`` pixels up, down, left or right, its edge
    rows and columns repeated (DrQ's augmentation; the torch generator draws the moves)."""
    n, c, h, w = frames.shape
    dy = torch.randint(-pad, pad + 1, (n, 1), device=frames.device)
    dx = torch.randint(-pad, pad + 1, (n, 1), device=frames.device)
    rows = (torch.arange(h, device=frames.device) + dy).clamp_(0, h - 1)
    cols = (torch.arange(w, device=frames.device) + dx).clamp_(0, w - 1)
    # one gather of whole pixels (all their channels) in the channels-last order the learner
    # keeps its batches in: less than two thirds of the time of indexing rows and columns
    source = (rows[:, :, None] * w + cols[:, None, :]).reshape(n, h * w, 1).expand(n, h * w, c)
    pixels = frames.permute(0, 2, 3, 1).reshape(n, h * w, c)
    return pixels.gather(1, source).reshape(n, h, w, c).permute(0, 3, 1, 2)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"unknown torch device {name!r}: expected auto, cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"device {name!r}: the learner runs on cpu or cuda")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for, but torch sees no CUDA GPU")
    return device


def cpu_has_amx() -> bool:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return "amx_bf16" in cpuinfo.read(1 << 16)
    except OSError:
        return False


def learner_precision(device: torch.device) -> tuple[bool, torch.memory_format]:
    """(bf16, memory format) of the learner's arithmetic on ``device``: NHWC convolutions in bf16
    on AMX CPUs, NHWC fp32 on other CPUs, NCHW fp32 (TF32 matmuls) on CUDA. bf16 is for the
    update only; choosing actions always runs in fp32 (``DQN.q_values``)."""
    if device.type == "cpu":
        return cpu_has_amx(), torch.channels_last
    return False, torch.contiguous_format


class DQN:
    def __init__(self, config: DQNConfig, input_shape: tuple[int, int, int], device: torch.device, bf16: bool | None = None):
        self.config = config
        self.device = device
        self.online = QNetwork(*input_shape).to(device)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        default_bf16, self.memory_format = learner_precision(device)
        self.bf16 = default_bf16 if bf16 is None else bf16
        self.online.to(memory_format=self.memory_format)
        self.target.to(memory_format=self.memory_format)
        if self.bf16:  # the target only ever runs forward: keep it in bf16, not cast at every use
            self.target.to(torch.bfloat16)
        if device.type == "cuda":
            torch.backends.cudnn.benchmark = True
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        params = self.online.parameters()
        if config.optimizer == "adam":
            self.optimizer = torch.optim.Adam(params, lr=config.learning_rate, eps=1.5e-4, fused=True)
        elif config.optimizer == "rmsprop":
            self.optimizer = torch.optim.RMSprop(params, lr=config.learning_rate, alpha=0.95, eps=0.01)
        else:
            self.optimizer = torch.optim.SGD(params, lr=config.learning_rate)
        self.rule = BestTargetRule(config.best_target)
        self.best_state: dict[str, torch.Tensor] | None = None
        self.updates = 0
        self.restores = 0

    def _autocast(self):
        if self.bf16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    def _tensor(self, frames: np.ndarray) -> torch.Tensor:
        tensor = torch.from_numpy(frames).to(self.device, non_blocking=True)
        return tensor.contiguous(memory_format=self.memory_format)

    @torch.no_grad()
    def q_values(self, frames: np.ndarray) -> torch.Tensor:
        """The online network's Q-values in fp32, as the exported ONNX model computes them, so
        that the actions scored in evaluations (and the best network kept) are the ones the
        deployed policy takes. Only the update runs in bf16."""
        return self.online(self._tensor(frames))

    def act(self, frames: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions for a batch of stacked frames, in one forward pass."""
        greedy = self.q_values(frames).argmax(dim=1).cpu().numpy()
        explore = rng.random(len(frames)) < epsilon
        return np.where(explore, rng.integers(0, len(ACTION_NAMES), len(frames)), greedy)

    def loss(self, batch: Batch) -> torch.Tensor:
        obs, next_obs = self._tensor(batch.observations), self._tensor(batch.next_observations)
        if self.config.augment_shift_px:
            obs, next_obs = random_shift(obs, self.config.augment_shift_px), random_shift(next_obs, self.config.augment_shift_px)
        actions = torch.from_numpy(batch.actions).to(self.device).unsqueeze(1)
        rewards = torch.from_numpy(batch.rewards).to(self.device) * self.config.reward_scale
        terminals = torch.from_numpy(batch.terminals).to(self.device)
        with self._autocast():
            q = self.online(obs)
            with torch.no_grad():
                next_target = self.target(next_obs)
                # Double DQN's choice of a*, in a pass of its own: had it shared a pass with
                # ``obs``, the backward pass would run over both halves, doubling its cost.
                next_online = self.online(next_obs) if self.config.double_dqn else None
        q = q.gather(1, actions).squeeze(1)
        steps = None if batch.steps is None else torch.from_numpy(batch.steps).to(self.device)
        y = td_targets(rewards, terminals, next_target, self.config.gamma, next_online, steps)
        if self.config.loss == "huber":
            return F.smooth_l1_loss(q, y)
        return F.mse_loss(q, y)

    def update(self, batch: Batch, env_step: int = 0) -> torch.Tensor:
        """One gradient step, made at ``env_step`` (which sets the target's copy interval);
        returns the loss as a tensor (no host sync)."""
        loss = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.config.target_update_interval_at(env_step) == 0:
            self.sync_target()
        return loss.detach()

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    def after_evaluation(self, score: float) -> Decision:
        """Apply the best-target rule (``best-target`` method only) to an evaluation's score (its
        watched metric)."""
        decision = self.rule.decide(score)
        if decision == "new-best":
            self.best_state = {k: v.detach().clone() for k, v in self.online.state_dict().items()}
        elif decision == "restore" and self.config.method == "best-target" and self.best_state is not None:
            self.target.load_state_dict(self.best_state)
            if self.config.best_target.restore_online:
                self.online.load_state_dict(self.best_state)
            self.restores += 1
            return decision
        return "keep" if decision == "restore" else decision

    def state_dict(self) -> dict:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "best_target": self.best_state,
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            "restores": self.restores,
            "best_score": self.rule.best_score,
            "previous_score": self.rule.previous_score,
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.best_state = state["best_target"]
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]
        self.restores = state["restores"]
        self.rule.best_score = state["best_score"]
        self.rule.previous_score = state["previous_score"]
