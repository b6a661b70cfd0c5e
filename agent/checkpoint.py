"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``, checked for kind.

A run folder holds ``checkpoint.pt`` (the latest, a ``TrainingState`` for ``--resume``),
``best.pt`` (a ``SavedNetwork``: the online network of the best evaluation) and, with
``checkpoint_replay``, ``replay.npz``.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robot_bridge.errors import UserError

FORMAT = "dqnbot-checkpoint"
VERSION = 2
READABLE = (1, 2)  # version 1 held the same networks; its resume state was encoded otherwise


class CheckpointError(UserError):
    """A checkpoint that cannot be used: missing, damaged, or not dqnbot's."""


def save(path: str | Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` so that ``path`` is always either the old file or the whole new one."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp")
    torch.save({"format": FORMAT, "version": VERSION, **payload}, temporary)
    with open(temporary, "rb") as written:
        os.fsync(written.fileno())
    os.replace(temporary, path)


def load(path: str | Path, needs: tuple[str, ...] = ()) -> dict[str, Any]:
    """The checkpoint at ``path``, which must hold every key in ``needs``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        with warnings.catch_warnings():  # a foreign pickle also draws torch's warnings about its protocol
            warnings.simplefilter("ignore", UserWarning)
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch's unpickler fails on foreign bytes in assorted ways (IndexError, struct.error, ...)
        raise CheckpointError(f"{path}: damaged or not a dqnbot checkpoint ({type(error).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a dqnbot checkpoint")
    if payload.get("version") not in READABLE:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')} (this dqnbot reads {', '.join(map(str, READABLE))})")
    _require(path, payload, needs)
    return payload


def _require(path: Path, payload: dict[str, Any], needs: tuple[str, ...]) -> None:
    missing = [key for key in needs if key not in payload]
    if missing:
        raise CheckpointError(f"{path}: a dqnbot checkpoint without {', '.join(map(repr, missing))}: not one that this command can use")


def find(target: str | Path, prefer: str = "best.pt") -> Path:
    """A checkpoint file from a run folder (``prefer``, else the latest) or a file path."""
    target = Path(target)
    if target.is_dir():
        for name in (prefer, "checkpoint.pt"):
            if (target / name).is_file():
                return target / name
        raise CheckpointError(f"{target}: no checkpoint in this folder (is it a run folder?)")
    if not target.exists():
        raise CheckpointError(f"{target}: no such run folder or checkpoint")
    return target


@dataclass
class SavedNetwork:
    """A trained network and the config it was trained with: ``best.pt``, or the online network
    inside ``checkpoint.pt``."""

    config: dict
    step: int
    network: dict[str, torch.Tensor]
    score: float | None = None
    path: Path | None = field(default=None, compare=False)  # where it was read from

    def save(self, path: str | Path) -> None:
        save(path, {"config": self.config, "step": self.step, "score": self.score, "network": self.network})

    @classmethod
    def load(cls, target: str | Path) -> SavedNetwork:
        """From a checkpoint file or a run folder (its ``best.pt``, else its latest checkpoint)."""
        path = find(target)
        payload = load(path, needs=("config", "network", "step"))
        return cls(payload["config"], int(payload["step"]), payload["network"], payload.get("score"), path)

    @property
    def label(self) -> str:
        return f"{self.path} (step {self.step})"


@dataclass
class TrainingState:
    """Everything ``dqnbot train --resume`` needs to continue a run as if it had never stopped
    (the replay buffer, when kept, is saved beside it as ``replay.npz``)."""

    config: dict
    step: int
    dqn: dict  # DQN.state_dict(): both networks, the optimiser, the best-target rule
    network: dict[str, torch.Tensor]  # the online network again, so that eval and export read it as they read best.pt
    credit: float  # updates owed to the replay ratio
    wall_s: float
    frames: np.ndarray  # each env's frame stack
    rng: dict  # the acting generator's bit_generator.state
    torch_rng: torch.Tensor
    envs: dict | None  # the envs' get_state(), or None for envs that cannot save it (a robot over zenoh)

    def save(self, path: str | Path) -> None:
        payload = {name: getattr(self, name) for name in self.__dataclass_fields__}
        save(path, {**payload, "frames": torch.from_numpy(self.frames.copy()), "envs": _map_arrays(self.envs, lambda a: torch.from_numpy(a.copy()))})

    @classmethod
    def load(cls, path: str | Path) -> TrainingState:
        payload = load(path)
        if payload["version"] < VERSION:
            raise CheckpointError(f"{path}: written by an older dqnbot, whose runs this one cannot resume (its networks still evaluate and export)")
        _require(Path(path), payload, tuple(cls.__dataclass_fields__))
        payload["frames"] = payload["frames"].numpy()
        payload["envs"] = _map_arrays(payload["envs"], torch.Tensor.numpy, kind=torch.Tensor)
        return cls(**{name: payload[name] for name in cls.__dataclass_fields__})


def _map_arrays(tree, convert, kind=np.ndarray):
    """``tree`` (nested dicts, lists and tuples) with each ``kind`` leaf converted: torch's
    weights-only loader reads tensors but not numpy arrays."""
    if isinstance(tree, kind):
        return convert(tree)
    if isinstance(tree, dict):
        return {key: _map_arrays(value, convert, kind) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(_map_arrays(value, convert, kind) for value in tree)
    return tree
