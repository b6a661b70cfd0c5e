"""``dqnbot robustness``: one policy under many conditions a real robot brings, one table.

A condition is a world with a few things changed: simulator settings (the track, colours, the
camera) and fixed randomisation conditions (exposure, lens, mount, motors, delay), the same in
every episode. The world is the paper's unless a robot owner gives the one matched to their
robot; a condition's settings then apply on top of it, and its fixed conditions act on its
camera, motors and light as they do on the paper's. Each is scored by the same evaluation as
``dqnbot eval``; a policy *drives* under a condition when it meets the bar below. Torch-free
for ONNX models.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.evaluation import BAR, bar_progress_m, drives, evaluate

STEPS = 3000


@dataclass(frozen=True)
class Condition:
    name: str
    group: str
    sim: dict = field(default_factory=dict)  # overrides of the [sim] table
    fixed: dict = field(default_factory=dict)  # sim.randomization.Conditions fields, every episode

    def sim_config(self, world=None):
        """The condition's simulator settings: ``world`` (a SimConfig; the paper's by default) with its changes."""
        from robot_bridge.tomlconfig import replace
        from sim.config import SimConfig

        return replace(SimConfig() if world is None else world, self.sim, "sim")

    def conditions(self):
        from sim.config import CAMERA_KEYS
        from sim.randomization import Conditions

        fixed = dict(self.fixed)
        camera = {key: fixed.pop(key) for key in CAMERA_KEYS if key in fixed}
        if camera:
            fixed["camera_offsets"] = {key: camera.get(key, 1.0 if key == "hfov_scale" else 0.0) for key in CAMERA_KEYS}
        return Conditions.from_dict(fixed)


def _c(name: str, group: str, sim: dict | None = None, **fixed) -> Condition:
    return Condition(name, group, sim or {}, fixed)


# The suite: each entry changes what one kind of real robot changes; the last group combines them.
# The "image ..." conditions keep the exposure locked, as the paper's camera does; the "auto
# exposure" ones run [sim.exposure] as a Raspberry Pi camera does unless told not to, moving
# half of the way to its target each period.
AUTO_EXPOSURE = {"exposure": {"speed": 0.5}}
SUITE: tuple[Condition, ...] = (
    _c("plain figure-8", "reference"),
    _c("image 40 % darker", "lighting", brightness=0.6),
    _c("image 40 % brighter", "lighting", brightness=1.4),
    _c("image twice as bright", "lighting", brightness=2.0),
    _c("gamma 0.7", "lighting", gamma=0.7),
    _c("gamma 1.6", "lighting", gamma=1.6),
    _c("contrast x0.6", "lighting", contrast=0.6),
    _c("contrast x1.4", "lighting", contrast=1.4),
    _c("warm white balance", "lighting", channel_gain=[1.15, 1.0, 0.8]),
    _c("auto exposure", "lighting", AUTO_EXPOSURE),
    _c("auto exposure aiming at gray 140", "lighting", {"exposure": {**AUTO_EXPOSURE["exposure"], "target_gray": 140.0}}),
    _c("auto exposure, a twentieth of the light", "lighting", AUTO_EXPOSURE, brightness=0.05),  # past its longest exposure
    _c("pixel noise 10", "lens", noise_std=10.0),
    _c("blur 1 px", "lens", blur_px=1.0),
    _c("vignette 40 %", "lens", vignette=0.4),
    _c("captured at 320x240, shrunk", "lens", {"cameras": [{"capture_width": 320, "capture_height": 240}]}),
    _c("brown floor", "world", {"appearance": {"floor_rgb": [120, 100, 80]}}),
    _c("dark gray walls", "world", {"appearance": {"wall_rgb": [50, 50, 55]}}),
    _c("cream line", "world", {"appearance": {"line_rgb": [235, 225, 180]}}),
    _c("textured floor", "world", {"appearance": {"texture": 25.0}}),
    _c("line 5 cm wide", "world", {"track": {"line_width_m": 0.05}}),
    _c("road 55 cm wide", "tracks", {"track": {"road_width_m": 0.55}}),
    _c("oval track", "tracks", {"track": {"name": "oval"}}),
    _c("random loop (road 100)", "tracks", {"track": {"name": "random", "seed": 100}}),
    _c("random 8 (road 101)", "tracks", {"track": {"name": "random", "seed": 101}}),
    _c("random 8 (road 103), 55 cm road", "tracks", {"track": {"name": "random", "seed": 103, "road_width_m": 0.55}}),
    _c("camera 3 cm lower", "camera", camera_height_m=-0.03),
    _c("camera 3 cm higher", "camera", camera_height_m=0.03),
    _c("pitched 25 deg", "camera", camera_pitch_deg=-5.0),
    _c("pitched 35 deg", "camera", camera_pitch_deg=5.0),
    _c("yawed 4 deg left", "camera", camera_yaw_deg=4.0),
    _c("yawed 4 deg right", "camera", camera_yaw_deg=-4.0),
    _c("rolled 4 deg", "camera", camera_roll_deg=4.0),
    _c("field of view x0.85", "camera", hfov_scale=0.85),
    _c("field of view x1.15", "camera", hfov_scale=1.15),
    _c("left wheel 8 % slow", "actuation", wheel_gain=[0.92, 1.0]),
    _c("wheel bias 1 cm/s", "actuation", wheel_bias_m_s=[0.01, -0.01]),
    _c("one-step action delay", "latency", action_delay_steps=1),
    _c("5 % frames dropped", "latency", frame_repeat=0.05),
    _c("dim, noisy and low camera", "combined", brightness=0.7, noise_std=8.0, camera_height_m=-0.02),
    _c("bright, yawed, slow left wheel", "combined", brightness=1.5, camera_yaw_deg=3.0, wheel_gain=[0.95, 1.0]),
    _c("brown floor, pitched 25 deg, delayed", "combined", {"appearance": {"floor_rgb": [120, 100, 80]}}, camera_pitch_deg=-5.0, action_delay_steps=1),
)  # fmt: skip
TINY = tuple(c for c in SUITE if c.name in ("plain figure-8", "image 40 % brighter", "camera 3 cm lower"))
# At the edges of the robust preset's ranges (sim.randomization.ROBUST_RANGES) and past them,
# and worlds the standard suite does not name (a robot that moves further or less far per
# command than the actions say, as its motors and floor make it): where a policy's transfer runs out.
EDGES: tuple[Condition, ...] = (
    _c("plain figure-8", "reference"),
    _c("image at 40 % of the light", "lighting", brightness=0.4),
    _c("image at half the light", "lighting", brightness=0.5),
    _c("image 70 % brighter", "lighting", brightness=1.7),
    _c("image 2.5 times as bright", "lighting", brightness=2.5),
    _c("image three times as bright", "lighting", brightness=3.0),
    _c("twice as bright, contrast x0.7", "lighting", brightness=2.0, contrast=0.7),
    _c("twice as bright, gamma 1.5", "lighting", brightness=2.0, gamma=1.5),
    _c("gamma 0.6", "lighting", gamma=0.6),
    _c("gamma 1.8", "lighting", gamma=1.8),
    _c("contrast x0.5", "lighting", contrast=0.5),
    _c("contrast x1.6", "lighting", contrast=1.6),
    _c("cool white balance", "lighting", channel_gain=[0.8, 1.0, 1.2]),
    _c("pixel noise 15", "lens", noise_std=15.0),
    _c("blur 1.5 px", "lens", blur_px=1.5),
    _c("vignette 60 %", "lens", vignette=0.6),
    _c("green floor", "world", {"appearance": {"floor_rgb": [70, 110, 70]}}),
    _c("dark floor", "world", {"appearance": {"floor_rgb": [70, 70, 70]}}),
    _c("light gray floor", "world", {"appearance": {"floor_rgb": [180, 180, 180]}}),
    _c("gray walls", "world", {"appearance": {"wall_rgb": [90, 90, 90]}}),
    _c("blue walls", "world", {"appearance": {"wall_rgb": [30, 40, 110]}}),
    _c("yellow line", "world", {"appearance": {"line_rgb": [230, 200, 40]}}),
    _c("textured floor, contrast 35", "world", {"appearance": {"texture": 35.0}}),
    _c("line 2 cm wide", "world", {"track": {"line_width_m": 0.02}}),
    _c("road 50 cm wide", "tracks", {"track": {"road_width_m": 0.5}}),
    _c("road 80 cm wide", "tracks", {"track": {"road_width_m": 0.8}}),
    *(_c(f"random road {seed}", "tracks", {"track": {"name": "random", "seed": seed}}) for seed in (200, 201, 202, 203)),
    _c("camera 4 cm lower", "camera", camera_height_m=-0.04),
    _c("camera 4 cm higher", "camera", camera_height_m=0.04),
    _c("pitched 23 deg", "camera", camera_pitch_deg=-7.0),
    _c("pitched 37 deg", "camera", camera_pitch_deg=7.0),
    _c("yawed 6 deg left", "camera", camera_yaw_deg=6.0),
    _c("rolled 5 deg the other way", "camera", camera_roll_deg=-5.0),
    _c("field of view x0.8", "camera", hfov_scale=0.8),
    _c("field of view x1.2", "camera", hfov_scale=1.2),
    _c("right wheel 10 % slow", "actuation", wheel_gain=[1.0, 0.9]),
    _c("wheel bias 1.5 cm/s", "actuation", wheel_bias_m_s=[-0.015, 0.015]),
    _c("both wheels 15 % slow", "actuation", wheel_gain=[0.85, 0.85]),
    _c("accelerating at 1 m/s2", "motion", {"drive": {"max_acceleration_m_s2": 1.0}}),
    _c("turns of 10 deg", "motion", {"motion": {"turn_deg": 10.0}}),
    _c("turns of 16 deg", "motion", {"motion": {"turn_deg": 16.0}}),
    _c("forward steps of 4 cm", "motion", {"motion": {"forward_m": 0.04}}),
    _c("forward steps of 6 cm", "motion", {"motion": {"forward_m": 0.06}}),
    _c("two-step action delay", "latency", action_delay_steps=2),
    _c("15 % frames dropped", "latency", frame_repeat=0.15),
    _c("range noise 2 cm", "sensors", range_noise_m=0.02),
)  # fmt: skip


def random_worlds(count: int = 30, seed: int = 0) -> tuple[Condition, ...]:
    """``count`` worlds drawn from the robust preset's ranges (sim.randomization.draw), every
    parameter drawn at once (its training leaves each at its identity in half of the episodes),
    every other world on a random road of a width from the training pool's range, which it never
    trains on: how a policy copes across its training distribution rather than with one change
    at a time. Seeded: the same worlds every time."""
    from robot_bridge.tomlconfig import from_dict
    from sim.camera import NUM_CLASSES
    from sim.config import RandomizationConfig, TrackConfig
    from sim.randomization import ROBUST_RANGES, draw

    ranges, widths = from_dict(RandomizationConfig, ROBUST_RANGES, "randomization"), TrackConfig().random_width_m
    worlds = []
    for k in range(count):
        rng = np.random.default_rng([seed, k, 0xD4A])
        drawn = draw(ranges, rng, NUM_CLASSES)
        sim = {"track": {"name": "random", "seed": 400 + k, "road_width_m": round(float(rng.uniform(*widths)), 2)}} if k % 2 else {}
        name = (f"world {k + 1}: light x{drawn.brightness:.1f}, gamma {drawn.gamma:.1f}, camera {100 * drawn.camera_offsets['camera_height_m']:+.0f} cm"
                f"{', delayed' if drawn.action_delay_steps else ''}{', random road' if sim else ''}")  # fmt: skip
        worlds.append(Condition(name, "draws", sim, drawn.as_dict()))
    return tuple(worlds)


SUITES = {"standard": SUITE, "edges": EDGES, "draws": random_worlds, "tiny": TINY}  # the draws built when asked for: they import the simulator


def suite(name: str) -> tuple[Condition, ...]:
    """The named suite's conditions (a key of SUITES)."""
    conditions = SUITES[name]
    return conditions() if callable(conditions) else conditions


