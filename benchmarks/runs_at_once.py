"""Benchmark of an experiment's runs at once: training env steps/s of one run alone and of two runs training
together on this machine's local Ray (as ``phased-amp experiment`` trains them), at each physics-thread
count per actor, so the throughput of each way of sharing the cores is measured side by side."""
from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import ray

from actors.ray_setup import start_ray
from benchmarks.scaling import SKIP, STEPS_PER_SECOND, available_cores, steady_rate, train_records
from learner.app.config import TrainConfig, preset_config

#: (runs at once, physics threads per run's actor): alone as `train` runs, then two at once as the
#: experiment trains them (the preset's 2 threads each), then two at once with the cores split between
#: the runs' actors (1 thread each).
SETTINGS = ((1, 2), (2, 2), (2, 1))
TAIL = 2  # steps left out at the end: the checkpointing last, and one where the other run may have ended


def _train(config_dict: dict, run_dir: str) -> list[dict[str, Any]]:
    """One uninterrupted train() call (a checkpoint only at its end); its metrics records."""
    return train_records(TrainConfig.from_dict(config_dict), Path(run_dir))


# As the experiment's run task: no CPU of its own; each run's rollout actor holds one.
_train_task = ray.remote(num_cpus=0, max_retries=0)(_train)


def setting_figures(tmp: Path, runs: int, sim_threads: int, measured_steps: int, motion: str,
                    envs_per_actor: int, horizon: int) -> dict[str, float]:
    """``runs`` runs of the default preset (seeds 0, 1, ...) trained at once as Ray tasks: each run's
    steady env steps/s (the first SKIP and last TAIL steps left out) and their sum."""
    iterations = SKIP + measured_steps + TAIL
    refs = []
    for seed in range(runs):
        run_dir = tmp / f"at-once-{runs}-threads-{sim_threads}-s{seed}"
        config = preset_config("default", iterations=iterations, out=str(run_dir), seed=seed, motion=motion,
                               envs_per_actor=envs_per_actor, horizon=horizon, sim_threads=sim_threads,
                               checkpoint_every=iterations, tensorboard=False)
        refs.append(_train_task.remote(config.to_dict(), str(run_dir)))
    # steady_rate leaves out the last record itself, so it gets all but TAIL - 1 of them
    rates = [steady_rate(records[:len(records) - TAIL + 1]) for records in ray.get(refs)]
    name = f"runs_at_once_{runs}_sim_threads_{sim_threads}"
    figures = {f"{name}_run_{i}_env_steps_per_s": rate for i, rate in enumerate(rates)}
    figures[f"{name}_env_steps_per_s"] = sum(rates)
    return figures


def run_benchmark(seconds: float = 2.0, settings: tuple[tuple[int, int], ...] = SETTINGS, motion: str = "walk",
                  envs_per_actor: int = 64, horizon: int = 64) -> dict[str, Any]:
    """Flat dict. For each (runs K, sim threads T) setting: ``runs_at_once_K_sim_threads_T_env_steps_per_s``
    (the sum over its K runs of each run's steady env steps/s, a real Trainer per run in a Ray task, as the
    experiment runs them), each run's own figure, and ``..._over_alone`` against the first setting (one
    run alone). ``2 x seconds`` measured learner steps per run (at least 3); the default preset's batch
    (64 envs x 64 steps) on ``motion``."""
    measured_steps = max(3, math.ceil(STEPS_PER_SECOND * seconds))
    figures: dict[str, Any] = {"runs_at_once_cores": available_cores(), "runs_at_once_measured_steps": measured_steps,
                               "runs_at_once_batch_transitions": envs_per_actor * horizon}
    with tempfile.TemporaryDirectory() as tmp_name:
        started = start_ray(num_cpus=max(runs for runs, _ in settings))  # one CPU per run's actor
        try:
            for runs, threads in settings:
                figures.update(setting_figures(Path(tmp_name), runs, threads, measured_steps, motion,
                                               envs_per_actor, horizon))
        finally:
            if started:
                ray.shutdown()
    alone = figures[f"runs_at_once_{settings[0][0]}_sim_threads_{settings[0][1]}_env_steps_per_s"]
    for runs, threads in settings:
        name = f"runs_at_once_{runs}_sim_threads_{threads}"
        figures[f"{name}_over_alone"] = figures[f"{name}_env_steps_per_s"] / alone
    return figures
