"""Benchmark of the sampling side: physics, networks, one rollout actor, and 1 vs 2 actors, measured side by
side for the default preset's actor (its envs, horizon, networks and policy std)."""
from __future__ import annotations

import time

import numpy as np
import ray
import torch

from benchmarks.physics import PhysicsReplay
from benchmarks.physics import run_benchmark as physics_benchmark
from protocol.messages import encode_broadcast, make_codec
from nets.networks import ActorCritic, Discriminator, gaussian_log_prob, gaussian_sample, state_to_arrays
from nets.normalizer import RunningNormalizer
from actors.ray_setup import start_ray
from actors.rollout import RolloutActor, RolloutWorker
from learner.app.config import preset_config

# The default preset's actor: its env, envs per actor, horizon, network sizes and fixed policy log-std.
PRESET = preset_config("default")
NUM_ENVS = PRESET.run.envs_per_actor
HORIZON = PRESET.run.horizon
HIDDEN = PRESET.network.policy_hidden
INIT_LOG_STD = PRESET.network.init_log_std
RECORDED_CONTROL_STEPS = 256  # control steps of NUM_ENVS envs whose states the physics replay uses
ROUNDS = 7  # alternating measuring rounds (medians of 7: this machine is shared and noisy)
ROUND_SHARE = 5  # each round measures each limit part for seconds / ROUND_SHARE


def _broadcast(worker_sizes: dict) -> bytes:
    obs, act, amp = worker_sizes["obs"], worker_sizes["action"], worker_sizes["amp_obs"]
    torch.manual_seed(0)
    policy, disc = ActorCritic(obs, act, HIDDEN, init_log_std=INIT_LOG_STD), Discriminator(amp, PRESET.network.disc_hidden)
    return encode_broadcast(policy=state_to_arrays(policy), disc=state_to_arrays(disc), style_form="lsgan",
                            obs_norm_state=RunningNormalizer(obs).state_dict(),
                            amp_norm_state=RunningNormalizer(amp).state_dict(), policy_version=1,
                            weights_version=1)


def _actor_states(recorder: RolloutWorker, broadcast: bytes, control_steps: int) -> np.ndarray:
    """MuJoCo integration states (rows) of every env of ``recorder`` (a one-step-horizon worker, so every
    state is seen) before each of ``control_steps`` control steps sampled with ``broadcast``'s policy."""
    recorder.sample(broadcast)  # loads the policy
    rows = []
    for _ in range(control_steps):
        rows.append(recorder.env.get_state()["physics"])
        recorder.sample(broadcast)
    return np.concatenate(rows)


class _BareNetworks:
    """The actor's network calls (see RolloutWorker.sample) without anything else, batch after batch."""

    def __init__(self, sizes: dict):
        torch.set_num_threads(1)
        n, a = sizes["num_envs"], sizes["action"]
        self.policy = ActorCritic(sizes["obs"], a, HIDDEN, init_log_std=INIT_LOG_STD)
        self.disc = Discriminator(sizes["amp_obs"], PRESET.network.disc_hidden)
        self.policy_mean = self.policy.mean_snapshot()
        self.obs = torch.randn(HORIZON, n, sizes["obs"])
        self.amp = torch.randn(HORIZON * n, sizes["amp_obs"])
        self.means, self.actions = torch.empty(HORIZON, n, a), torch.empty(HORIZON, n, a)
        self.generator = torch.Generator().manual_seed(0)

    def run(self, seconds: float) -> tuple[int, float]:
        """(control steps, seconds) of whole batches after about ``seconds``."""
        policy, obs, means, actions = self.policy, self.obs, self.means, self.actions
        n, a = obs.shape[1], actions.shape[2]
        reps, start = 0, time.perf_counter()
        with torch.inference_mode():
            while time.perf_counter() - start < seconds:
                noise = torch.randn((HORIZON, n, a), generator=self.generator)
                std = torch.exp(policy.log_std)
                for t in range(HORIZON):
                    means[t] = self.policy_mean(obs[t])
                    gaussian_sample(means[t], std, noise[t], out=actions[t])
                gaussian_log_prob(means, policy.log_std, actions)
                policy.critic(obs.reshape(HORIZON * n, -1))
                self.disc(self.amp)
                policy.value(obs[-1])
                reps += 1
        return reps * HORIZON, time.perf_counter() - start


