"""Benchmark of whole training: the old default preset against the new one, each a real Trainer, side by
side in one run on this machine, next to the new default's actor sampling with nothing else running."""
from __future__ import annotations

import dataclasses
import math
import statistics
import tempfile
from pathlib import Path

import ray

from actors.ray_setup import start_ray
from actors.rollout import RolloutActor
from benchmarks.actors import actors_run
from learner.app.config import TrainConfig, preset_config
from learner.app.monitoring import read_metrics
from learner.app.rollout_pool import actor_seed

ROUNDS = 4  # rounds of (old block, new block, sampling alone), in alternating order
MIN_MEASURED_STEPS = 12  # measured learner steps of each preset, whatever --seconds
STEPS_PER_SECOND = 6  # measured steps of each preset per --seconds, above the floor
BLOCK_SKIP = 1  # the first step of each block: a train() call starts without a batch in flight
WARMUP = 2  # further steps skipped in each trainer's first block (first calls, allocations)
MIN_SAMPLING_SECONDS = 1.0  # sampling alone per round, whatever --seconds
MEDIANS = ("sample_seconds", "learner_seconds", "ppo_epochs_run", "clip_fraction")


def old_default(**run_overrides) -> TrainConfig:
    """The default preset before physics threads, overlap and decoupled PPO (as of commit e03d8ea): one physics
    thread, sampling and learning in turn, 5 PPO epochs stopped at approx KL 0.02, a fixed actor lr 2e-4."""
    cfg = preset_config("default", sim_threads=1, overlap=False, **run_overrides)
    cfg.ppo = dataclasses.replace(cfg.ppo, epochs=5, target_kl=0.02, actor_lr=2e-4, desired_kl=None)
    return cfg.validate()


def new_default(**run_overrides) -> TrainConfig:
    """The default preset as it is."""
    return preset_config("default", **run_overrides)


def _sampling_actors(cfg: TrainConfig) -> list:
    """Rollout actors built as the run's pool builds them, reporting to no balancer (so that sampling
    with them leaves the trained run's balancer alone)."""
    rc, net = cfg.run, cfg.network
    return [RolloutActor.remote(
        actor_id=f"bench-sampling-{i}", env_config=cfg.env.to_dict(), num_envs=rc.envs_per_actor,
        horizon=rc.horizon, seed=actor_seed(rc.seed, i, 0), policy_hidden=net.policy_hidden,
        disc_hidden=net.disc_hidden, activation=net.activation, init_log_std=net.init_log_std,
        sim_threads=rc.sim_threads) for i in range(rc.actors)]


def _block(trainer, steps: int, skip: int) -> tuple[list[int], dict]:
    """Train ``skip + steps + 1`` more steps in one ``train`` call: the learner steps to measure and the
    call's last record. The call's last step is not measured: it ends with a checkpoint and, overlapped,
    samples nothing while it learns."""
    first = trainer.step + skip
    summary = trainer.train(until=first + steps + 1)
    problem = summary["gave_up"] or summary["non_finite"] or (summary["interrupted"] and "interrupted")
    if problem:
        raise RuntimeError(f"bench train: the {trainer.config.run.out} run stopped: {problem}")
    return list(range(first, trainer.step - 1)), summary["final"]


def _rate(records: list[dict], steps: list[int]) -> float:
    """Env steps per second over learner ``steps`` (their env steps over their iteration seconds)."""
    by_step = {r["step"]: r for r in records}
    previous = lambda s: by_step[s - 1]["env_steps"] if s > 0 else 0  # noqa: E731
    env_steps = sum(by_step[s]["env_steps"] - previous(s) for s in steps)
    return env_steps / sum(by_step[s]["iteration_seconds"] for s in steps)


def _median(records: list[dict], steps: set[int], key: str) -> float:
    values = [r[key] for r in records if r["step"] in steps and isinstance(r.get(key), (int, float))]
    return float(statistics.median(values)) if values else math.nan


