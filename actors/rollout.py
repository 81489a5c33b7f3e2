"""The rollout actor: runs N humanoid envs with the broadcast policy, reports the batch's raw reward
magnitudes to the balancer and returns the trajectory batch with the report it sent."""
from __future__ import annotations

import os
import time
from typing import Any, NamedTuple, Sequence

import numpy as np
import ray
import torch

from nets.networks import (STYLE_REWARD_FORMS, ActorCritic, Discriminator, gaussian_log_prob, gaussian_sample,
                           load_arrays)
from nets.normalizer import RunningNormalizer
from protocol.messages import encode_report, make_codec, unpack_normalizer
from protocol.records import RewardReport

from .env_config import EnvConfig
from .process_memory import process_memory, release_free_heap
from .vec_env import VecHumanoidEnv


class Sample(NamedTuple):
    """What :meth:`RolloutWorker.sample` returns: the encoded ``trajectory``, the encoded
    ``reward_report`` of the batch exactly as sent to the balancer, and the ref of the balancer's
    :class:`~protocol.records.ReportAck` (None without a balancer)."""

    trajectory: bytes
    report: bytes
    ack: Any


#: Every this many batches, the C heap's free pages go back to the system before the batch is sampled (see
#: :meth:`RolloutWorker.sample`).
HEAP_TRIM_EVERY = 10

#: The batch's ``episodes`` figures and the VecHumanoidEnv totals they are differences of.
_EPISODE_TOTALS = {"episodes": "episodes", "length_sum": "episode_steps", "falls": "falls",
                   "targets_reached": "episode_targets_reached", "return_sum": "episode_return",
                   "targets_reached_steps": "targets_reached"}