def actors_rate(broadcast_ref, actors: list, seconds: float, steps_per_call: int = HORIZON * NUM_ENVS) -> float:
    """Env steps per second of rollout ``actors`` sampling side by side with the broadcast ``broadcast_ref``
    (``steps_per_call`` env steps per actor and call; see :func:`actors_run`)."""
    steps, elapsed = actors_run(broadcast_ref, actors, seconds, steps_per_call)
    return steps / elapsed


def actors_run(broadcast_ref, actors: list, seconds: float, steps_per_call: int = HORIZON * NUM_ENVS,
                physics: list | None = None) -> tuple[int, float]:
    """(env steps, seconds) of ``actors`` sampling side by side (``steps_per_call`` per actor and call).

    Each actor always has its next call queued while the driver collects the current one, so the
    figure is the actors' own rate (what they can feed), not the driver's round trip. With
    ``physics`` (a list), the physics seconds the actors report are appended to it (decoded
    while the actors work on the next call).
    """
    ray.get([a.sample.remote(broadcast_ref) for a in actors])  # warm-up
    codec = make_codec() if physics is not None else None
    pending = [a.sample.remote(broadcast_ref) for a in actors]
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        queued = [a.sample.remote(broadcast_ref) for a in actors]
        results = ray.get(pending)
        steps += len(actors) * steps_per_call
        pending = queued
        if codec is not None:
            physics.extend(codec.decode(s.trajectory)["physics_seconds"] for s in results)
    elapsed = time.perf_counter() - start
    ray.get(pending)
    return steps, elapsed


