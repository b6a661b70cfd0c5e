"""``--engine ray``: each run a Ray Tune trial, on this machine or on a Ray cluster.

A trial trains in a scratch folder of its own. At each evaluation the whole run folder
(evals.csv, config.json, checkpoint.pt, best.pt, replay.npz, tensorboard/) goes into a Tune
checkpoint, and a trial that starts with one (a trial moved off a lost node, or an experiment
restored after its driver died) restores the folder and continues through ``train``'s resume
path; nothing lives only in the scratch folder. When every trial is done, each run folder is
laid out under ``--out`` as the local engine lays it out, so ``dqnbot plot`` reads either alike.

Running the same command again after the driver died restores the experiment
(``Tuner.restore(..., resume_errored=True)``); the experiment is named after the runs it holds,
so another set of runs starts an experiment of its own.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from agent.callbacks import Callback
from agent.runs import RunSpec, pending, prepare
from robot_bridge.errors import UserError

OBJECT_STORE_BYTES = 128 * 2**20  # run folders travel through storage, not the object store
REPORTED = ("env_steps", "updates", "wall_s", "score", "paper_score", "far_fraction", "collisions_per_1000", "progress_m", "best_score")


def experiment_name(runs: list[RunSpec]) -> str:
    described = json.dumps([r.as_dict() for r in sorted(runs, key=lambda r: (r.group, r.seed))], sort_keys=True)
    return "dqnbot-" + hashlib.sha256(described.encode()).hexdigest()[:12]


class ReportToTune(Callback):
    """Each evaluation, and the end, as a Tune result with the run folder as its checkpoint.
    Called after the built-in callbacks, so checkpoint.pt of that evaluation is in the folder."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir

    def on_start(self, run) -> None:
        import ray

        self.resumed_from = run.step  # > 0: this trial continued from a checkpoint
        self.node_id = ray.get_runtime_context().get_node_id()

    def report(self, row: dict, done: bool) -> None:
        from ray import tune

        metrics = {key: float(row[key]) for key in REPORTED if row.get(key) not in (None, "")}
        metrics.update(resumed_from=self.resumed_from, node_id=self.node_id, done=done)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(str(self.run_dir)))

    def on_evaluation(self, run, row: dict) -> None:
        self.report(row, done=False)

    def on_end(self, run, finished: bool) -> None:
        if finished:
            self.report({"env_steps": run.step, "updates": run.agent.updates, "wall_s": run.wall_s}, done=run.step >= run.config.total_steps)


def trial(params: dict) -> None:
    """One run as a Tune trial (the function trainable)."""
    from ray import tune

    from agent.train import train

    spec = RunSpec.from_dict(params["run"])
    os.environ["DQNBOT_TORCH_THREADS"] = str(params["threads"])  # Ray sets OMP_NUM_THREADS only where unset
    scratch = Path(tempfile.mkdtemp(prefix="dqnbot-trial-"))
    run_dir = scratch / spec.folder.name
    try:
        checkpoint = tune.get_checkpoint()
        if checkpoint is not None:
            checkpoint.to_directory(str(run_dir))
        config = None if checkpoint is not None else spec.train_config()
        train(config, run_dir, device=params["device"], resume=checkpoint is not None, show_progress=False, callbacks=[ReportToTune(run_dir)])
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _start_ray(address: str | None, temp_dir: Path) -> None:
    import ray

    options = {"log_to_driver": False, "include_dashboard": False, "configure_logging": False}
    if address is None:  # a cluster of this machine alone, sized for a small one
        ray.init(object_store_memory=OBJECT_STORE_BYTES, _temp_dir=str(temp_dir), **options)
    else:
        ray.init(address=address, **options)


def run_ray(runs: list[RunSpec], out: Path, device: str = "cpu", show_progress: bool = True, address: str | None = None,
            storage: str | None = None, cpus_per_run: float = 1, gpus_per_run: float = 0, max_failures: int = 3) -> None:  # fmt: skip
    """Every run not yet done in ``out`` as a Tune trial; then each run folder laid out in ``out``."""
    try:
        import ray
        from ray import tune
    except ImportError:
        raise UserError('--engine ray needs Ray Tune: pip install "dqnbot[ray]"') from None
    if cpus_per_run <= 0 or gpus_per_run < 0:
        raise UserError(f"--cpus-per-run must be positive and --gpus-per-run at least 0, got {cpus_per_run} and {gpus_per_run}")
    if gpus_per_run > 0:
        device = "cuda"
    prepare(runs)
    storage = storage or str(out / ".ray")  # hidden: dqnbot plot skips it
    if "://" not in storage:
        storage = str(Path(storage).resolve())  # Tune takes absolute paths or URIs
    name = experiment_name(runs)
    experiment = f"{storage.rstrip('/')}/{name}"
    todo = pending(runs)
    # A fresh temp dir each time: a stale ray_current_cluster file would make ray.init join a dead cluster.
    temp_dir = Path(tempfile.mkdtemp(prefix="dqnbot-ray-"))
    _start_ray(address, temp_dir)
    try:
        trainable = tune.with_resources(trial, {"cpu": cpus_per_run, "gpu": gpus_per_run})
        if tune.Tuner.can_restore(experiment):
            tuner = tune.Tuner.restore(experiment, trainable, resume_errored=True)
        elif todo:
            tuner = tune.Tuner(
                trainable,
                param_space={"run": tune.grid_search([r.as_dict() for r in todo]), "device": device, "threads": max(1, int(cpus_per_run))},
                tune_config=tune.TuneConfig(trial_dirname_creator=lambda t: f"{t.config['run']['group']}-seed{t.config['run']['seed']}-{t.trial_id}"),
                run_config=tune.RunConfig(
                    name=name, storage_path=storage, verbose=1 if show_progress else 0,
                    failure_config=tune.FailureConfig(max_failures=max_failures), checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                ),
            )  # fmt: skip
        else:
            return
        results = tuner.fit()
    finally:
        ray.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
    failed = []
    for result in results:
        spec = RunSpec.from_dict(result.config["run"])
        if result.error is not None or result.checkpoint is None:
            failed.append(f"{spec.label} ({type(result.error).__name__ if result.error else 'no checkpoint'})")
            continue
        if spec.folder.exists():
            shutil.rmtree(spec.folder)
        result.checkpoint.to_directory(str(spec.folder))
    if failed:
        raise UserError(f"runs failed: {'; '.join(failed)}; run the same command again to resume them from their checkpoints")