class RolloutWorker:
    """One actor's envs, policy and discriminator snapshot.

    A broadcast is decoded and validated whole before any of it is loaded, so an actor never samples
    with a mix of versions; a batch records the ``policy_version`` (policy, discriminator, style form
    and normalisers) and the ``weights_version`` it was made under. The style reward is computed
    here with the broadcast discriminator, so a batch holds both raw rewards. ``RolloutActor`` is the
    Ray actor form of this class.

    ``start_seq``: the sequence number of the last report already made under ``actor_id`` (a recreated
    actor continues its predecessor's numbering, so the balancer takes a report it already applied
    as a duplicate).
    """

    def __init__(self, actor_id: str, env_config: dict, num_envs: int = 16, horizon: int = 32, seed: int = 0,
                 policy_hidden: Sequence[int] = (256, 256), disc_hidden: Sequence[int] = (256, 256),
                 activation: str = "relu", init_log_std: float = -1.0,
                 balancer_name: str | None = None, balancer_namespace: str | None = None,
                 torch_threads: int = 1, start_seq: int = 0, sim_threads: int = 1):
        torch.set_num_threads(torch_threads)
        self.actor_id = actor_id
        self.horizon = int(horizon)
        self.codec = make_codec()
        self.env = VecHumanoidEnv(EnvConfig.from_dict(env_config), num_envs=num_envs, seed=seed,
                                  sim_threads=sim_threads)
        self.obs_size, self.action_size = self.env.observation_size, self.env.action_size
        self.amp_obs_size = self.env.amp_obs_size
        self.policy = ActorCritic(self.obs_size, self.action_size, policy_hidden, activation, init_log_std)
        self.disc = Discriminator(self.amp_obs_size, disc_hidden, activation)
        self.style_form: str | None = None
        self.obs_norm = RunningNormalizer(self.obs_size)
        self.amp_norm = RunningNormalizer(self.amp_obs_size)
        self._policy_mean = self.policy.mean_snapshot()
        self.generator = torch.Generator().manual_seed(int(seed))
        self.versions = (-1, -1)  # (policy_version, weights_version) of the applied broadcast
        self._applied_broadcast: bytes | None = None
        self.seq = int(start_seq)
        self._balancer = None
        self._balancer_name, self._balancer_namespace = balancer_name, balancer_namespace
        self.obs, _ = self.env.reset(seed=seed)

    # ------------------------------------------------------------------ helpers
    def sizes(self) -> dict[str, int]:
        return {"obs": self.obs_size, "action": self.action_size, "amp_obs": self.amp_obs_size,
                "num_envs": self.env.num_envs, "horizon": self.horizon}

    def placement(self) -> dict[str, Any]:
        """Where this actor runs: its process id and Ray node (id and IP; None outside Ray)."""
        on_ray = ray.is_initialized()
        return {"pid": os.getpid(), "node_id": ray.get_runtime_context().get_node_id() if on_ray else None,
                "node_ip": ray.util.get_node_ip_address() if on_ray else None}

    def memory(self) -> dict[str, float]:
        """This actor process's resident and peak resident memory in MB (``rss_mb``, ``peak_rss_mb``; NaN
        without ``/proc``)."""
        return process_memory()

    def _balancer_handle(self):
        if self._balancer is None and self._balancer_name is not None:
            self._balancer = ray.get_actor(self._balancer_name, namespace=self._balancer_namespace)
        return self._balancer

    def reset_balancer(self) -> None:
        """Forget the cached balancer handle (the learner restarted the service under the same name)."""
        self._balancer = None

    def load_broadcast(self, data: bytes) -> tuple[int, int]:
        """Decode and apply a broadcast; nothing is applied unless all of it is valid. Returns
        ``(policy_version, weights_version)``.

        The learner hands every batch of a step the same broadcast: a message equal, byte for byte, to
        the one applied last is not decoded again (comparing is far cheaper than decoding)."""
        if self._applied_broadcast is not None and data == self._applied_broadcast:
            return self.versions
        msg = self.codec.decode(data, expect="broadcast")
        versions = (msg["policy_version"], msg["weights_version"])
        if versions == self.versions:
            return versions
        if msg["style_form"] not in STYLE_REWARD_FORMS:
            raise ValueError(f"broadcast style_form {msg['style_form']!r} is not one of {STYLE_REWARD_FORMS}")
        obs_norm, amp_norm = RunningNormalizer(self.obs_size), RunningNormalizer(self.amp_obs_size)
        obs_norm.load_state_dict(unpack_normalizer(msg["obs_norm"]))
        amp_norm.load_state_dict(unpack_normalizer(msg["amp_norm"]))
        policy_before = {k: v.clone() for k, v in self.policy.state_dict().items()}
        try:
            load_arrays(self.policy, msg["policy"])
            load_arrays(self.disc, msg["disc"])
        except ValueError:
            self.policy.load_state_dict(policy_before)
            raise
        self.obs_norm, self.amp_norm, self.style_form = obs_norm, amp_norm, msg["style_form"]
        self._policy_mean = self.policy.mean_snapshot()
        self.versions = versions
        self._applied_broadcast = bytes(data)  # a copy only if the caller passed a mutable buffer
        return versions

    def get_state(self) -> dict[str, Any]:
        """The actor's whole sampling state (envs, RNGs, sequence number, current observations) for
        checkpoints; with :meth:`set_state` a resumed run continues bit for bit."""
        return {"env": self.env.get_state(), "obs": self.obs.copy(), "seq": self.seq,
                "generator": self.generator.get_state().numpy()}

    def set_state(self, state: dict[str, Any]) -> None:
        obs = np.asarray(state["obs"], dtype=np.float32)
        if obs.shape != self.obs.shape:
            raise ValueError(f"actor state obs shape {obs.shape} != {self.obs.shape}")
        self.env.set_state(state["env"])
        self.obs = obs.copy()
        self.seq = int(state["seq"])
        self.generator.set_state(torch.from_numpy(np.array(state["generator"], dtype=np.uint8)))
        self.versions = (-1, -1)
        self._applied_broadcast = None

    # ------------------------------------------------------------------ sampling
    def sample(self, broadcast: bytes) -> Sample:
        """Roll out ``horizon`` steps of every env with ``broadcast``; report the batch's mean |r_task|
        and mean |r_style| to the balancer (if any) and return the :class:`Sample`.

        Before every ``HEAP_TRIM_EVERY``-th batch the free pages of the C heap are handed back: the batch's
        arrays, its encoding and Ray's copy of the reply are megabytes each at the default size, allocated
        and freed every batch, and the freed space left between chunks still in use would otherwise stay
        resident, growing the actor's RSS over a run with nothing more in use."""
        if self.seq % HEAP_TRIM_EVERY == 0:
            release_free_heap()
        start = time.perf_counter()
        physics_before = self.env.batch.physics_seconds
        policy_version, weights_version = self.load_broadcast(broadcast)
        T, N = self.horizon, self.env.num_envs
        obs_buf = np.empty((T, N, self.obs_size), np.float32)
        norm_buf = np.empty((T, N, self.obs_size), np.float32)  # the policy's (normalised) inputs
        act_buf = np.empty((T, N, self.action_size), np.float32)
        mean_buf = np.empty((T, N, self.action_size), np.float32)
        task_buf = np.empty((T, N), np.float32)
        amp_buf = np.empty((T, N, self.amp_obs_size), np.float32)
        term_buf = np.empty((T, N), bool)
        trunc_buf = np.empty((T, N), bool)
        final_obs = np.zeros((T, N, self.obs_size), np.float32)
        totals_before = self.env.totals()
        policy, obs_norm, env, policy_mean = self.policy, self.obs_norm, self.env, self._policy_mean
        obs = self.obs
        # Only the action mean runs per control step. The action noise of the whole batch is drawn at
        # once; values, log-probs and style rewards are batched over all T x N transitions after the
        # rollout (the same functions of the same inputs, one call instead of T: the per-step torch
        # calls, not their arithmetic, are what costs at N = 16-32).
        with torch.inference_mode():
            noise = torch.randn((T, N, self.action_size), generator=self.generator)
            std = torch.exp(policy.log_std)
            actions, means = torch.from_numpy(act_buf), torch.from_numpy(mean_buf)
            for t in range(T):
                obs_buf[t] = obs
                means[t] = policy_mean(torch.from_numpy(obs_norm.normalize(obs, out=norm_buf[t])))
                gaussian_sample(means[t], std, noise[t], out=actions[t])
                obs, reward, terminated, truncated, info = env.step(act_buf[t])
                task_buf[t] = reward
                amp_buf[t] = info["amp_obs"]
                term_buf[t] = terminated
                trunc_buf[t] = truncated
                if truncated.any():
                    final_obs[t, truncated] = info["final_obs"][truncated]
            self.obs = obs
            totals = self.env.totals()
            # Episodes that ended in this batch, from the env's running totals.
            episodes = {key: float(totals[total] - totals_before[total]) for key, total in _EPISODE_TOTALS.items()}

            logp_buf = gaussian_log_prob(means, policy.log_std, actions).numpy()
            val_buf = policy.critic(torch.from_numpy(norm_buf.reshape(T * N, -1))).reshape(T, N).numpy()
            style = self.disc.style_reward(torch.from_numpy(amp_buf.reshape(T * N, -1)), self.style_form,
                                           normalizer=self.amp_norm)
            style = style.reshape(T, N).numpy().astype(np.float32)
            final_values = np.zeros((T, N), np.float32)
            if trunc_buf.any():
                final_values[trunc_buf] = policy.value(obs_norm.normalize(final_obs[trunc_buf])).numpy()
            last_values = policy.value(obs_norm.normalize(obs)).numpy().astype(np.float32)
        _check_finite(self.actor_id, policy_version, (
            ("observation", obs_buf), ("action", act_buf), ("AMP observation", amp_buf), ("task reward", task_buf),
            ("value", val_buf), ("style reward", style), ("final value", final_values), ("last value", last_values)))

        self.seq += 1
        payload = {
            "actor_id": self.actor_id, "seq": self.seq, "policy_version": policy_version,
            "weights_version": weights_version,
            "obs": obs_buf, "actions": act_buf, "log_probs": logp_buf, "values": val_buf,
            "task_rewards": task_buf, "style_rewards": style, "amp_obs": amp_buf,
            "terminated": term_buf, "truncated": trunc_buf, "final_values": final_values,
            "last_values": last_values, "episodes": episodes, "sample_seconds": time.perf_counter() - start,
            "physics_seconds": self.env.batch.physics_seconds - physics_before,
        }
        data = self.codec.encode("trajectory", payload)  # validated before anything is reported
        report = encode_report(RewardReport(
            actor_id=self.actor_id, seq=self.seq, task=float(np.abs(task_buf).mean()),
            style=float(np.abs(style).mean()), count=int(task_buf.size), weights_version=weights_version))
        balancer = self._balancer_handle()
        ack = balancer.report.remote(report) if balancer is not None else None
        return Sample(data, report, ack)


def _check_finite(actor_id: str, policy_version: int, arrays) -> None:
    """FloatingPointError naming the first of ``(name, array)`` (in the order they are computed) that
    holds a NaN or infinity, and where (control step, env) it first does."""
    for name, array in arrays:
        if not np.isfinite(array).all():
            t, *rest = np.argwhere(~np.isfinite(array))[0]
            where = f"control step {t}, env {rest[0]}" if rest else f"env {t}"
            raise FloatingPointError(f"actor {actor_id}: non-finite {name} at {where} of the batch sampled "
                                     f"under policy version {policy_version}")


RolloutActor = ray.remote(num_cpus=1)(RolloutWorker)