def load_policy(target: str):
    """An ONNX model (torch-free) or a run folder / checkpoint (its best network)."""
    if str(target).endswith(".onnx"):
        from agent.runtime import OnnxPolicy

        return OnnxPolicy(target)
    from agent.policy import TorchPolicy

    return TorchPolicy.load(target, epsilon=0.0)


def score(target: str, condition: Condition, steps: int = STEPS, seed: int = 0, world=None) -> dict:
    """One policy under one condition in ``world`` (the paper's by default): the evaluation's metrics and whether it drove."""
    from sim import RoadEnv

    env = RoadEnv(condition.sim_config(world))
    env.sim.fixed_conditions = condition.conditions()
    metrics = evaluate(env, load_policy(target), steps, seed=seed)
    bar_m = bar_progress_m(steps, STEPS)  # the suite's bar: its 50 m in STEPS
    return {"model": str(target), "condition": condition.name, "group": condition.group, "drives": drives(metrics, bar_m), "bar_progress_m": bar_m,
            **metrics.as_dict()}  # fmt: skip


def run_suite(targets: list[str], suite: tuple[Condition, ...], steps: int = STEPS, seed: int = 0, workers: int = 1, progress=None,
              world=None) -> list[dict]:  # fmt: skip
    """Every target under every condition of ``world`` (a SimConfig; the paper's by default);
    rows in (target, condition) order. A condition that does not fit the world raises
    ConfigError before anything runs."""
    from robot_bridge.tomlconfig import ConfigError

    for condition in suite:
        try:
            condition.sim_config(world)
        except ConfigError as error:
            raise ConfigError(f"condition {condition.name!r} does not fit the world: {error}") from None
    jobs = [(target, condition, steps, seed, world) for target in targets for condition in suite]
    if workers <= 1:
        rows = []
        for job in jobs:
            rows.append(score(*job))
            if progress:
                progress()
        return rows
    with ProcessPoolExecutor(workers, initializer=_one_thread) as pool:
        futures = [pool.submit(score, *job) for job in jobs]
        rows = []
        for future in futures:
            rows.append(future.result())
            if progress:
                progress()
        return rows


