"""A training run's folder: its config.json, endpoints.json, the metrics a resumed run forgets, the
partial files a killed save left, and the check that a resumed run computes what its checkpoint did."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from learner.app.checkpoint import CheckpointError, load_latest_checkpoint, remove_partial_checkpoints
from learner.app.config import HOSTING_FIELDS, TrainConfig, differing_fields
from learner.app.files import write_atomic
from learner.app.monitoring import read_metrics


def read_resume_state(run_dir: Path, config: TrainConfig) -> dict[str, Any]:
    """The newest checkpoint of ``run_dir`` that loads (newer broken ones are skipped, saying why),
    checked to belong to ``config``; reads only."""
    _, state = load_latest_checkpoint(run_dir)
    check_same_run(TrainConfig.from_dict(state["config"]), config, run_dir)
    return state


def write_run_folder(run_dir: Path, config: TrainConfig) -> None:
    """Write ``config.json`` and ``motions.json`` and remove what killed saves left behind; the caller holds
    the folder's lock (:func:`learner.app.run_lock.lock_run_folder`, which creates the folder)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir / "config.json")
    write_atomic(run_dir / "motions.json", json.dumps(motions_record(config), indent=2) + "\n")
    for partial in remove_partial_checkpoints(run_dir):
        print(f"removed {partial}: the partial file of a save that did not finish", flush=True)


def motions_record(config: TrainConfig) -> dict[str, Any]:
    """What the run's motions resolved to: every clip file with its sha256, weight, share, mirror flag,
    frame rate, duration, path speed and turning range, so a run names the data it trained on."""
    from motions import describe, load_motions

    dataset = load_motions(config.env.motions)
    return {"motions": list(config.env.motions), "mirror_clips": config.env.mirror_clips,
            "clips": describe(dataset)}


def drop_metrics_from(path: Path, step: int) -> None:
    """Forget the metrics of steps ``>= step`` (logged after the checkpoint a run resumes from, before a
    crash; step 0: all, for a fresh run in the folder of one that died before its first checkpoint)."""
    if not path.exists():
        return
    kept = [r for r in read_metrics(path) if r.get("step", 0) < step]
    write_atomic(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))


def write_endpoints(run_dir: Path, endpoints: dict[str, str]) -> None:
    write_atomic(run_dir / "endpoints.json", json.dumps(endpoints, indent=2) + "\n")


def check_same_run(saved: TrainConfig, current: TrainConfig, run_dir: Path) -> None:
    """CheckpointError naming the differing fields unless ``current`` computes what ``saved`` did."""
    diff = differing_fields(saved, current, ignore_run=HOSTING_FIELDS)
    if diff:
        raise CheckpointError(f"{run_dir}: --resume with a configuration that differs from the checkpoint's "
                              f"in {diff}")
