"""One grid run, as a Ray task: train (or resume) the run, evaluate it, export its policy and write the
small files an experiment keeps (``result.json``, ``curves.csv``)."""
from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path
from typing import Any, Sequence

import ray

from learner.app.checkpoint import export_policy, list_checkpoints
from learner.app.config import TrainConfig
from learner.app.evaluate import evaluate_run
from learner.app.files import write_atomic, write_json_atomic
from learner.app.plots import plot_curves, read_metrics_records
from learner.app.run_lock import lock_run_folder

RESULT_FILE = "result.json"
CURVES_FILE = "curves.csv"
POLICY_DIR = "policy"
#: The metrics.jsonl columns an experiment's figures and tables read, per learner step.
CURVE_KEYS = ("step", "env_steps", "progress", "phase", "w_task", "w_style", "w_task_scheduled",
              "w_style_scheduled", "ma_task", "ma_style", "disc_loss", "disc_agent_acc", "disc_demo_acc",
              "task_reward_mean", "style_reward_mean", "episode_length_mean", "fall_rate", "iteration_seconds")


class RunFailed(RuntimeError):
    """A grid run stopped before its last step (interrupted, or its actors kept dying)."""


def training_summary(records: Sequence[dict], iterations: int) -> dict[str, Any]:
    """What a finished run's metrics say about its training: env steps, seconds, the discriminator over
    the last 10 % of the steps, the final weights and when the episode length first passed 150 / 270."""
    tail = [r for r in records if r.get("step", -1) >= math.floor(0.9 * iterations)]

    def mean(key: str, rows: Sequence[dict]) -> float | None:
        values = [r[key] for r in rows if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
        return sum(values) / len(values) if values else None

    def first_pass(length: float) -> int | None:
        return next((r["env_steps"] for r in records if (r.get("episode_length_mean") or 0) > length), None)

    seconds = sum(r.get("iteration_seconds") or 0.0 for r in records)
    last = records[-1] if records else {}
    env_steps = last.get("env_steps", 0)
    return {"steps": len(records), "env_steps": env_steps, "train_seconds": seconds,
            "env_steps_per_s": env_steps / seconds if seconds > 0 else None,
            "disc_agent_acc_last10": mean("disc_agent_acc", tail), "disc_demo_acc_last10": mean("disc_demo_acc", tail),
            "disc_loss_last10": mean("disc_loss", tail), "style_reward_last10": mean("style_reward_mean", tail),
            "final_weights": {k: last.get(k) for k in ("w_task", "w_style", "w_task_scheduled", "w_style_scheduled",
                                                       "phase")},
            "episode_length_150_after_env_steps": first_pass(150), "episode_length_270_after_env_steps": first_pass(270)}


def curves_csv(records: Sequence[dict]) -> str:
    """The CURVE_KEYS columns of ``records`` as CSV (empty cells for missing values)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CURVE_KEYS)
    for r in records:
        writer.writerow(["" if r.get(k) is None else r[k] for k in CURVE_KEYS])
    return out.getvalue()


def read_curves(path: Path) -> list[dict[str, Any]]:
    """``curves.csv`` back as records (numbers as floats, the phase as text, empty cells as None)."""
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            rows.append({k: (v if k == "phase" else (float(v) if v not in ("", None) else None))
                         for k, v in row.items()})
    return rows


def train_and_evaluate(config_dict: dict, run_dir: str, identity: dict, eval_episodes: int,
                       probe_episodes: int = 0) -> dict[str, Any]:
    """Train the run in ``run_dir`` to its last step (resuming its checkpoints if it has some), evaluate
    its policy, export it, and write ``result.json`` last; returns the result. RunFailed if the run
    stopped early (its checkpoints stay, so the next attempt resumes it); RunFolderBusy if another process
    holds the run folder (another experiment command on the same folder trains it)."""
    from learner.app.trainer import Trainer  # imported in the task's process

    config, folder = TrainConfig.from_dict(config_dict), Path(run_dir)
    with lock_run_folder(folder):  # the whole task: training, evaluation, export and result.json
        finished = read_result(folder)
        if finished is not None:  # another experiment command finished it since this one looked
            return finished
        resume = bool(list_checkpoints(folder))
        trainer = Trainer(config, folder, resume=resume, quiet=True)
        try:
            summary = trainer.train()
        finally:
            trainer.close()
        if summary["gave_up"] or summary["interrupted"]:
            raise RunFailed(f"{identity['name']}: {summary['gave_up'] or 'interrupted'} (step {summary['steps']})")
        trained = time.monotonic()
        records = read_metrics_records(folder / "metrics.jsonl")
        plot_curves(folder / "metrics.jsonl", folder / "curves.png", total_steps=config.run.iterations,
                    warmup_end=config.balancer.warmup_end, transition_end=config.balancer.transition_end)
        evaluation = evaluate_run(folder, episodes=eval_episodes, seed=0, probe_episodes=probe_episodes)
        export_policy(folder, folder / POLICY_DIR)
        write_atomic(folder / CURVES_FILE, curves_csv(records))
        result = {**identity, "resumed": resume, "training": training_summary(records, config.run.iterations),
                  "eval": evaluation, "after_training_seconds": time.monotonic() - trained}
        write_json_atomic(folder / RESULT_FILE, result)
        return result


#: The task: no CPU of its own, as the learner and its rollout actors take turns (synchronous sampling):
#: each actor's CPU is the run's share, and the runner bounds how many runs go at once.
train_and_evaluate_task = ray.remote(num_cpus=0, max_retries=0)(train_and_evaluate)


def read_result(run_dir: Path) -> dict[str, Any] | None:
    """A finished run's ``result.json``, None if the run has not finished (or the file is torn)."""
    try:
        return json.loads((Path(run_dir) / RESULT_FILE).read_text())
    except (OSError, ValueError):
        return None