def _one_thread() -> None:
    """Each worker is one core's worth: the cores go to conditions, not to threads fighting."""
    import os

    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def table(rows: list[dict]) -> str:
    """The terminal table: a row per condition, a column per model (metres, far %, drives)."""
    models = list(dict.fromkeys(r["model"] for r in rows))
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    cell = {(r["model"], r["condition"]): r for r in rows}
    width = max(len(c) for c in conditions) + 2
    names = [Path(m).name for m in models]
    lines = [f"{'condition':<{width}}" + "".join(f"{name:>26}" for name in names)]
    for condition in conditions:
        parts = []
        for model in models:
            r = cell[(model, condition)]
            parts.append(f"{'drives' if r['drives'] else 'FAILS':>7} {r['progress_m']:7.1f} m {100 * r['far_fraction']:5.1f}% far")
        lines.append(f"{condition:<{width}}" + "".join(f"{p:>26}" for p in parts))
    totals = [sum(cell[(m, c)]["drives"] for c in conditions) for m in models]
    lines.append(f"{'drives in':<{width}}" + "".join(f"{f'{t} of {len(conditions)}':>26}" for t in totals))
    return "\n".join(lines)


def summary(rows: list[dict]) -> dict:
    models = list(dict.fromkeys(r["model"] for r in rows))
    out = {}
    for model in models:
        mine = [r for r in rows if r["model"] == model]
        out[model] = {"conditions": len(mine), "drives": sum(r["drives"] for r in mine), "fraction": sum(r["drives"] for r in mine) / len(mine)}
    return out


