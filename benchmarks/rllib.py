"""Benchmark against RLlib: its PPO (new API stack) on ``phased_amp/HumanoidAMP-v0`` in its best 2-core setting,
then this project's default-preset Trainer for about as long, one after the other in one run on this machine."""
from __future__ import annotations

import importlib
import math
import tempfile
import time
from pathlib import Path
from typing import Any

from learner.app.config import preset_config
from learner.app.monitoring import read_metrics

RLLIB_MODULE = "ray.rllib"
INSTALL = "pip install -c constraints.txt -e '.[rllib]'"

#: The env as RLlib's env runners make it: Gymnasium imports the module (which registers the id) first.
ENV = "actors.gym_registration:phased_amp/HumanoidAMP-v0"
CPUS = 2
ENV_RUNNERS = 2
ENVS_PER_RUNNER = 16
TRAIN_BATCH = 4096
HIDDEN = (256, 256)
#: RLlib's own MuJoCo PPO example (rllib/examples/algorithms/ppo/mujoco_ppo.py): minibatches of 512, 10 epochs.
MINIBATCH = 512
EPOCHS = 10
#: RLlib's PPO samples, then learns: the learner (in this process) has both cores while the env runners wait.
LEARNER_THREADS = 2
#: Iterations left out of each side's rate (start-up: workers, imports, first passes).
RLLIB_WARMUP_ITERATIONS = 2
OURS_WARMUP_STEPS = 3


def rllib_missing(module: str = RLLIB_MODULE) -> str | None:
    """None where ``module`` imports; otherwise the one line saying why not and how to install RLlib."""
    try:
        importlib.import_module(module)
    except ImportError as exc:
        return f"bench rllib: skipped: {module} cannot be imported ({exc}); install RLlib with: {INSTALL}"
    return None


