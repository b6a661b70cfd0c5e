"""``dqnbot sweep SWEEP.toml``: a grid or random search over config keys, times seeds.

A sweep file names a preset, the seeds, overrides for every run (``[base]``, as in a
``dqnbot train --config`` file) and the keys to vary, by their dotted names in the config::

    preset = "fast"
    seeds = [0, 1, 2]

    [base]
    total_steps = 100_000

    [grid]                              # every combination of these values
    "dqn.best_target.ratio" = [0.3, 0.6]

    [random]                            # or: points drawn from ranges
    samples = 8
    seed = 0
    "dqn.learning_rate" = { loguniform = [1e-4, 1e-3] }
    "dqn.target_update_interval" = { choice = [1000, 2000] }
    "sim.randomization.brightness" = { choice = [[0.7, 1.3], [0.5, 3.0]] }

Each point's runs go to ``OUT/<key=value,...>/seed<N>``, on either engine; a copy of the sweep
file in OUT makes ``dqnbot plot OUT`` group the runs by point.
"""

from __future__ import annotations

import itertools
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.runs import RunSpec
from robot_bridge.tomlconfig import ConfigError, merge, read_toml

DISTRIBUTIONS = ("uniform", "loguniform", "choice")


@dataclass
class Sweep:
    preset: str = "fast"
    seeds: list[int] = field(default_factory=lambda: [0])
    base: dict = field(default_factory=dict)
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def load(cls, file: str | Path) -> Sweep:
        data = read_toml(file)
        unknown = set(data) - {"preset", "seeds", "base", "grid", "random"}
        if unknown:
            raise ConfigError(f"{file}: unknown key {', '.join(sorted(unknown))} (a sweep has preset, seeds, [base], [grid] and [random])")
        sweep = cls(**data)
        sweep.check(str(file))
        return sweep

    def check(self, where: str) -> None:
        from agent.config import PRESETS, preset

        if self.preset not in PRESETS:
            raise ConfigError(f"{where}: preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        if not self.seeds or not all(isinstance(s, int) and s >= 0 for s in self.seeds) or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"{where}: seeds must be distinct whole numbers of at least 0, got {self.seeds}")
        if bool(self.grid) == bool(self.random):
            raise ConfigError(f"{where}: give either [grid] or [random], not {'both' if self.grid else 'neither'}")
        for key, values in self.grid.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{where}: grid.{key} must be a list of values, got {values!r}")
        if self.random:
            samples = self.random.get("samples")
            if not isinstance(samples, int) or samples < 1:
                raise ConfigError(f"{where}: random.samples must be a whole number of at least 1, got {samples!r}")
            for key, spec in self.ranges.items():
                if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
                    raise ConfigError(f'{where}: random."{key}" must be one of {{ uniform = [a, b] }}, {{ loguniform = [a, b] }}, {{ choice = [...] }}, got {spec!r}')
                (kind, values), = spec.items()
                if kind != "choice" and not (isinstance(values, list) and len(values) == 2 and all(isinstance(v, (int, float)) for v in values) and values[0] <= values[1]):
                    raise ConfigError(f'{where}: random."{key}".{kind} must be [low, high] with low <= high, got {values!r}')
                if kind == "loguniform" and values[0] <= 0:
                    raise ConfigError(f'{where}: random."{key}".loguniform needs positive bounds, got {values!r}')
                if kind == "choice" and not (isinstance(values, list) and values):
                    raise ConfigError(f'{where}: random."{key}".choice must be a list of values, got {values!r}')
        for point in self.points():  # every key must name a setting, every value be valid for it
            try:
                preset(self.preset, merge(self.base, nested(point)))
            except ConfigError as error:
                raise ConfigError(f"{where}: {error}") from None

    @property
    def ranges(self) -> dict[str, dict]:
        return {k: v for k, v in self.random.items() if k not in ("samples", "seed")}

    def points(self) -> list[dict[str, Any]]:
        """Each point of the search: {dotted key: value}."""
        if self.grid:
            keys = list(self.grid)
            return [dict(zip(keys, values)) for values in itertools.product(*(self.grid[k] for k in keys))]
        rng = np.random.default_rng(self.random.get("seed", 0))
        points = []
        for _ in range(self.random["samples"]):
            point = {}
            for key, spec in self.ranges.items():
                (kind, values), = spec.items()
                if kind == "choice":
                    point[key] = values[int(rng.integers(len(values)))]
                elif kind == "uniform":
                    point[key] = float(rng.uniform(*values))
                else:
                    point[key] = float(math.exp(rng.uniform(math.log(values[0]), math.log(values[1]))))
            points.append(point)
        return points

    def runs(self, out: Path) -> list[RunSpec]:
        return [
            RunSpec(point_name(point), seed, out / point_name(point) / f"seed{seed}", self.preset, merge(self.base, nested(point)))
            for point in self.points() for seed in self.seeds
        ]  # fmt: skip


def nested(point: dict[str, Any]) -> dict:
    """{"dqn.learning_rate": 1e-4} -> {"dqn": {"learning_rate": 1e-4}}."""
    tree: dict = {}
    for key, value in point.items():
        *parents, last = key.split(".")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return tree


def point_name(point: dict[str, Any]) -> str:
    """A folder name that says the point: "dqn.best_target.ratio=0.3,dqn.learning_rate=0.0001"."""

    def text(value) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        if isinstance(value, list):
            return "-".join(map(text, value))
        return str(value)

    return ",".join(f"{key}={text(value)}" for key, value in point.items())


def sweep(file: str | Path, out: str | Path, engine: str = "local", jobs: int = 2, device: str = "cpu", show_progress: bool = True,
          should_stop=lambda: False, ray_options: dict | None = None) -> list[RunSpec]:  # fmt: skip
    from agent.runs import check_engine, run_on
    from robot_bridge.errors import UserError

    check_engine(engine)  # before anything is written
    plan = Sweep.load(file)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kept = out / "sweep.toml"
    if kept.exists() and kept.read_text() != Path(file).read_text():
        raise UserError(f"{out} holds another sweep ({kept}): choose another --out, or run that sweep file again")
    shutil.copyfile(file, kept)
    runs = plan.runs(out)
    run_on(engine, runs, out, jobs, device, show_progress, should_stop, f"sweep {Path(file).name}", ray_options)
    return runs
