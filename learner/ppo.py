"""PPO for the AMP policy: clipped surrogate, separate actor / critic optimisers.

Role in the data flow
---------------------
Actors sample with the policy and score motion with the discriminator
snapshot -> the learner combines ``r_total = w_task * r_task + w_style * r_style``
with the balancer's weights -> GAE (``learner/storage.py``) -> **this module's
PPO update** (+ the discriminator update in ``learner/amp.py``) -> the new
weights are broadcast to the actors.

Choices (documented here once)
------------------------------
* Separate Adam optimisers for the actor (policy mean + log-std) and the critic,
  with their own learning rates (defaults 2e-4 / 1e-3) and their own gradient
  norm clipping at ``max_grad_norm``.  Actor and critic share no parameters, so
  one backward of ``actor_loss + critic_loss`` gives each its own gradient.
* Advantage normalisation: ``adv_norm="batch"`` (default) standardises the
  advantages once over the whole rollout batch (as rl_games / IsaacGymEnvs AMP
  do); it is not noisy for small minibatches and leaves a minibatch's mean
  advantage non-zero, which carries information.  ``"minibatch"`` (CleanRL) and
  ``"none"`` are available.
* ``approx_kl`` is the low-variance estimator ``E[(r - 1) - log r]``;
  ``clip_fraction`` is the share of samples with ``|r - 1| > clip_eps``.
* Optional action-bound loss (IsaacGymEnvs ``bounds_loss_coef``): a quadratic
  penalty on the part of the action *mean* outside ``[-action_bound, action_bound]``.
* Adaptive actor learning rate (``desired_kl``, as rsl_rl's adaptive schedule, per update): after an
  update whose mean ``approx_kl`` exceeds 1.5 x ``desired_kl`` the actor lr is divided by 1.2, below
  ``desired_kl`` / 1.5 multiplied by 1.2, within ``actor_lr_range``. The fixed std keeps the ratios
  sensitive to every mean step, so a fixed lr lets the KL per update (and the clip fraction) drift with
  the gradients' consistency; the lr lives in the optimiser's state, so checkpoints carry it.
* A batch sampled by an older policy than the one updated (overlapped sampling) is trained as
  decoupled PPO (Hilton et al. 2022, "Batch size-invariance for policy optimization"): the ratio is
  taken against the *proximal* policy (the pre-update network: :meth:`PPO.proximal` recomputes
  ``log_probs``), and each sample's advantage is weighted by ``pi_prox / pi_behaviour`` (``advantage_weights``,
  truncated at ``max_behaviour_weight``). Since the weight is positive it multiplies the advantage
  inside the clipped surrogate exactly.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from nets.networks import ActorCritic
from learner.storage import RolloutBatch, RolloutStorage

__all__ = [
    "PPOConfig",
    "PPO",
    "clipped_surrogate_loss",
    "value_loss",
    "action_bound_loss",
    "policy_diagnostics",
    "normalize_advantages",
    "explained_variance",
]

ADV_NORM_MODES = ("batch", "minibatch", "none")


@dataclass
class PPOConfig:
    clip_eps: float = 0.2
    epochs: int = 5
    minibatch_size: int = 512
    actor_lr: float = 2e-4
    critic_lr: float = 1e-3
    value_loss_coef: float = 0.5        # scales the critic loss (only matters with grad clipping, Adam is scale-free)
    entropy_coef: float = 0.0           # AMP uses none
    max_grad_norm: float | None = 1.0   # per optimiser; None disables
    gamma: float = 0.95                 # AMP paper
    lam: float = 0.95
    clip_value: bool = False            # PPO2-style value clipping around the old value
    value_clip_eps: float | None = None  # None: use clip_eps
    bound_loss_coef: float = 0.0        # IsaacGymEnvs AMP uses 10; 0 disables
    action_bound: float = 1.0
    adv_norm: str = "batch"             # "batch" | "minibatch" | "none"
    target_kl: float | None = None      # stop the epoch loop early once the epoch's mean approx_kl exceeds it
    adam_eps: float = 1e-5
    max_behaviour_weight: float = 2.0   # truncation of pi_prox / pi_behaviour for a lagged batch
    desired_kl: float | None = None     # adapt the actor lr after each update to hold approx_kl near this
    actor_lr_range: tuple[float, float] = (1e-5, 1e-3)  # where the adaptive actor lr stays

    def __post_init__(self):
        def check(ok: bool, msg: str):
            if not ok:
                raise ValueError(f"PPOConfig: {msg}")
        check(0.0 < self.clip_eps < 1.0, f"clip_eps must be in (0, 1), got {self.clip_eps}")
        check(isinstance(self.epochs, int) and self.epochs >= 1, f"epochs must be an int >= 1, got {self.epochs}")
        check(isinstance(self.minibatch_size, int) and self.minibatch_size >= 1,
              f"minibatch_size must be an int >= 1, got {self.minibatch_size}")
        check(self.actor_lr > 0 and self.critic_lr > 0, f"learning rates must be > 0, got "
              f"{self.actor_lr}, {self.critic_lr}")
        check(self.value_loss_coef > 0, f"value_loss_coef must be > 0, got {self.value_loss_coef}")
        check(self.entropy_coef >= 0, f"entropy_coef must be >= 0, got {self.entropy_coef}")
        check(self.max_grad_norm is None or self.max_grad_norm > 0,
              f"max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        check(0.0 <= self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0,
              f"gamma and lam must be in [0, 1], got {self.gamma}, {self.lam}")
        check(self.value_clip_eps is None or self.value_clip_eps > 0,
              f"value_clip_eps must be > 0 or None, got {self.value_clip_eps}")
        check(self.bound_loss_coef >= 0, f"bound_loss_coef must be >= 0, got {self.bound_loss_coef}")
        check(self.action_bound > 0, f"action_bound must be > 0, got {self.action_bound}")
        check(self.adv_norm in ADV_NORM_MODES, f"adv_norm must be one of {ADV_NORM_MODES}, got {self.adv_norm!r}")
        check(self.target_kl is None or self.target_kl > 0, f"target_kl must be > 0 or None, got {self.target_kl}")
        check(self.adam_eps > 0, f"adam_eps must be > 0, got {self.adam_eps}")
        check(self.desired_kl is None or self.desired_kl > 0, f"desired_kl must be > 0 or None, got {self.desired_kl}")
        lo, hi = self.actor_lr_range
        check(self.desired_kl is None or 0 < lo <= self.actor_lr <= hi,
              f"actor_lr = {self.actor_lr}: expected within actor_lr_range {self.actor_lr_range}")
        check(self.max_behaviour_weight >= 1.0,
              f"max_behaviour_weight must be >= 1, got {self.max_behaviour_weight}")


# ---------------------------------------------------------------------------------------------
# Pure loss functions (tested on hand-checked batches)
# ---------------------------------------------------------------------------------------------

def clipped_surrogate_loss(log_probs: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor,
                           clip_eps: float) -> torch.Tensor:
    """``-mean(min(r * A, clip(r, 1 - eps, 1 + eps) * A))`` with ``r = exp(log_probs - old_log_probs)``."""
    ratio = torch.exp(log_probs - old_log_probs)
    unclipped = ratio * advantages
    clipped = torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages
    return -torch.min(unclipped, clipped).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor, old_values: torch.Tensor | None = None,
               clip_eps: float | None = None) -> torch.Tensor:
    """``0.5 * mean((V - R)^2)``; with ``clip_eps`` and ``old_values`` the PPO2 clipped form
    ``0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))``."""
    err = (values - returns).pow(2)
    if clip_eps is not None:
        if old_values is None:
            raise ValueError("value clipping needs old_values")
        v_clipped = old_values + torch.clamp(values - old_values, -clip_eps, clip_eps)
        err = torch.max(err, (v_clipped - returns).pow(2))
    return 0.5 * err.mean()


def action_bound_loss(action_mean: torch.Tensor, bound: float = 1.0) -> torch.Tensor:
    """``mean_batch(sum_dims(relu(mu - b)^2 + relu(-b - mu)^2))`` - zero inside ``[-b, b]``."""
    excess = torch.relu(action_mean - bound) + torch.relu(-bound - action_mean)
    return excess.pow(2).sum(-1).mean()


@torch.no_grad()
def policy_diagnostics(log_probs: torch.Tensor, old_log_probs: torch.Tensor, clip_eps: float):
    """``(approx_kl, clip_fraction)`` as floats."""
    log_ratio = log_probs - old_log_probs
    ratio = torch.exp(log_ratio)
    approx_kl = ((ratio - 1.0) - log_ratio).mean()
    clip_fraction = ((ratio - 1.0).abs() > clip_eps).float().mean()
    return float(approx_kl), float(clip_fraction)


def normalize_advantages(advantages: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit (population) std; a batch of one sample becomes 0."""
    return (advantages - advantages.mean()) / (advantages.std(unbiased=False) + eps)


