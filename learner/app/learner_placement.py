"""Where a training run's learner runs: in the ``phased-amp train`` process, or as a Ray task the cluster
places (on a node with a GPU when the learner wants CUDA and this machine has none)."""
from __future__ import annotations

import signal
from pathlib import Path
from typing import Any, Callable

import ray

from learner.app.config import TrainConfig
from learner.app.stop_signals import signals_as_interrupt

PLACEMENTS = ("auto", "driver", "cluster")


def choose_placement(config: TrainConfig, local_cuda: bool, cluster_gpus: float) -> str:
    """``driver`` or ``cluster`` for ``run.learner_placement``: ``auto`` is ``cluster`` where the learner
    wants CUDA (``run.device`` cuda[:N], or auto with a GPU in the cluster) and this process sees none."""
    rc = config.run
    if rc.learner_placement != "auto":
        return rc.learner_placement
    wants_cuda = rc.device.startswith("cuda") or (rc.device == "auto" and cluster_gpus >= 1)
    return "cluster" if wants_cuda and not local_cuda and cluster_gpus >= 1 else "driver"


def learner_task_options(config: TrainConfig, cluster_gpus: float) -> dict[str, Any]:
    """Ray resources of the learner task: a GPU where it should use one, no CPU slot (it takes turns with
    its rollout actors, which hold the CPUs)."""
    device = config.run.device
    gpu = device.startswith("cuda") or (device == "auto" and cluster_gpus >= 1)
    return {"num_gpus": 1 if gpu else 0, "num_cpus": 0, "max_retries": 0}


def _run_remotely(config_dict: dict, run_dir: str, resume: bool) -> dict[str, Any]:
    from learner.app.training import run_training  # in the task's process

    return run_training(TrainConfig.from_dict(config_dict), Path(run_dir), resume)


_learner_task = ray.remote(_run_remotely)


def run_on_cluster(config: TrainConfig, run_dir: Path, resume: bool, cluster_gpus: float,
                   log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the learner as a Ray task and wait for its summary. Ctrl-C or SIGTERM here is passed on as
    Ray's cancel, which the learner takes like its own Ctrl-C: it finishes the step and checkpoints."""
    options = learner_task_options(config, cluster_gpus)
    log(f"learner placed by Ray ({'a GPU' if options['num_gpus'] else 'no GPU'}); "
        f"its run folder {run_dir} is written on the node it lands on")
    ref = _learner_task.options(**options).remote(config.to_dict(), str(Path(run_dir).absolute()), resume)
    with signals_as_interrupt() as received:
        try:
            return ray.get(ref)
        except KeyboardInterrupt:
            log("stopping: the learner finishes its step and writes a checkpoint")
            ray.cancel(ref, recursive=False)  # its actors' calls in flight must finish for the step to save
            ready, _ = ray.wait([ref], timeout=600)
            signum = received() or signal.SIGINT
            try:
                summary = ray.get(ready[0]) if ready else cancelled_summary(signum)
            except (ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError):
                summary = cancelled_summary(signum)
            return {**summary, "signal": int(signum)} if summary.get("interrupted") else summary


def cancelled_summary(signum: int) -> dict[str, Any]:
    """The summary of a learner task that was cancelled before it could return its own: where it ran and
    how far it got are unknown here (its run folder's last checkpoint says)."""
    return {"interrupted": True, "signal": int(signum), "gave_up": None, "steps": None, "learner_pid": None}
