"""One training run from a validated config, in this process: the Trainer built, trained, closed and its
curves drawn (what ``phased-amp train`` runs, here or as the cluster-placed learner task)."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import ray

from learner.app.config import TrainConfig
from learner.app.files import write_atomic
from learner.app.plots import plot_curves
from learner.app.run_lock import lock_run_folder


def run_training(config: TrainConfig, run_dir: Path, resume: bool, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train ``config`` in ``run_dir`` (continuing its checkpoints if ``resume``) and return the
    summary (``Trainer.train``'s, plus ``device``, ``learner_pid``, ``learner_node`` and ``curves``).
    CheckpointError / ConfigError for what stops it from starting, OSError for a failed write."""
    from learner.app.trainer import Trainer

    trainer = Trainer(config, run_dir, resume=resume)
    with lock_run_folder(run_dir):  # the Trainer's lock, held on past its close() for summary.json and curves
        log(f"run folder {run_dir}  ({config.run.actors} actors x {config.run.envs_per_actor} envs, "
            f"{config.run.iterations} steps, schedule {config.balancer.schedule}, preset {config.preset}, "
            f"learner on {trainer.device})")
        if trainer.endpoints.get("learner_metrics"):
            log(f"metrics: learner http://{trainer.endpoints['learner_metrics']}/metrics, "
                f"balancer http://{trainer.endpoints['balancer_metrics']}/metrics")
        try:
            summary = trainer.train()  # Ctrl-C finishes the current step and checkpoints (see Trainer.train)
        finally:
            trainer.close()
        summary = {**summary, "device": str(trainer.device), "learner_pid": os.getpid(),
                   "learner_node": ray.get_runtime_context().get_node_id() if ray.is_initialized() else None,
                   "curves": None}
        if (run_dir / "summary.json").is_file() and not summary["gave_up"] and not summary["interrupted"]:
            saved = json.loads((run_dir / "summary.json").read_text())
            where = {k: summary[k] for k in ("device", "learner_pid", "learner_node")}
            write_atomic(run_dir / "summary.json", json.dumps({**saved, **where}, indent=2, default=float) + "\n")
        if not summary["gave_up"] and not summary["interrupted"]:
            summary["curves"] = str(plot_curves(run_dir / "metrics.jsonl", run_dir / "curves.png",
                                                total_steps=config.run.iterations,
                                                warmup_end=config.balancer.warmup_end,
                                                transition_end=config.balancer.transition_end))
        return summary
