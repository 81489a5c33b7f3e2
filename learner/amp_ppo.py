"""The AMP + PPO algorithm step: combine the actors' raw rewards with the balancer's weights, GAE, the PPO
update and the discriminator update, with the normalisers of every policy version a batch may carry."""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np
import torch

from nets.networks import ActorCritic, Discriminator, state_to_arrays
from nets.normalizer import RunningNormalizer
from protocol.messages import encode_broadcast
from protocol.records import Weights
from protocol.wire import Codec

from .amp import AMPConfig, AMPDiscriminatorTrainer
from .ppo import PPO, PPOConfig
from .storage import RolloutStorage


class AMPPPO:
    """Owns the policy and discriminator with their trainers, the learner's normalisers and the
    algorithm's random generators; :meth:`update` is one learner step on decoded ``trajectory`` batches.

    ``policy_version`` counts updates; it versions the policy, the discriminator and the normalisers
    together (:meth:`broadcast`). A batch sampled under version ``v`` is normalised with version
    ``v``'s statistics (kept for the last three versions: a batch lags at most one).
    ``sample_demos(rng, n)`` gives ``n`` raw demonstration AMP observations.
    """

    def __init__(self, actor_critic: ActorCritic, discriminator: Discriminator, ppo: PPOConfig,
                 amp: AMPConfig, sample_demos: Callable[[np.random.Generator, int], np.ndarray], seed: int):
        self.actor_critic, self.discriminator = actor_critic, discriminator
        self.ppo = PPO(actor_critic, ppo)
        self.amp = AMPDiscriminatorTrainer(discriminator, amp)
        self.obs_norm = RunningNormalizer(actor_critic.obs_size)
        self.amp_norm = RunningNormalizer(discriminator.amp_obs_size)
        self.sample_demos = sample_demos
        self.rng = np.random.default_rng(seed)                 # demonstration sampling
        self.generator = torch.Generator().manual_seed(seed)   # minibatches and replay draws
        self.policy_version = 0
        #: What the last update trained on: the weights and the very rewards PPO saw.
        self.last_combination: dict[str, Any] = {}
        self._norms: dict[int, tuple[dict, dict]] = {}
        self._keep_normalizers()

    def _keep_normalizers(self) -> None:
        v = self.policy_version
        self._norms[v] = (self.obs_norm.state_dict(), self.amp_norm.state_dict())
        for old in [k for k in self._norms if k < v - 2]:
            del self._norms[old]

    def _normalizers_of(self, version: int) -> tuple[RunningNormalizer, RunningNormalizer]:
        obs_state, amp_state = self._norms[version]
        obs_norm, amp_norm = RunningNormalizer(self.obs_norm.size), RunningNormalizer(self.amp_norm.size)
        obs_norm.load_state_dict(obs_state)
        amp_norm.load_state_dict(amp_state)
        return obs_norm, amp_norm

    def broadcast(self, weights_version: int, codec: Codec | None = None) -> bytes:
        """The encoded ``broadcast`` of the current version, for actors reporting under ``weights_version``."""
        obs_state, amp_state = self._norms[self.policy_version]
        return encode_broadcast(policy=state_to_arrays(self.actor_critic), disc=self.amp.snapshot(),
                                style_form=self.amp.config.form, obs_norm_state=obs_state,
                                amp_norm_state=amp_state, policy_version=self.policy_version,
                                weights_version=weights_version, codec=codec)

    def set_log_std(self, log_std: float) -> None:
        """Set the policy's (fixed) log std, for the next broadcast and the update on its batch."""
        with torch.no_grad():
            self.actor_critic.actor.log_std.fill_(log_std)

    def update(self, batches: Sequence[dict], weights: Weights) -> dict[str, float]:
        """One learner step on ``batches`` (decoded trajectories of one policy version, concatenated
        along the env axis), their rewards combined as ``weights.task * r_task + weights.style * r_style``.
        A batch of an older version than the current one is trained against the current (proximal)
        policy with behaviour weights (learner/ppo.py)."""
        cat = lambda key: np.concatenate([b[key] for b in batches], axis=1)  # noqa: E731  (T, N_total, ...)
        task, style = cat("task_rewards"), cat("style_rewards")
        total = weights.task * task + weights.style * style
        batch_version = batches[0]["policy_version"]
        obs_norm, amp_norm = self._normalizers_of(batch_version)

        obs = cat("obs")
        storage = RolloutStorage.from_arrays(
            obs=obs_norm.normalize(obs), actions=cat("actions"), log_probs=cat("log_probs"), values=cat("values"),
            rewards=total, terminated=cat("terminated"), truncated=cat("truncated"),
            final_values=cat("final_values"), last_values=np.concatenate([b["last_values"] for b in batches]))
        self.last_combination = {"policy_version": batch_version, "w_task": weights.task, "w_style": weights.style,
                                 "weights_version": weights.version,
                                 "trained_rewards": storage.rewards.numpy().copy()}
        storage.compute_returns(self.ppo.config.gamma, self.ppo.config.lam)
        batch, advantage_weights = storage.flatten(), None
        lag_stats = {"behaviour_kl": 0.0, "behaviour_weight_truncated": 0.0}
        if batch_version != self.policy_version:  # sampled while the previous update ran: decoupled PPO
            batch, advantage_weights, lag_stats = self.ppo.proximal(batch)
        ppo_stats = self.ppo.update(batch, self.generator, advantage_weights)

        amp_obs = cat("amp_obs").reshape(-1, self.amp_norm.size)
        demos = self.sample_demos(self.rng, len(amp_obs))
        disc_stats = self.amp.update(amp_norm.normalize(amp_obs), amp_norm.normalize(demos), self.generator)

        self.obs_norm.update(obs.reshape(-1, self.obs_norm.size))
        self.amp_norm.update(np.concatenate([amp_obs, demos]))
        self.policy_version += 1
        self._keep_normalizers()
        # Diagnostics of the update, beside the losses: is PPO's step small, does the discriminator still
        # give the policy a slope (logits, accuracies, the share of samples it rewards with exactly 0)?
        return {
            "task_reward_mean": float(task.mean()), "style_reward_mean": float(style.mean()),
            "total_reward_mean": float(total.mean()),
            "disc_loss": disc_stats["disc_loss"], "disc_agent_acc": disc_stats["disc_agent_acc"],
            "disc_demo_acc": disc_stats["disc_demo_acc"], "grad_penalty": disc_stats["grad_penalty"],
            "policy_loss": ppo_stats["policy_loss"], "value_loss": ppo_stats["value_loss"],
            "approx_kl": ppo_stats["approx_kl"], "clip_fraction": ppo_stats["clip_fraction"],
            "action_std": ppo_stats["std"], "explained_variance": ppo_stats["explained_variance"],
            "policy_entropy": ppo_stats["entropy"], "action_mean_abs": ppo_stats["action_mean_abs"],
            "ppo_epochs_run": float(ppo_stats["epochs_run"]), "actor_lr": ppo_stats["actor_lr"],
            "disc_agent_logit": disc_stats["disc_agent_logit"], "disc_demo_logit": disc_stats["disc_demo_logit"],
            "style_reward_zero_share": float((style == 0).mean()),
            "policy_lag": float(self.policy_version - 1 - batch_version), **lag_stats,
        }

    def first_non_finite(self, stats: dict[str, float] | None = None) -> str | None:
        """The first of an update's losses (``stats``), then of the networks' parameters and the
        normalisers' statistics, that is NaN or infinite, named; None when all are finite. Other stats may
        be NaN by definition (the explained variance of constant returns)."""
        for key in _LOSS_STATS:
            value = (stats or {}).get(key)
            if isinstance(value, float) and not math.isfinite(value):
                return f"{key} = {value}"
        for owner, module in (("policy/value", self.actor_critic), ("discriminator", self.discriminator)):
            for name, param in module.named_parameters():
                if not torch.isfinite(param).all():
                    return f"{owner} parameter {name}"
        for owner, norm in (("observation", self.obs_norm), ("AMP observation", self.amp_norm)):
            for key, value in norm.state_dict().items():
                if not np.isfinite(value).all():
                    return f"{owner} normaliser {key}"
        return None

    def state_dict(self) -> dict[str, Any]:
        """The algorithm's whole state (``policy_version``, ``ppo``, ``amp``, ``obs_norm``, ``amp_norm``,
        ``rng``), arrays as tensors, for ``torch.save(weights_only=True)``."""
        amp = self.amp.state_dict()
        amp["replay"] = _tensors(amp["replay"])
        return {"policy_version": self.policy_version, "ppo": self.ppo.state_dict(), "amp": amp,
                "obs_norm": _tensors(self.obs_norm.state_dict()), "amp_norm": _tensors(self.amp_norm.state_dict()),
                "rng": {"numpy": self.rng.bit_generator.state, "torch": self.generator.get_state()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (other keys of ``state`` are ignored). Raises KeyError,
        ValueError, RuntimeError or TypeError for a state that does not fit these networks."""
        self.ppo.load_state_dict(state["ppo"])
        amp = dict(state["amp"])
        if "replay" in amp:
            amp["replay"] = _arrays(amp["replay"])
        self.amp.load_state_dict(amp)
        self.obs_norm.load_state_dict(_arrays(state["obs_norm"]))
        self.amp_norm.load_state_dict(_arrays(state["amp_norm"]))
        self.rng.bit_generator.state = state["rng"]["numpy"]
        self.generator.set_state(state["rng"]["torch"])
        self.policy_version = int(state["policy_version"])
        self._norms = {}
        self._keep_normalizers()


#: The update's stats that are finite whenever its inputs and parameters are.
_LOSS_STATS = ("policy_loss", "value_loss", "approx_kl", "disc_loss", "grad_penalty")


def _tensors(state: dict) -> dict:
    return {k: torch.from_numpy(np.array(v, order="C")) if isinstance(v, np.ndarray) else v for k, v in state.items()}


def _arrays(state: dict) -> dict:
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in state.items()}
