"""AMP discriminator training: adversarial loss, gradient penalty, regularisers and agent replay."""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from nets.networks import STYLE_REWARD_FORMS, Discriminator, state_to_arrays
from learner.replay import ReplayBuffer
from learner.storage import minibatch_indices

__all__ = [
    "AMPConfig",
    "AMPDiscriminatorTrainer",
    "lsgan_loss",
    "bce_loss",
    "discriminator_loss",
    "gradient_penalty",
    "logit_regularization",
    "weight_decay_loss",
    "discriminator_accuracy",
]


@dataclass
class AMPConfig:
    form: str = "lsgan"              # style reward form and matching discriminator loss: "lsgan" | "bce"
    disc_lr: float = 1e-4
    gp_weight: float = 10.0          # penalty = gp_weight / 2 * mean ||grad D(demo)||^2
    logit_reg_weight: float = 0.05
    weight_decay: float = 1e-4
    replay_size: int = 200_000
    replay_fraction: float = 0.5     # share of each agent minibatch drawn from the replay buffer
    disc_minibatch_size: int = 512
    disc_epochs: int = 2             # passes over the current agent batch per learner iteration
    max_grad_norm: float | None = None
    adam_betas: tuple[float, float] = (0.9, 0.999)

    def __post_init__(self):
        def check(ok: bool, msg: str):
            if not ok:
                raise ValueError(f"AMPConfig: {msg}")
        check(self.form in STYLE_REWARD_FORMS, f"form must be one of {STYLE_REWARD_FORMS}, got {self.form!r}")
        check(self.disc_lr > 0, f"disc_lr must be > 0, got {self.disc_lr}")
        for name in ("gp_weight", "logit_reg_weight", "weight_decay"):
            check(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        check(isinstance(self.replay_size, int) and self.replay_size >= 1,
              f"replay_size must be an int >= 1, got {self.replay_size}")
        check(0.0 <= self.replay_fraction < 1.0, f"replay_fraction must be in [0, 1), got {self.replay_fraction}")
        check(isinstance(self.disc_minibatch_size, int) and self.disc_minibatch_size >= 1,
              f"disc_minibatch_size must be an int >= 1, got {self.disc_minibatch_size}")
        check(isinstance(self.disc_epochs, int) and self.disc_epochs >= 1,
              f"disc_epochs must be an int >= 1, got {self.disc_epochs}")
        check(self.max_grad_norm is None or self.max_grad_norm > 0,
              f"max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        self.adam_betas = tuple(float(b) for b in self.adam_betas)
        check(len(self.adam_betas) == 2 and all(0 <= b < 1 for b in self.adam_betas),
              f"adam_betas must be two values in [0, 1), got {self.adam_betas}")


# ---------------------------------------------------------------------------------------------
# Pure loss terms
# ---------------------------------------------------------------------------------------------

def lsgan_loss(demo_logits: torch.Tensor, agent_logits: torch.Tensor) -> torch.Tensor:
    return 0.5 * ((demo_logits - 1.0).pow(2).mean() + (agent_logits + 1.0).pow(2).mean())


def bce_loss(demo_logits: torch.Tensor, agent_logits: torch.Tensor) -> torch.Tensor:
    return 0.5 * (F.binary_cross_entropy_with_logits(demo_logits, torch.ones_like(demo_logits))
                  + F.binary_cross_entropy_with_logits(agent_logits, torch.zeros_like(agent_logits)))


def discriminator_loss(demo_logits: torch.Tensor, agent_logits: torch.Tensor, form: str) -> torch.Tensor:
    if form == "lsgan":
        return lsgan_loss(demo_logits, agent_logits)
    if form == "bce":
        return bce_loss(demo_logits, agent_logits)
    raise ValueError(f"unknown form {form!r}; choose from {STYLE_REWARD_FORMS}")


def gradient_penalty(demo_logits: torch.Tensor, demo_obs: torch.Tensor, weight: float) -> torch.Tensor:
    """``weight / 2 * mean_i ||d D(x_i) / d x_i||^2``; ``demo_logits`` must be computed from
    ``demo_obs`` (which requires grad).  The graph is kept so the penalty can be minimised."""
    (grad,) = torch.autograd.grad(demo_logits.sum(), demo_obs, create_graph=True)
    return 0.5 * weight * grad.pow(2).sum(-1).mean()


def logit_regularization(discriminator: Discriminator, weight: float) -> torch.Tensor:
    return weight * discriminator.logit_weights().pow(2).sum()


def weight_decay_loss(discriminator: Discriminator, weight: float) -> torch.Tensor:
    return weight * sum(w.pow(2).sum() for w in discriminator.all_weights())


@torch.no_grad()
def discriminator_accuracy(demo_logits: torch.Tensor, agent_logits: torch.Tensor) -> tuple[float, float]:
    """``(demo_acc, agent_acc)``: share of demo logits ``> 0`` and of agent logits ``< 0``."""
    return float((demo_logits > 0).float().mean()), float((agent_logits < 0).float().mean())


# ---------------------------------------------------------------------------------------------
# The trainer
# ---------------------------------------------------------------------------------------------

class AMPDiscriminatorTrainer:
    """Trains the discriminator on normalised agent AMP observations vs. demonstration ones; owns its
    optimiser and the agent replay buffer.

    Losses (``d = D(x)`` logits; demo = reference motion, agent = policy):

    * ``lsgan`` (AMP paper): ``0.5 * (mean((d_demo - 1)^2) + mean((d_agent + 1)^2))``;
    * ``bce`` (MimicKit / IsaacGymEnvs): ``0.5 * (BCE(d_demo, 1) + BCE(d_agent, 0))``;
    * gradient penalty on demonstrations: ``gp_weight / 2 * mean ||grad_x D(x_demo)||^2`` (paper
      convention, default ``gp_weight = 10``; IsaacGymEnvs writes ``w * mean||g||^2`` with ``w = 5``,
      the same penalty);
    * logit regularisation: ``logit_reg_weight * sum(W_last^2)`` (IsaacGymEnvs, 0.05);
    * weight decay: ``weight_decay * sum over all weight matrices of W^2``, an explicit L2 term in the
      loss as IsaacGymEnvs (``disc_weight_decay = 1e-4``), biases excluded.

    Accuracy is the share of logits on the right side of ``d = 0`` (demo ``> 0``, agent ``< 0``), the
    decision boundary of both forms (lsgan targets +-1, bce ``sigmoid(0) = 0.5``).

    Replay: the agent side of each minibatch is ``1 - replay_fraction`` current samples and
    ``replay_fraction`` samples from :class:`learner.replay.ReplayBuffer` (once it has data); the
    current batch is added to the buffer after the update. The buffer holds observations normalised
    with the statistics at the time they were added.
    """

    def __init__(self, discriminator: Discriminator, config: AMPConfig | None = None):
        self.disc = discriminator
        self.config = config = config or AMPConfig()
        self.optimizer = torch.optim.Adam(discriminator.parameters(), lr=config.disc_lr, betas=config.adam_betas)
        self.replay = ReplayBuffer(config.replay_size, discriminator.amp_obs_size)
        self.num_updates = 0

    @property
    def device(self) -> torch.device:
        return self.disc.logits.weight.device

    def _tensor(self, x) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(x, dtype=np.float32) if not isinstance(x, torch.Tensor) else x,
                            device=self.device).float()
        if t.ndim != 2 or t.shape[1] != self.disc.amp_obs_size or len(t) == 0:
            raise ValueError(f"expected a non-empty (n, {self.disc.amp_obs_size}) batch, got {tuple(t.shape)}")
        return t

    def update(self, agent_obs, demo_obs, generator: torch.Generator | None = None) -> dict:
        """Train on normalised ``agent_obs`` (n, D) vs ``demo_obs`` (m, D); returns mean stats."""
        cfg = self.config
        agent, demo = self._tensor(agent_obs), self._tensor(demo_obs)
        self.disc.train()
        sums: dict[str, float] = {}
        n_mb = 0
        for _epoch in range(cfg.disc_epochs):
            for idx in minibatch_indices(len(agent), cfg.disc_minibatch_size, generator):
                n = len(idx)
                n_replay = int(round(n * cfg.replay_fraction)) if len(self.replay) > 0 else 0
                agent_mb = agent[idx[: n - n_replay].to(self.device)]
                if n_replay:
                    replayed = torch.from_numpy(self.replay.sample(n_replay, generator)).to(self.device)
                    agent_mb = torch.cat([agent_mb, replayed])
                demo_idx = torch.randint(0, len(demo), (n,), generator=generator).to(self.device)
                demo_mb = demo[demo_idx].requires_grad_(True)

                demo_logits = self.disc(demo_mb)
                agent_logits = self.disc(agent_mb)
                adv_loss = discriminator_loss(demo_logits, agent_logits, cfg.form)
                gp = gradient_penalty(demo_logits, demo_mb, cfg.gp_weight)
                logit_reg = logit_regularization(self.disc, cfg.logit_reg_weight)
                wd = weight_decay_loss(self.disc, cfg.weight_decay)
                loss = adv_loss + gp + logit_reg + wd

                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm is not None:
                    nn.utils.clip_grad_norm_(self.disc.parameters(), cfg.max_grad_norm)
                self.optimizer.step()

                demo_acc, agent_acc = discriminator_accuracy(demo_logits, agent_logits)
                for k, v in (("disc_loss", adv_loss.item()), ("grad_penalty", gp.item()),
                             ("logit_reg", logit_reg.item()), ("weight_decay", wd.item()),
                             ("total_loss", loss.item()), ("disc_demo_acc", demo_acc),
                             ("disc_agent_acc", agent_acc), ("disc_demo_logit", demo_logits.mean().item()),
                             ("disc_agent_logit", agent_logits.mean().item())):
                    sums[k] = sums.get(k, 0.0) + v
                n_mb += 1
        self.replay.add(agent.detach().cpu().numpy())
        self.num_updates += 1
        stats = {k: v / n_mb for k, v in sums.items()}
        stats.update(num_minibatches=n_mb, replay_size=len(self.replay))
        return stats

    def snapshot(self) -> dict[str, np.ndarray]:
        """Discriminator weights as float32 arrays (``state_to_arrays``), for the actors' broadcast."""
        return state_to_arrays(self.disc)

    def state_dict(self, include_replay: bool = True) -> dict:
        state = {"discriminator": self.disc.state_dict(), "optimizer": self.optimizer.state_dict(),
                 "num_updates": self.num_updates, "config": dataclasses.asdict(self.config)}
        if include_replay:
            state["replay"] = self.replay.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.disc.load_state_dict(state["discriminator"])
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))  # never alias a live state
        self.num_updates = int(state.get("num_updates", 0))
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
