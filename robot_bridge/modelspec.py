"""What an exported policy says about itself (ONNX ``metadata_props``), read without torch.

One key, ``dqnbot``, holds a JSON document; ``dqnbot.*`` keys repeat its top-level fields as
plain strings for tools that list metadata (Netron, ``onnx`` itself).
"""

from __future__ import annotations

import json
from dataclasses import MISSING, asdict, dataclass, fields

from robot_bridge.errors import UserError

METADATA_KEY = "dqnbot"
FORMAT = 1


class ModelError(UserError):
    """A model file the runtime cannot use: missing, not ONNX, or not described for dqnbot."""


@dataclass
class ModelSpec:
    image_shape: list  # [H, W, 3] of the camera image the policy expects (cameras side by side)
    cameras: list
    frame_stack: int
    frame_shape: list  # [h, w] of each gray frame fed to the network
    preprocessing: str
    actions: list  # [{"name", "linear", "angular"}], index = action
    period_s: float
    range_count: int
    range_min_m: float
    range_max_m: float
    method: str
    preset: str
    seed: int
    steps: int
    score: float | None
    dqnbot_version: str
    config_digest: str
    equalize: bool = False  # each gray frame histogram-equalised before stacking (models from before it lack the key)
    format: int = FORMAT

    def metadata(self) -> dict[str, str]:
        data = asdict(self)
        flat = {f"{METADATA_KEY}.{k}": v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        return {METADATA_KEY: json.dumps(data), **flat}

    @classmethod
    def from_metadata(cls, metadata: dict[str, str], source: str = "model") -> ModelSpec:
        if METADATA_KEY not in metadata:
            raise ModelError(f"{source}: no dqnbot metadata (export models with 'dqnbot export')")
        try:
            data = json.loads(metadata[METADATA_KEY])
        except json.JSONDecodeError:
            raise ModelError(f"{source}: dqnbot metadata is not valid JSON") from None
        missing = [f.name for f in fields(cls) if f.name not in data and f.default is MISSING]
        if missing:
            raise ModelError(f"{source}: dqnbot metadata lacks {', '.join(missing)}")
        if data.get("format", FORMAT) != FORMAT:
            raise ModelError(f"{source}: metadata format {data.get('format')} (this dqnbot reads {FORMAT})")
        spec = cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})
        if len(spec.actions) != 4 or any(not {"linear", "angular"} <= set(a) for a in spec.actions):
            raise ModelError(f"{source}: the action table must list 4 actions with linear and angular velocities")
        if len(spec.image_shape) != 3 or spec.image_shape[2] != 3:
            raise ModelError(f"{source}: image_shape must be [height, width, 3], got {spec.image_shape}")
        return spec
