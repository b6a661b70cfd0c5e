"""``dqnbot reproduce``: the paper's comparison, 5 seeds x {original, best-target}, on any preset.

Runs go to ``OUT/<method>/seed<N>``, on either engine of agent.runs. Finished runs are skipped
and partial ones resumed, so the command can be stopped and started again at will.
"""

from __future__ import annotations

import json
from pathlib import Path

from agent.runs import RunSpec, check_engine, progress_of, run_on
from robot_bridge.errors import UserError
from robot_bridge.tomlconfig import toml_text

__all__ = ["BUDGETS", "METHODS", "RunSpec", "method_of", "progress_of", "reproduce", "run_specs"]

# The compared methods, each as overrides of the preset. The best-target rule watches the
# evaluation's score (the paper's rule) or, where a collapse to rocking in place keeps most of
# that score, the metres driven along the road.
METHODS: dict[str, dict] = {
    "original": {"dqn": {"method": "original"}},
    "best-target": {"dqn": {"method": "best-target"}},
    "best-target-progress": {"dqn": {"method": "best-target", "best_target": {"metric": "progress_m"}}},
}
DEFAULT_METHODS = ("original", "best-target")
SEEDS = (0, 1, 2, 3, 4)

# Overrides of the paper preset per budget. "full" is the paper's setting; "short" takes about
# 75 minutes on a 2-core CPU with --jobs 2; "smoke" checks the whole path in seconds. The long
# budgets checkpoint the replay buffer too, so a resumed run is the run it would have been.
BUDGETS: dict[str, dict] = {
    "full": {"total_steps": 510_000, "checkpoint_replay": True},
    "short": {"total_steps": 60_000, "checkpoint_replay": True},
    "medium": {"total_steps": 100_000, "checkpoint_replay": True},
    "smoke": {
        "total_steps": 400,
        "dqn": {"buffer_size": 2000, "learning_starts": 100, "target_update_interval": 50},
        "evaluation": {"interval": 60, "steps": 60},
    },
}


def run_specs(out: Path, seeds=SEEDS, methods=DEFAULT_METHODS, budget: str = "smoke", preset_name: str = "paper") -> list[RunSpec]:
    from robot_bridge.tomlconfig import merge

    return [RunSpec(method, seed, out / method / f"seed{seed}", preset_name, merge(BUDGETS[budget], METHODS[method])) for method in methods for seed in seeds]


def method_of(config: dict) -> str:
    """The name in METHODS of a run's resolved config (config.json)."""
    dqn = config["dqn"]
    if dqn["method"] == "original":
        return "original"
    metric = dqn.get("best_target", {}).get("metric", "score")
    return "best-target" if metric == "score" else f"best-target-{metric.removesuffix('_m').replace('_', '-')}"


def _preset_of(out: Path) -> str | None:
    """The preset of the runs already in ``out``, if any."""
    for config in sorted(out.glob("*/seed*/config.json")):
        return json.loads(config.read_text()).get("preset")
    return None


def reproduce(budget: str, jobs: int, out: str | Path, seeds=SEEDS, device: str = "cpu", show_progress: bool = True, should_stop=lambda: False,
              preset_name: str = "paper", methods=DEFAULT_METHODS, engine: str = "local", ray_options: dict | None = None) -> list[RunSpec]:  # fmt: skip
    """Run (or resume) every run of the comparison: ``jobs`` at a time on this machine, or as Ray
    Tune trials (``engine="ray"``, ``ray_options`` for agent.ray_engine.run_ray). ``should_stop``
    ends a local comparison cleanly: each running run writes a checkpoint of the step it is at."""
    from agent.config import PRESETS

    if budget not in BUDGETS:
        raise UserError(f"--budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    if preset_name not in PRESETS:
        raise UserError(f"--preset must be one of {', '.join(PRESETS)}, got {preset_name!r}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise UserError(f"--methods must name some of {', '.join(METHODS)}, got {', '.join(methods) or 'none'}")
    check_engine(engine)  # before anything is written
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    existing = _preset_of(out)
    if existing is not None and existing != preset_name:
        raise UserError(f"{out} holds runs of the {existing} preset: --preset {existing} continues them; choose another --out for {preset_name}")
    runs = run_specs(out, seeds, methods, budget, preset_name)
    config_file = out / f"budget-{budget}.toml"
    others = [f for f in sorted(out.glob("budget-*.toml")) if f.name != config_file.name]
    if others and any((run.folder / "checkpoint.pt").exists() for run in run_specs(out, methods=tuple(METHODS))):
        name = others[0].stem.removeprefix("budget-")
        raise UserError(f"{out} holds runs of the {name} budget: --budget {name} continues them; choose another --out for {budget}")
    for other in others:
        other.unlink()  # its runs are gone
    config_file.write_text(toml_text(BUDGETS[budget]))
    run_on(engine, runs, out, jobs, device, show_progress, should_stop, f"reproduce ({budget})", ray_options)
    return runs
