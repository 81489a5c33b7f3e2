"""Benchmark of the sampling side: physics, networks, one rollout actor, and 1 vs 2 actors.

Everything is measured in one run, side by side, on this machine:

- ``physics_*``: raw ``mj_step`` of the shipped model on one core (from ``actors.benchmark_physics``);
- ``net_ms_per_control_step``: the networks an actor runs per control step of its N envs, batched as
  the actor batches them (policy+value on N observations every step; the discriminator on the whole
  T x N batch once, shared out per step), on one thread;
- ``limit_control_steps_per_s`` = N / (N x substeps x mj_step time + network time): the best one core can do;
- ``actor_control_steps_per_s``: one real Ray rollout actor, everything included (envs, observation
  building, networks, msgpack encoding, reward report, Ray round trip), measured from the driver;
- ``actor_efficiency`` = actor / limit (target >= 0.8), ``scaling_2_actors`` = 2 actors' total / 1 actor's
  (target >= 1.8 on 2 cores);
- ``actor_efficiency_same_states``: the same ratio with the limit built from the MuJoCo time the actor
  itself reports (``physics_seconds`` of its batches: the states it really steps) instead of the raw
  benchmark's, which tells physics cost from overhead.
"""
from __future__ import annotations

import os
import time

import numpy as np
import ray
import torch

from actors.env_config import EnvConfig
from actors.messages import encode_broadcast, make_codec
from actors.networks import ActorCritic, Discriminator
from actors.normalizer import RunningNormalizer
from actors.rollout import RolloutActor, RolloutWorker
from actors.benchmark_physics import run_benchmark as physics_benchmark

NUM_ENVS = 32  # the default preset's envs per actor
HORIZON = 32
HIDDEN = (256, 256)


def _broadcast(worker_sizes: dict) -> bytes:
    obs, act, amp = worker_sizes["obs"], worker_sizes["action"], worker_sizes["amp_obs"]
    policy, disc = ActorCritic(obs, act, HIDDEN), Discriminator(amp, HIDDEN)
    return encode_broadcast(make_codec(), policy=policy, disc=disc,
                            obs_norm_state=RunningNormalizer(obs).state_dict(),
                            amp_norm_state=RunningNormalizer(amp).state_dict(), policy_version=1,
                            disc_version=1, weights_version=1, w_task=0.5, w_style=0.5)


def _network_seconds_per_step(sizes: dict, seconds: float) -> float:
    torch.set_num_threads(1)
    n = sizes["num_envs"]
    policy, disc = ActorCritic(sizes["obs"], sizes["action"], HIDDEN), Discriminator(sizes["amp_obs"], HIDDEN)
    obs = torch.randn(n, sizes["obs"])
    amp = torch.randn(HORIZON * n, sizes["amp_obs"])
    g = torch.Generator().manual_seed(0)
    reps, start = 0, time.perf_counter()
    with torch.no_grad():
        while time.perf_counter() - start < seconds:
            for _ in range(HORIZON):
                policy.act(obs, generator=g)
            disc(amp)
            policy.value(obs)
            reps += 1
    return (time.perf_counter() - start) / (reps * HORIZON)


def _actors_rate(broadcast_ref, actors: list, seconds: float, steps_per_call: int = HORIZON * NUM_ENVS,
                 physics: list | None = None) -> float:
    """Env steps per second of ``actors`` sampling side by side (``steps_per_call`` per actor and call).
    With ``physics`` (a list), the MuJoCo stepping seconds the actors report are appended to it."""
    ray.get([a.sample.remote(broadcast_ref) for a in actors])  # warm-up
    codec = make_codec() if physics is not None else None
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        results = ray.get([a.sample.remote(broadcast_ref) for a in actors])
        steps += len(actors) * steps_per_call
        if codec is not None:
            physics.extend(codec.decode(data)["physics_seconds"] for data, _ in results)
    return steps / (time.perf_counter() - start)


def run_benchmark(seconds: float = 2.0) -> dict[str, float]:
    env_config = EnvConfig().to_dict()
    physics = physics_benchmark(seconds=seconds)
    local = RolloutWorker("bench", env_config, num_envs=NUM_ENVS, horizon=HORIZON, seed=0,
                          policy_hidden=HIDDEN, disc_hidden=HIDDEN)
    sizes = local.sizes()
    substeps = EnvConfig().substeps
    mj_step_s = 1.0 / physics["physics_mj_steps_per_s"]
    net_s = _network_seconds_per_step(sizes, seconds)
    limit = NUM_ENVS / (NUM_ENVS * substeps * mj_step_s + net_s)
    data = _broadcast(sizes)

    started = not ray.is_initialized()
    if started:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    try:
        ref = ray.put(data)
        make = lambda i: RolloutActor.remote(f"bench-{i}", env_config, num_envs=NUM_ENVS,  # noqa: E731
                                             horizon=HORIZON, seed=i, policy_hidden=HIDDEN, disc_hidden=HIDDEN)
        actors = [make(0), make(1)]
        physics_in_actor: list[float] = []
        one = _actors_rate(ref, actors[:1], seconds * 2, physics=physics_in_actor)
        two = _actors_rate(ref, actors, seconds * 2)
        for a in actors:
            ray.kill(a)
    finally:
        if started:
            ray.shutdown()
    return {
        **physics,
        "net_ms_per_control_step": net_s * 1e3,
        "physics_ms_per_control_step": NUM_ENVS * substeps * mj_step_s * 1e3,
        "limit_control_steps_per_s": limit,
        "actor_control_steps_per_s": one,
        "actors2_control_steps_per_s": two,
        "actor_efficiency": one / limit,
        # The same ratio with the physics time the actor itself spent stepping MuJoCo (its own states:
        # a falling, contact-heavy character costs more per mj_step than the raw benchmark's states).
        "actor_physics_ms_per_control_step": 1e3 * sum(physics_in_actor) / (len(physics_in_actor) * HORIZON),
        "actor_efficiency_same_states": one * (sum(physics_in_actor) / (len(physics_in_actor) * HORIZON * NUM_ENVS)
                                               + net_s / NUM_ENVS),
        "scaling_2_actors": two / one,
    }