def rllib_config(env_runners: int = ENV_RUNNERS, envs_per_runner: int = ENVS_PER_RUNNER,
                 train_batch: int = TRAIN_BATCH, minibatch: int = MINIBATCH, epochs: int = EPOCHS):
    """RLlib's PPOConfig of the comparison: ``env_runners`` env runners (one CPU each) of ``envs_per_runner``
    envs (Gymnasium's SyncVectorEnv, RLlib's default), the env's own reward (the task reward), a mean-std
    observation filter, separate [256, 256] ReLU policy and value networks (no extra head layers), one local
    learner in this process."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    env = preset_config("default").env
    return (
        PPOConfig()
        .environment(env=ENV, env_config={"motion": list(env.motions),
                                          "amp_excluded_joints": list(env.amp_excluded_joints)})
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner,
                     num_cpus_per_env_runner=1, rollout_fragment_length="auto",
                     env_to_module_connector=lambda _env: MeanStdFilter())
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=train_batch, minibatch_size=minibatch, num_epochs=epochs,
                  lr=3e-4, gamma=0.99, lambda_=0.95, clip_param=0.2)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(HIDDEN), fcnet_activation="relu",
                                                   head_fcnet_hiddens=[], vf_share_layers=False))
    )


def _lifetime_env_steps(result: dict[str, Any]) -> int:
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    value = result.get(ENV_RUNNER_RESULTS, {}).get(NUM_ENV_STEPS_SAMPLED_LIFETIME)
    if value is None:
        value = result[NUM_ENV_STEPS_SAMPLED_LIFETIME]
    return int(value)


def rllib_rate(seconds: float, warmup: int = RLLIB_WARMUP_ITERATIONS, min_iterations: int = 3,
               **config_args: Any) -> tuple[float, float, int]:
    """(env steps per second, measured seconds, measured iterations) of RLlib's PPO on a fresh local Ray of
    CPUS CPUs: ``algo.train()`` timed with perf_counter, after ``warmup`` iterations, until ``seconds``
    have passed and at least ``min_iterations`` were measured."""
    import ray
    import torch

    from actors.ray_setup import start_ray

    threads = torch.get_num_threads()
    torch.set_num_threads(LEARNER_THREADS)
    owns_ray = start_ray(num_cpus=CPUS)
    try:
        algo = rllib_config(**config_args).build_algo()
        try:
            base = 0
            for _ in range(warmup):
                base = _lifetime_env_steps(algo.train())
            start, iterations, last = time.perf_counter(), 0, base
            while iterations < min_iterations or time.perf_counter() - start < seconds:
                last = _lifetime_env_steps(algo.train())
                iterations += 1
            elapsed = time.perf_counter() - start
        finally:
            algo.stop()
    finally:
        if owns_ray:
            ray.shutdown()
        torch.set_num_threads(threads)
    return (last - base) / elapsed, elapsed, iterations


def ours_rate(seconds: float, warmup: int = OURS_WARMUP_STEPS, min_steps: int = 3) -> tuple[float, float, int, float]:
    """(env steps per second, measured seconds, measured steps, wall-clock env steps per second) of the default
    preset's Trainer: ``warmup`` learner steps, then one uninterrupted ``train`` call of about ``seconds``
    (its step count from the warm-up's step time). The rate is from that call's metrics.jsonl records after its
    first (env_steps over the sum of iteration_seconds); the wall-clock rate is that call's env steps over its
    whole ``train`` time, its first step and closing checkpoint included."""
    from learner.app.trainer import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        # Checkpoints only where a train call ends: a long bound on the steps, reached by neither call.
        bound = 10**6
        cfg = preset_config("default", iterations=bound, checkpoint_every=bound, out=str(run_dir))
        trainer = Trainer(cfg, run_dir, quiet=True)
        try:
            trainer.train(until=warmup)
            warm = read_metrics(run_dir / "metrics.jsonl")
            later = warm[1:] or warm
            per_step = sum(r["iteration_seconds"] for r in later) / len(later)
            steps = max(min_steps, math.ceil(seconds / per_step)) + 1
            summary = trainer.train(until=warmup + steps)
        finally:
            trainer.close()
        records = read_metrics(run_dir / "metrics.jsonl")
    measured = [r for r in records if r["step"] > warmup]
    base = next(r["env_steps"] for r in records if r["step"] == warmup)
    seconds_measured = sum(r["iteration_seconds"] for r in measured)
    wall_rate = (measured[-1]["env_steps"] - warm[-1]["env_steps"]) / summary["wall_seconds"]
    return (measured[-1]["env_steps"] - base) / seconds_measured, seconds_measured, len(measured), wall_rate


def run_benchmark(seconds: float = 2.0, rllib_module: str = RLLIB_MODULE) -> dict[str, float]:
    """Flat dict of floats (none, after one line saying how to install RLlib, where ``rllib_module`` does
    not import):

    - ``rllib_env_steps_per_s``: RLlib's PPO (new API stack) on phased_amp/HumanoidAMP-v0, 2 env runners x 16
      envs (one CPU each) on a 2-CPU local Ray, train batch 4,096, minibatch 512 x 10 epochs, [256, 256]
      policy and value networks, the env's reward; env steps sampled (RLlib's lifetime counter) per second
      of ``algo.train()`` after the first 2 iterations, over about 10 x ``seconds`` (at least 3 iterations);
    - ``ours_env_steps_per_s``: the default preset's Trainer (1 actor x 64 envs, overlap) for about as long,
      from its metrics.jsonl records after the warm-up (env_steps over iteration_seconds), and
      ``ours_wall_env_steps_per_s``, the same call's env steps over its whole train() time;
    - ``ours_over_rllib`` = ours / RLlib (target >= 3.0);
    - ``rllib_measured_seconds``, ``ours_measured_seconds`` and the iterations / steps measured.
    """
    missing = rllib_missing(rllib_module)
    if missing is not None:
        print(missing, flush=True)
        return {}
    rllib, rllib_seconds, rllib_iterations = rllib_rate(10 * seconds)
    ours, ours_seconds, ours_steps, ours_wall = ours_rate(rllib_seconds)
    return {
        "rllib_env_steps_per_s": rllib,
        "ours_env_steps_per_s": ours,
        "ours_wall_env_steps_per_s": ours_wall,
        "ours_over_rllib": ours / rllib,
        "rllib_measured_seconds": rllib_seconds,
        "rllib_measured_iterations": float(rllib_iterations),
        "ours_measured_seconds": ours_seconds,
        "ours_measured_steps": float(ours_steps),
    }
