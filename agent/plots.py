"""The paper's figures: scores per evaluation (Figure 6) and a trajectory on the map (Figure 7)."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from sim.render import to_pixels
from sim.track import Track


def draw_path(image: np.ndarray, track: Track, path: np.ndarray, thickness: int = 2) -> np.ndarray:
    """The robot's path (N, 2+) drawn on a map image, coloured from blue (start) to red (end)."""
    if len(path) < 2:
        return image
    pixels = to_pixels(track, image.shape[0], path[:, :2])
    colours = cv2.applyColorMap(np.linspace(0, 255, len(path) - 1).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
    for (a, b), colour in zip(zip(pixels[:-1], pixels[1:]), colours):
        if np.abs(a - b).max() < image.shape[0] / 10:  # a restart is a jump, not a path
            cv2.line(image, tuple(map(int, a)), tuple(map(int, b)), tuple(map(int, colour)), thickness, cv2.LINE_AA)
    return image


def read_evals(path: str | Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def collapses(scores: list[float], ratio: float = 0.3) -> int:
    """Evaluations that fall below ``ratio`` of the best score so far (the paper's collapse)."""
    from agent.best_target import collapse_threshold

    count, best = 0, None
    for score in scores:
        if best is not None and score < collapse_threshold(best, ratio):
            count += 1
        best = score if best is None else max(best, score)
    return count


def load_runs(root: str | Path) -> dict[str, dict[int, list[dict]]]:
    """Every run folder under ``root`` (any depth, hidden folders such as the Ray engine's
    storage left out), grouped by method (agent.reproduce's names), or, under a sweep's
    folder, by the sweep's point (the folder above each seed's): {group: {seed: rows of evals.csv}}."""
    import json

    from agent.reproduce import method_of

    root = Path(root)
    by_folder = (root / "sweep.toml").exists()
    runs: dict[str, dict[int, list[dict]]] = {}
    for evals in sorted(root.rglob("evals.csv")):
        if any(part.startswith(".") for part in evals.relative_to(root).parts):
            continue
        config_file = evals.parent / "config.json"
        config = json.loads(config_file.read_text()) if config_file.exists() else {"dqn": {"method": "unknown"}}
        rows = read_evals(evals)
        if rows:
            by_seed = runs.setdefault(evals.parent.parent.name if by_folder else method_of(config), {})
            by_seed[int(config.get("seed", len(by_seed)))] = rows
    return runs


METRICS = {"paper_score": "paper score", "score": "score as trained", "progress_m": "metres along the road"}


def _series(rows: list[dict], metric: str) -> list[float]:
    return [float(r[metric]) for r in rows]


def summary(runs: dict[str, dict[int, list[dict]]], max_score: float, metric: str = "paper_score", ratio: float = 0.3) -> list[dict]:
    """The results table: one row per method, each figure averaged over seeds; collapses are
    evaluations below ``ratio`` of the running best by ``metric``."""
    from agent.evaluation import drives

    table = []
    for method, by_seed in sorted(runs.items()):
        per_seed = list(by_seed.values())
        scores = [_series(rows, "paper_score") for rows in per_seed]
        progress = [_series(rows, "progress_m") for rows in per_seed]
        first_90 = [next((i + 1 for i, s in enumerate(run) if s >= 0.9 * max_score), None) for run in scores]
        reached = [f for f in first_90 if f is not None]
        at_bar = [next((i + 1 for i, r in enumerate(rows) if drives(r)), None) for rows in per_seed]
        reached_bar = [f for f in at_bar if f is not None]
        table.append({
            "method": method, "seeds": len(scores), "evaluations": min(len(s) for s in scores),
            "final": float(np.mean([s[-1] for s in scores])), "best": float(np.mean([max(s) for s in scores])),
            "last5": float(np.mean([np.mean(s[-5:]) for s in scores])),
            "collapses": sum(collapses(_series(rows, metric), ratio) for rows in per_seed),
            "first_90": f"{np.mean(reached):.1f} ({len(reached)}/{len(scores)} seeds)" if reached else "never",
            "first_at_bar": f"{np.mean(reached_bar):.1f} ({len(reached_bar)}/{len(scores)} seeds)" if reached_bar else "never",
            # A high paper score can be earned by rocking in place: say how far the robot drove.
            "final_progress_m": float(np.mean([p[-1] for p in progress])), "best_progress_m": float(np.mean([max(p) for p in progress])),
            "last5_progress_m": float(np.mean([np.mean(p[-5:]) for p in progress])),
            "last5_backward": float(np.mean([np.mean(_series(rows[-5:], "backward_fraction")) for rows in per_seed])),
        })  # fmt: skip
    return table


def paired_difference(runs: dict[str, dict[int, list[dict]]], method: str, baseline: str, metric: str = "progress_m", ratio: float = 0.3,
                      resamples: int = 10_000, seed: int = 0) -> dict:  # fmt: skip
    """``method`` minus ``baseline`` on the seeds both ran (identical runs until a first restore),
    per seed: the mean metres along the road of the last five evaluations, and the collapses by
    ``metric``; each with the mean difference and a bootstrap 95 % interval over seeds."""
    seeds = sorted(set(runs[method]) & set(runs[baseline]))
    if not seeds:
        raise ValueError(f"{method} and {baseline} share no seed")
    rng = np.random.default_rng(seed)
    result: dict = {"method": method, "baseline": baseline, "seeds": seeds}
    measures = {
        "last5_progress_m": lambda rows: float(np.mean(_series(rows[-5:], "progress_m"))),
        "collapses": lambda rows: float(collapses(_series(rows, metric), ratio)),
    }
    for name, measure in measures.items():
        differences = np.array([measure(runs[method][s]) - measure(runs[baseline][s]) for s in seeds])
        means = differences[rng.integers(0, len(seeds), (resamples, len(seeds)))].mean(axis=1)
        low, high = np.percentile(means, [2.5, 97.5])
        result[name] = {"per_seed": differences.tolist(), "mean": float(differences.mean()), "ci95": [float(low), float(high)]}
    return result


def summary_text(table: list[dict], paired: list[dict]) -> str:
    """``summary``'s rows and ``paired_difference``'s comparisons, a line each."""
    lines = [
        f"{row['method']}: {row['seeds']} seeds, {row['evaluations']} evaluations | final {row['final']:.0f} | best {row['best']:.0f} | "
        f"last 5 {row['last5']:.0f} | collapses {row['collapses']} | first at 90 % of max: {row['first_90']} | "
        f"first at the bar: {row['first_at_bar']} | along the road: final {row['final_progress_m']:.1f} m, best {row['best_progress_m']:.1f} m, "
        f"last 5 {row['last5_progress_m']:.1f} m, {100 * row['last5_backward']:.0f} % backward"
        for row in table
    ]
    for pair in paired:
        progress, falls = pair["last5_progress_m"], pair["collapses"]
        lines.append(f"{pair['method']} - original, {len(pair['seeds'])} paired seeds: last-5 metres {progress['mean']:+.1f} "
                     f"(95 % interval {progress['ci95'][0]:+.1f} to {progress['ci95'][1]:+.1f}); collapses {falls['mean']:+.2f} per run "
                     f"({falls['ci95'][0]:+.2f} to {falls['ci95'][1]:+.2f})")  # fmt: skip
    return "\n".join(lines)


def plot_scores(runs: dict[str, dict[int, list[dict]]], out: str | Path, max_score: float | None = None, metric: str = "paper_score") -> None:
    """Figure 6: ``metric`` per evaluation, mean and min-max band over seeds, one panel per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in ("original", "best-target") if m in runs] + sorted(set(runs) - {"original", "best-target"})
    if not methods:
        raise ValueError("no runs with evaluations found")
    fig, axes = plt.subplots(1, len(methods), figsize=(6 * len(methods), 4.2), sharey=True, squeeze=False)
    titles = {"original": "(a) original DQN", "best-target": "(b) DQN keeping the best target network",
              "best-target-progress": "(c) keeping the best target, by metres driven"}  # fmt: skip
    for ax, method in zip(axes[0], methods):
        length = min(len(rows) for rows in runs[method].values())
        values = np.array([_series(rows[:length], metric) for rows in runs[method].values()])
        x = np.arange(1, length + 1)
        for run in values:
            ax.plot(x, run, color="gray", alpha=0.35, lw=0.8)
        ax.fill_between(x, values.min(0), values.max(0), alpha=0.25, label="min-max over seeds")
        ax.plot(x, values.mean(0), lw=2, label=f"mean of {len(values)} seeds")
        if max_score and metric == "paper_score":
            ax.axhline(max_score, color="k", ls=":", lw=1, label="maximum possible")
        ax.set_title(titles.get(method, method))
        ax.set_xlabel("evaluation (test run)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel({"paper_score": "accumulated reward in the test run"}.get(metric, f"{METRICS[metric]} in the test run"))
    axes[0][0].legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def plot_trajectory(track: Track, path: np.ndarray, out: str | Path, title: str = "") -> None:
    """Figure 7: the path on the map, coloured by time, walls and centre line drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.render import base_map

    arena = track.config.arena_m
    fig, ax = plt.subplots(figsize=(6.4, 6))
    ax.imshow(base_map(track), extent=(0, arena, 0, arena))
    breaks = np.flatnonzero(np.hypot(*np.diff(path[:, :2], axis=0).T) > 0.3) + 1  # restarts
    t = np.arange(len(path))
    for segment, times in zip(np.split(path, breaks), np.split(t, breaks)):
        points = ax.scatter(segment[:, 0], segment[:, 1], c=times, cmap="turbo", s=4, vmin=0, vmax=len(path))
    fig.colorbar(points, ax=ax, label="step")
    ax.set_xlim(0, arena)
    ax.set_ylim(0, arena)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