@torch.no_grad()
def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    var = returns.var(unbiased=False)
    return float("nan") if var == 0 else float(1.0 - (returns - values).var(unbiased=False) / var)


# ---------------------------------------------------------------------------------------------
# The update
# ---------------------------------------------------------------------------------------------

class PPO:
    """PPO learner for an :class:`ActorCritic` (weights updated in place)."""

    def __init__(self, actor_critic: ActorCritic, config: PPOConfig | None = None):
        self.ac = actor_critic
        self.config = config = config or PPOConfig()
        self.actor_params = [p for p in actor_critic.actor.parameters() if p.requires_grad]
        self.critic_params = [p for p in actor_critic.critic.parameters() if p.requires_grad]
        self.actor_optimizer = torch.optim.Adam(self.actor_params, lr=config.actor_lr, eps=config.adam_eps)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=config.critic_lr, eps=config.adam_eps)
        self.num_updates = 0

    def set_learning_rates(self, actor_lr: float | None = None, critic_lr: float | None = None) -> None:
        for opt, lr in ((self.actor_optimizer, actor_lr), (self.critic_optimizer, critic_lr)):
            if lr is not None:
                for group in opt.param_groups:
                    group["lr"] = lr

    def _clip(self, params) -> float:
        if self.config.max_grad_norm is None:
            norms = [p.grad.norm() for p in params if p.grad is not None]
            return float(torch.stack(norms).norm()) if norms else 0.0
        return float(nn.utils.clip_grad_norm_(params, self.config.max_grad_norm))

    def update(self, batch: RolloutBatch | RolloutStorage, generator: torch.Generator | None = None,
               advantage_weights: torch.Tensor | None = None) -> dict:
        """Run ``epochs`` passes of minibatch PPO over ``batch``; returns mean stats over minibatches.
        ``advantage_weights`` (B,): per-sample weights on the (normalised) advantages, for a lagged batch."""
        cfg = self.config
        if isinstance(batch, RolloutStorage):
            batch = batch.flatten()
        device = self.ac.actor.log_std.device
        batch = batch.to(device)
        if cfg.adv_norm == "batch":
            batch = dataclasses.replace(batch, advantages=normalize_advantages(batch.advantages))
        if advantage_weights is not None:
            batch = dataclasses.replace(batch, advantages=batch.advantages * advantage_weights.to(device))
        v_clip = (cfg.value_clip_eps or cfg.clip_eps) if cfg.clip_value else None
        self.ac.train()

        sums: dict[str, float] = {}
        n_mb, epochs_run = 0, 0
        for _epoch in range(cfg.epochs):
            epoch_kl, epoch_mb = 0.0, 0
            for mb in batch.minibatches(cfg.minibatch_size, generator):
                log_prob, entropy, value, mean = self.ac.evaluate(mb.obs, mb.actions, with_mean=True)
                adv = normalize_advantages(mb.advantages) if cfg.adv_norm == "minibatch" else mb.advantages

                pg_loss = clipped_surrogate_loss(log_prob, mb.log_probs, adv, cfg.clip_eps)
                ent = entropy.mean()
                b_loss = action_bound_loss(mean, cfg.action_bound) if cfg.bound_loss_coef > 0 else pg_loss.new_zeros(())
                v_loss = value_loss(value, mb.returns, mb.values, v_clip)
                actor_loss = pg_loss - cfg.entropy_coef * ent + cfg.bound_loss_coef * b_loss
                critic_loss = cfg.value_loss_coef * v_loss

                self.actor_optimizer.zero_grad(set_to_none=True)
                self.critic_optimizer.zero_grad(set_to_none=True)
                (actor_loss + critic_loss).backward()   # disjoint parameters: each net gets its own gradient
                actor_gn = self._clip(self.actor_params)
                critic_gn = self._clip(self.critic_params)
                self.actor_optimizer.step()
                self.critic_optimizer.step()

                approx_kl, clip_frac = policy_diagnostics(log_prob, mb.log_probs, cfg.clip_eps)
                for k, v in (("policy_loss", pg_loss.item()), ("value_loss", v_loss.item()),
                             ("entropy", ent.item()), ("bound_loss", b_loss.item()), ("approx_kl", approx_kl),
                             ("clip_fraction", clip_frac), ("actor_grad_norm", actor_gn),
                             ("critic_grad_norm", critic_gn), ("action_mean_abs", mean.detach().abs().mean().item())):
                    sums[k] = sums.get(k, 0.0) + v
                n_mb += 1
                epoch_kl += approx_kl
                epoch_mb += 1
            epochs_run += 1
            if cfg.target_kl is not None and epoch_kl / epoch_mb > cfg.target_kl:
                break

        self.num_updates += 1
        stats = {k: v / n_mb for k, v in sums.items()}
        if cfg.desired_kl is not None:
            self._adapt_actor_lr(stats["approx_kl"])
        stats["actor_lr"] = self.actor_optimizer.param_groups[0]["lr"]
        stats.update(epochs_run=epochs_run, num_minibatches=n_mb,
                     explained_variance=explained_variance(batch.values, batch.returns),
                     std=float(self.ac.actor.log_std.detach().exp().mean()))
        return stats

    def _adapt_actor_lr(self, approx_kl: float) -> None:
        lr = self.actor_optimizer.param_groups[0]["lr"]
        if approx_kl > 1.5 * self.config.desired_kl:
            lr /= 1.2
        elif approx_kl < self.config.desired_kl / 1.5:
            lr *= 1.2
        lo, hi = self.config.actor_lr_range
        self.set_learning_rates(actor_lr=min(max(lr, lo), hi))

    @torch.no_grad()
    def proximal(self, batch: RolloutBatch) -> tuple[RolloutBatch, torch.Tensor, dict]:
        """``batch`` (sampled by an older policy) with ``log_probs`` of the current policy, the truncated
        weights ``pi_prox / pi_behaviour`` for :meth:`update`, and how far the two policies lie apart."""
        device = self.ac.actor.log_std.device
        batch = batch.to(device)
        prox = self.ac.evaluate(batch.obs, batch.actions)[0]
        log_ratio = prox - batch.log_probs
        ratio = torch.exp(log_ratio)
        weights = ratio.clamp(max=self.config.max_behaviour_weight)
        stats = {"behaviour_kl": float(((ratio - 1.0) - log_ratio).mean()),
                 "behaviour_weight_truncated": float((ratio > self.config.max_behaviour_weight).float().mean())}
        return dataclasses.replace(batch, log_probs=prox), weights, stats

    def state_dict(self) -> dict:
        return {"actor_critic": self.ac.state_dict(), "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(), "num_updates": self.num_updates,
                "config": dataclasses.asdict(self.config)}

    def load_state_dict(self, state: dict) -> None:
        self.ac.load_state_dict(state["actor_critic"])
        # deepcopy: Optimizer.load_state_dict may keep references to the given tensors (live state dicts)
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self.num_updates = int(state.get("num_updates", 0))
