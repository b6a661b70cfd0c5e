"""``dqnbot export``: a trained Q-network as a self-describing ONNX file, checked and verified.

The graph takes stacked uint8 frames (N, k, h, w), batch size free, and returns (N, 4)
Q-values; scaling to [0, 1] is inside. ``metadata_props`` say everything the runtime needs:
the observation (cameras, sizes, frame stack, preprocessing), the action table as velocities
held for T, and where the model came from.
"""

from __future__ import annotations

import hashlib
import json
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agent import checkpoint
from agent.config import TrainConfig
from agent.network import QNetwork
from agent.preprocess import Preprocessor
from robot_bridge import __version__
from robot_bridge.actions import ACTION_NAMES
from robot_bridge.errors import UserError
from robot_bridge.modelspec import ModelSpec
from robot_bridge.tomlconfig import from_dict, to_dict


@dataclass
class ExportReport:
    path: Path
    samples: int
    max_abs_diff: float
    argmax_agreement: float
    spec: ModelSpec


def model_spec(config: TrainConfig, saved: checkpoint.SavedNetwork) -> ModelSpec:
    frame_shape = Preprocessor(config.observation, config.sim.image_shape).frame_shape
    table = config.sim.motion.table()
    digest = hashlib.sha256(json.dumps(to_dict(config), sort_keys=True).encode()).hexdigest()[:16]
    return ModelSpec(
        image_shape=list(config.sim.image_shape),
        cameras=[c.name for c in config.sim.cameras],
        frame_stack=config.observation.frame_stack,
        frame_shape=list(frame_shape),
        preprocessing="rgb8 -> gray (77 R + 150 G + 29 B) >> 8 -> resize INTER_AREA to frame_shape if it differs"
        + (" -> cv2.equalizeHist" if config.observation.equalize else "")
        + " -> stack the last k frames, oldest first, uint8",
        equalize=config.observation.equalize,
        actions=[{"name": name, "linear": float(v), "angular": float(w)} for name, (v, w) in zip(ACTION_NAMES, table)],
        period_s=config.sim.motion.period_s,
        range_count=config.sim.ranges.count,
        range_min_m=config.sim.ranges.min_m,
        range_max_m=config.sim.ranges.max_m,
        method=config.dqn.method,
        preset=config.preset,
        seed=config.seed,
        steps=saved.step,
        score=saved.score,
        dqnbot_version=__version__,
        config_digest=digest,
    )


def sample_observations(config: TrainConfig, network: QNetwork, count: int, seed: int = 0) -> np.ndarray:
    """``count`` frame stacks from the simulator, driven by the network with some exploration."""
    from agent.policy import TorchPolicy
    from sim import RoadEnv

    env = RoadEnv(config.sim)
    policy = TorchPolicy(config, lambda frames: network(torch.from_numpy(frames)), epsilon=0.2, seed=seed)
    observation, _ = env.reset(seed=seed)
    stacks = []
    with torch.no_grad():
        for _ in range(count):
            action = policy(observation)
            stacks.append(policy.frames.stack[0].copy())
            observation, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                observation, _ = env.reset()
                policy.reset()
    return np.stack(stacks)


def export(target: str | Path, out: str | Path, samples: int = 1000, seed: int = 0) -> ExportReport:
    import onnx
    import onnxruntime

    path = checkpoint.find(target)
    if path.suffix == ".onnx":
        raise checkpoint.CheckpointError(f"{path} is an exported model already: export takes a run folder or its checkpoint (.pt)")
    saved = checkpoint.SavedNetwork.load(path)
    config = from_dict(TrainConfig, saved.config)
    spec = model_spec(config, saved)
    network = QNetwork(spec.frame_stack, *spec.frame_shape)
    network.load_state_dict(saved.network)
    network.eval()

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(2, spec.frame_stack, *spec.frame_shape, dtype=torch.uint8)
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # the exporter notes optional packages (torchvision) it skips
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            network, (example,), input_names=["frames"], output_names=["q_values"],
            dynamic_shapes=({0: torch.export.Dim("batch")},), opset_version=18, dynamo=True, verbose=False,
        )  # fmt: skip
    quiet.setLevel(level)
    model = program.model_proto
    for node in model.graph.node:  # the exporter's tracing notes: Python stack traces, with the paths of this machine
        del node.metadata_props[:]
    model.doc_string = f"dqnbot Q-network ({spec.preset} preset, {spec.method}, seed {spec.seed}, {spec.steps} steps)"
    del model.metadata_props[:]
    for key, value in spec.metadata().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model, full_check=True)
    temporary = out.with_name(f".{out.name}.tmp")
    try:
        onnx.save(model, temporary)
    except OSError as error:
        raise UserError(f"cannot write {out}: {error.strerror or error}") from None

    observations = sample_observations(config, network, samples, seed)
    session = onnxruntime.InferenceSession(str(temporary), providers=["CPUExecutionProvider"])
    ours = session.run(None, {"frames": observations})[0]
    with torch.no_grad():
        reference = network(torch.from_numpy(observations)).numpy()
    max_abs = float(np.abs(ours - reference).max())
    agreement = float((ours.argmax(1) == reference.argmax(1)).mean())
    if max_abs > 1e-4 or agreement < 1.0:
        temporary.unlink()
        raise UserError(f"verification failed: onnxruntime differs from torch by {max_abs:.2e} (argmax agreement {agreement:.4f})")
    temporary.replace(out)
    return ExportReport(out, samples, max_abs, agreement, spec)

