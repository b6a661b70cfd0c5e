"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``, checked for kind.

A run folder holds ``checkpoint.pt`` (the latest, for ``--resume``), ``best.pt`` (the online
network of the best evaluation) and, with ``checkpoint_replay``, ``replay.npz``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import torch

from robot_bridge.errors import UserError

FORMAT = "dqnbot-checkpoint"
VERSION = 1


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
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')} (this dqnbot reads {VERSION})")
    missing = [key for key in needs if key not in payload]
    if missing:
        raise CheckpointError(f"{path}: a dqnbot checkpoint without {', '.join(map(repr, missing))}: not one that this command can use")
    return payload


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


def load_policy(target: str | Path, device: str = "cpu", epsilon: float | None = None):
    """(policy, evaluation env, label, the run's evaluation seed) for ``dqnbot eval``: the
    checkpoint's online network."""
    from agent.config import TrainConfig
    from agent.policy import TorchPolicy
    from robot_bridge.tomlconfig import from_dict
    from sim import RoadEnv

    path = find(target)
    payload = load(path, needs=("config", "network", "step"))
    config = from_dict(TrainConfig, payload["config"])
    policy = TorchPolicy.from_state(config, payload["network"], device, config.evaluation.epsilon if epsilon is None else epsilon)
    return policy, RoadEnv(config.sim), f"{path} (step {payload['step']})", config.evaluation.seed