def run_benchmark(seconds: float = 2.0, rounds: int = ROUNDS) -> dict[str, float]:
    """Flat dict of floats. The limit's parts and the actors are measured in ``rounds`` alternating
    rounds, so that load from other processes on this machine hits both alike; ratios are per-round
    medians. Each round measures each limit part for ``seconds`` / ROUND_SHARE and each actor part for
    three times that; more rounds take proportionally longer. Figures:

    - ``physics_*`` / ``env_*``: raw ``mj_step`` of the shipped model on one core under random actions, and
      the env's own overhead on top (from ``benchmarks.physics``);
    - ``physics_actor_states_mj_steps_per_s``: raw ``mj_step`` on the states a rollout actor really steps
      (recorded from an actor running the benchmark's policy, replayed one by one: only the ``mj_step``
      calls are timed). MuJoCo's cost per step depends on the state (contacts, solver iterations): these
      states cost more than the random-action ones, so this is the physics time of the actor's work;
    - ``net_ms_per_control_step``: the networks the actor runs per control step of its N envs, batched
      as the actor batches them (the policy mean on N observations every step; noise, log-probs, values
      and the discriminator over the whole T x N batch once, shared out per step), on one thread, hot;
    - ``limit_control_steps_per_s`` = N / (N x substeps x mj_step time on the actor's states + network
      time): the best one core can do; ``limit_random_action_states_control_steps_per_s`` the same with the
      random-action mj_step time;
    - ``actor_control_steps_per_s``: one real Ray rollout actor, everything included (envs, observation
      building, networks, msgpack encoding, reward report, Ray), measured from the driver, which keeps the
      next call queued so the actor never waits for the driver;
    - ``actor_efficiency`` = actor / limit (target >= 0.8), ``actor_efficiency_random_action_states``
      against the random-action limit; ``scaling_2_actors`` = 2 actors' total / 1 actor's (target >= 1.8
      on 2 cores). The parts are measured in ``ROUNDS`` alternating rounds and the two target ratios are
      medians of the per-round ratios (``*_min`` / ``*_max`` beside them): this machine is shared, and a
      burst of load from elsewhere can hit one part of one round;
    - ``actor_physics_ms_per_control_step``: the physics time the actor itself reports (``physics_seconds``
      of its batches: the mujoco.batch call over its envs and the fall-contact check).
    """
    env_config = PRESET.env.to_dict()
    substeps = PRESET.env.substeps
    physics = physics_benchmark(seconds=seconds)
    recorder = RolloutWorker("bench-recorder", env_config, num_envs=NUM_ENVS, horizon=1, seed=1,
                             policy_hidden=HIDDEN, disc_hidden=PRESET.network.disc_hidden)
    sizes = recorder.sizes()
    data = _broadcast(sizes)
    states = _actor_states(recorder, data, RECORDED_CONTROL_STEPS)
    replay = PhysicsReplay(recorder.env.batch.model, states, substeps, num_datas=NUM_ENVS)
    networks = _BareNetworks(sizes)

    started = start_ray()
    rounds_out: list[dict[str, float]] = []
    physics_in_actor: list[float] = []
    try:
        ref = ray.put(data)
        make = lambda i: RolloutActor.remote(f"bench-{i}", env_config, num_envs=NUM_ENVS,  # noqa: E731
                                             horizon=HORIZON, seed=i, policy_hidden=HIDDEN, disc_hidden=PRESET.network.disc_hidden)
        actors = [make(0), make(1)]
        part = max(float(seconds), 0.05) / ROUND_SHARE
        for _ in range(rounds):
            mj_steps, mj_s = replay.run(part)
            net_steps, net_time = networks.run(part)
            one_steps, one_s = actors_run(ref, actors[:1], 3 * part, physics=physics_in_actor)
            two_steps, two_s = actors_run(ref, actors, 3 * part)
            rounds_out.append({"mj_per_s": mj_steps / mj_s, "net_s": net_time / net_steps,
                               "one": one_steps / one_s, "two": two_steps / two_s})
        for a in actors:
            ray.kill(a)
    finally:
        if started:
            ray.shutdown()

    def limit_of(mj_per_s: float, net_s: float) -> float:
        return NUM_ENVS / (NUM_ENVS * substeps / mj_per_s + net_s)

    # This machine is shared: a burst of load from elsewhere can hit one part of one round. Each
    # round gives its own ratios; the figures are their medians (min and max reported beside them).
    efficiency = [r["one"] / limit_of(r["mj_per_s"], r["net_s"]) for r in rounds_out]
    scaling = [r["two"] / r["one"] for r in rounds_out]
    mj_actor_states = float(np.median([r["mj_per_s"] for r in rounds_out]))
    net_s = float(np.median([r["net_s"] for r in rounds_out]))
    physics_s = NUM_ENVS * substeps / mj_actor_states
    physics_random_s = NUM_ENVS * substeps / physics["physics_mj_steps_per_s"]
    limit = limit_of(mj_actor_states, net_s)
    limit_random = limit_of(physics["physics_mj_steps_per_s"], net_s)
    one = float(np.median([r["one"] for r in rounds_out]))
    two = float(np.median([r["two"] for r in rounds_out]))
    return {
        **physics,
        "physics_actor_states_mj_steps_per_s": mj_actor_states,
        "physics_ms_per_control_step": physics_s * 1e3,
        "physics_random_action_states_ms_per_control_step": physics_random_s * 1e3,
        "net_ms_per_control_step": net_s * 1e3,
        "limit_control_steps_per_s": limit,
        "limit_random_action_states_control_steps_per_s": limit_random,
        "actor_control_steps_per_s": one,
        "actors2_control_steps_per_s": two,
        "actor_physics_ms_per_control_step": 1e3 * sum(physics_in_actor) / (len(physics_in_actor) * HORIZON),
        "actor_efficiency": float(np.median(efficiency)),
        "actor_efficiency_min": min(efficiency),
        "actor_efficiency_max": max(efficiency),
        "actor_efficiency_random_action_states": one / limit_random,
        "scaling_2_actors": float(np.median(scaling)),
        "scaling_2_actors_min": min(scaling),
        "scaling_2_actors_max": max(scaling),
        "rounds": float(rounds),
    }