def chart(rows: list[dict], path: str | Path) -> None:
    """A PNG: metres along the road per condition, one bar per model, the bar's metres marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(dict.fromkeys(r["model"] for r in rows))
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    cell = {(r["model"], r["condition"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(9, 0.28 * len(conditions) + 1.5))
    height = 0.8 / len(models)
    y = np.arange(len(conditions))
    for k, model in enumerate(models):
        values = [cell[(model, c)]["progress_m"] for c in conditions]
        colours = [None if cell[(model, c)]["drives"] else "lightgray" for c in conditions]
        bars = ax.barh(y + k * height, values, height, label=f"{Path(model).name} (drives in {sum(cell[(model, c)]['drives'] for c in conditions)} of {len(conditions)})")
        for bar, colour in zip(bars, colours):
            if colour:
                bar.set_hatch("//")
    ax.axvline(rows[0]["bar_progress_m"], color="black", linewidth=0.8, linestyle="--")
    ax.set_yticks(y + height * (len(models) - 1) / 2, conditions, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(f"metres along the road in {rows[0]['steps']} steps (hatched: fails the bar)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def result(rows: list[dict], world=None) -> dict:
    """The rows, their summary and the bar; with ``world``, the [sim] settings the conditions changed."""
    from robot_bridge.tomlconfig import to_dict

    out = {"bar": {**BAR, "progress_m": rows[0]["bar_progress_m"]}, "rows": rows, "summary": summary(rows)}
    if world is not None:
        out["world"] = to_dict(world)
    return out
