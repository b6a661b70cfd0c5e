"""Does a preset learn to drive, and how fast? Several seeds, each on a wall-time budget.

The bar: one evaluation of 5,000 steps with at least 90 % far steps, at most 2 collisions per
1,000 steps and at least 50 m of forward progress along the road. With ``--suite``, each seed's
best network then goes through the robustness suite (``dqnbot robustness``): the robust
preset's goal is a network that drives in at least 90 % of its conditions and meets the bar on
the plain figure-8. Prints one JSON line per seed and a summary line; writes the curves to a
PNG. Runs resume: a second call continues each seed to ``--minutes``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

from agent import robustness  # noqa: E402
from agent.evaluation import drives  # noqa: E402


def plot(runs: dict[int, list[dict]], out: Path, preset: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for seed, rows in runs.items():
        t = [float(r["wall_s"]) / 60 for r in rows]
        axes[0].plot(t, [float(r["paper_score"]) for r in rows], marker=".", label=f"seed {seed}")
        axes[1].plot(t, [100 * float(r["far_fraction"]) for r in rows], marker=".")
        axes[2].plot(t, [float(r["progress_m"]) for r in rows], marker=".")
    axes[0].set_ylabel("paper score (5,000-step evaluation)")
    axes[1].set_ylabel("far steps (%)")
    axes[1].axhline(90, color="gray", ls="--")
    axes[2].set_ylabel("progress along the road (m)")
    axes[2].axhline(50, color="gray", ls="--")
    for ax in axes:
        ax.set_xlabel("wall time (min)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"{preset} preset: evaluations during training, one 2-core CPU")
    fig.tight_layout()
    fig.savefig(out, dpi=100)


def robustness_of(run_dir: Path, suite: str, workers: int) -> dict:
    """The run's best network through the suite, kept in the run folder once its training is done."""
    done = run_dir / f"suite-{suite}.json"
    if done.exists() and done.stat().st_mtime >= (run_dir / "best.pt").stat().st_mtime:
        rows = json.loads(done.read_text())["rows"]
    else:
        rows = robustness.run_suite([str(run_dir)], robustness.suite(suite), workers=workers)
        done.write_text(json.dumps(robustness.result(rows), indent=1))
    driven = sum(r["drives"] for r in rows)
    plain = next(r for r in rows if r["condition"] == "plain figure-8")
    return {
        "suite_drives": driven, "suite_conditions": len(rows), "plain_drives": plain["drives"], "plain_progress_m": round(plain["progress_m"], 1),
        "failed": [r["condition"] for r in rows if not r["drives"]], "robust": plain["drives"] and driven >= 0.9 * len(rows),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--minutes", type=float, default=10.0, help="wall-time budget per seed")
    parser.add_argument("--out", default="runs/learning-curve", help="folder for the runs")
    parser.add_argument("--png", default="docs/img/fast_preset_learning.png")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--preset", default="fast", help="fast (default) or robust")
    parser.add_argument("--suite", choices=("standard", "edges", "tiny"), help="score each seed's best network with this robustness suite (one with the plain figure-8, the goal's reference)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the suite")
    args = parser.parse_args()

    from agent.config import preset
    from agent.train import train

    runs: dict[int, list[dict]] = {}
    reached = robust = 0
    for seed in args.seeds:
        run_dir = Path(args.out) / f"seed{seed}"
        config = preset(args.preset, {"seed": seed, "max_minutes": args.minutes})
        resume = (run_dir / "checkpoint.pt").exists()  # a run from an earlier call continues to --minutes
        result = train(config, run_dir, device=args.device, resume=resume, show_progress=False, extend={"max_minutes": args.minutes})
        with open(run_dir / "evals.csv") as f:
            rows = list(csv.DictReader(f))
        runs[seed] = rows
        first = next((r for r in rows if drives(r)), None)
        reached += first is not None
        best = max(rows, key=lambda r: float(r["paper_score"])) if rows else {}
        suite = robustness_of(run_dir, args.suite, args.workers) if args.suite else {}
        robust += bool(suite.get("robust"))
        print(json.dumps({
            "bench": "learning_curve", "preset": args.preset, "seed": seed, "minutes": args.minutes, **suite,
            "bar_reached_s": float(first["wall_s"]) if first else None,
            "bar_eval": {k: first[k] for k in ("far_fraction", "collisions_per_1000", "progress_m", "laps")} if first else None,
            "evals_at_bar": sum(map(drives, rows)), "evals": len(rows),
            "best_paper_score": float(best.get("paper_score", "nan")), "env_steps": result.env_steps,
            # over the whole run, which earlier calls may have trained
            "env_steps_per_s": round(result.env_steps / max(result.wall_s, 1e-9), 1), "updates_per_s": round(result.updates / max(result.wall_s, 1e-9), 1),
        }), flush=True)  # fmt: skip
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    plot(runs, Path(args.png), args.preset)
    at_bar = sum(sum(map(drives, rows)) for rows in runs.values())
    summary = f"{reached}/{len(args.seeds)} seeds reached the bar; {at_bar} of {sum(map(len, runs.values()))} evaluations at it"
    if args.suite:
        summary += f"; {robust}/{len(args.seeds)} seeds' best networks drive in at least 90 % of the {args.suite} suite and on the plain figure-8"
    print(json.dumps({"bench": "learning_curve", "summary": summary, **describe(), "png": args.png}))


if __name__ == "__main__":
    main()