def run_benchmark(seconds: float = 2.0, *, rounds: int = ROUNDS, measured_steps: int | None = None,
                  envs_per_actor: int | None = None, horizon: int | None = None) -> dict[str, float]:
    """Flat dict of floats. The old default (``old_default``: one physics thread per actor, sampling and
    learning in turn, 5 PPO epochs with a target KL) and the default preset as it is (two physics threads,
    overlapped sampling trained as decoupled PPO, one epoch) are two real Trainers on walk, alive side
    by side on one local Ray, trained in ``rounds`` blocks each; the new default's sampling alone is a
    third measurement per round. Round ``r`` runs old, new, sampling for even ``r`` and the reverse for
    odd ``r`` (ABBA), so a linear drift of this host's load weighs on the three alike.

    Each block is one ``train(until=...)`` call; its first step, which starts with no batch in flight, and
    its last, which ends with a checkpoint and samples nothing while it learns, are not measured, nor are
    the first ``WARMUP`` steps of each trainer: the figures are the steady state. Each preset gets ``measured_steps`` measured steps
    (default ``max(MIN_MEASURED_STEPS, STEPS_PER_SECOND x seconds)``), split over the rounds. Rates are
    env steps over ``iteration_seconds`` from the runs' own ``metrics.jsonl`` records. The sampling alone:
    actors built as the new run's pool builds them (no balancer to report to), put in the new run's
    actors' current state and fed the new run's current broadcast, sampling for ``seconds`` (at least
    ``MIN_SAMPLING_SECONDS``) per round (``benchmarks.actors.actors_run``: the next call always queued).
    ``envs_per_actor`` / ``horizon`` shrink both presets (tests). Figures:

    - ``train_{old,new}_env_steps_per_s``: training env steps per second over the measured steps;
    - ``train_{old,new}_{sample,learner}_seconds``, ``..._ppo_epochs_run``, ``..._clip_fraction``:
      medians over the measured steps;
    - ``train_speedup_new_over_old`` (target >= 2.0): the median of the per-round ratios new / old
      (``_min`` / ``_max`` beside it);
    - ``train_sampling_only_env_steps_per_s`` and ``train_new_over_sampling_only``: the median of the
      per-round ratios of the new default's training to its sampling alone (``_min`` / ``_max``).
    """
    measured = measured_steps or max(MIN_MEASURED_STEPS, math.ceil(STEPS_PER_SECOND * seconds))
    per_block = max(1, math.ceil(measured / rounds))
    iterations = WARMUP + rounds * (BLOCK_SKIP + per_block + 1)
    sizes = {k: v for k, v in (("envs_per_actor", envs_per_actor), ("horizon", horizon)) if v is not None}
    from learner.app.trainer import Trainer

    with tempfile.TemporaryDirectory(prefix="phased-amp-bench-train-") as tmp:
        run = lambda name: {"out": str(Path(tmp) / name), "iterations": iterations,  # noqa: E731
                            "checkpoint_every": iterations, **sizes}
        configs = {"old": old_default(**run("old")), "new": new_default(**run("new"))}
        # Every actor (both runs' and the sampling ones) is placed at once; only one set works at a time.
        cpus = configs["old"].run.actors + 2 * configs["new"].run.actors  # one CPU per actor
        started = start_ray(num_cpus=cpus)
        if not started and ray.cluster_resources().get("CPU", 0) < cpus:
            raise RuntimeError(f"bench train: the Ray this process runs has fewer than the {cpus} CPUs the two "
                               f"runs and the sampling actors ask for")
        trainers: dict = {}
        samplers: list = []
        try:
            samplers = _sampling_actors(configs["new"])  # starting while the trainers start
            for name, cfg in configs.items():
                trainers[name] = Trainer(cfg, Path(cfg.run.out), quiet=True)
            measured_steps_of: dict[str, list[list[int]]] = {"old": [], "new": []}
            sampling: list[float] = []
            last: dict[str, dict] = {}
            for r in range(rounds):
                order = ("old", "new", "sampling") if r % 2 == 0 else ("sampling", "new", "old")
                for part in order:
                    if part == "sampling":
                        sampling.append(_sampling_rate(trainers["new"], last["new"]["weights_version"],
                                                       samplers, max(seconds, MIN_SAMPLING_SECONDS)))
                    else:
                        skip = BLOCK_SKIP + (WARMUP if r == 0 else 0)
                        steps, last[part] = _block(trainers[part], per_block, skip)
                        measured_steps_of[part].append(steps)
        finally:
            for actor in samplers:
                ray.kill(actor)
            for trainer in trainers.values():
                trainer.close()
            if started:
                ray.shutdown()
        records = {name: read_metrics(Path(cfg.run.out) / "metrics.jsonl") for name, cfg in configs.items()}

    figures: dict[str, float] = {}
    per_round = {name: [_rate(records[name], steps) for steps in measured_steps_of[name]] for name in records}
    for name in ("old", "new"):
        steps = [s for block in measured_steps_of[name] for s in block]
        figures[f"train_{name}_env_steps_per_s"] = _rate(records[name], steps)
        for key in MEDIANS:
            figures[f"train_{name}_{key}"] = _median(records[name], set(steps), key)
        figures[f"train_{name}_measured_steps"] = float(len(steps))
    speedup = [n / o for n, o in zip(per_round["new"], per_round["old"])]
    keeps = [n / s for n, s in zip(per_round["new"], sampling)]
    figures.update({
        "train_speedup_new_over_old": float(statistics.median(speedup)),
        "train_speedup_new_over_old_min": min(speedup),
        "train_speedup_new_over_old_max": max(speedup),
        "train_sampling_only_env_steps_per_s": float(statistics.median(sampling)),
        "train_new_over_sampling_only": float(statistics.median(keeps)),
        "train_new_over_sampling_only_min": min(keeps),
        "train_new_over_sampling_only_max": max(keeps),
        "train_rounds": float(rounds),
    })
    return figures


def _sampling_rate(trainer, weights_version: int, samplers: list, seconds: float) -> float:
    """Env steps per second of ``samplers`` alone, in the state of ``trainer``'s actors and with its
    current broadcast (reporting under ``weights_version``)."""
    states = ray.get([a.get_state.remote() for a in trainer.pool.actors])
    ray.get([s.set_state.remote(state) for s, state in zip(samplers, states)])
    ref = ray.put(trainer.algorithm.broadcast(weights_version, trainer.codec))
    rc = trainer.config.run
    steps, elapsed = actors_run(ref, samplers, seconds, rc.envs_per_actor * rc.horizon)
    return steps / elapsed
