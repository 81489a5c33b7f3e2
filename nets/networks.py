"""The networks shared by the rollout actors and the learner: policy and critic, discriminator, style reward,
Gaussian action sampling, and parameters as float32 arrays for the wire."""
from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn

__all__ = [
    "ACTIVATIONS",
    "MLP",
    "Policy",
    "ValueNet",
    "ActorCritic",
    "Discriminator",
    "STYLE_REWARD_FORMS",
    "style_reward",
    "gaussian_sample",
    "gaussian_log_prob",
    "gaussian_entropy",
    "state_to_arrays",
    "load_arrays",
]

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "tanh": nn.Tanh,
    "silu": nn.SiLU,
}

_INPLACE_ACTIVATIONS: dict[type, Callable[[torch.Tensor], torch.Tensor]] = {
    nn.ReLU: torch.relu_,
    nn.ELU: lambda x: nn.functional.elu(x, inplace=True),
    nn.Tanh: torch.tanh_,
    nn.SiLU: lambda x: nn.functional.silu(x, inplace=True),
}
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
# -log(1e-4): the cap of the bce style reward, ``-log(max(1 - sigmoid(d), 1e-4))``.
_BCE_REWARD_CAP = -math.log(1e-4)


class MLP(nn.Module):
    """``Linear -> act -> ... -> Linear``; hidden layers orthogonally initialised.

    ``output_gain`` is the orthogonal gain of the last layer (small for a policy
    mean so initial actions are near zero; ``None`` keeps PyTorch's default
    init).  ``output_size=None`` ends with the last hidden activation (a trunk).
    """

    def __init__(self, input_size: int, output_size: int | None, hidden: Sequence[int] = (1024, 512),
                 activation: str = "relu", output_gain: float | None = 1.0):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose from {sorted(ACTIVATIONS)}")
        if input_size <= 0 or (output_size is not None and output_size <= 0):
            raise ValueError(f"sizes must be positive, got input {input_size}, output {output_size}")
        hidden = tuple(int(h) for h in hidden)
        if any(h <= 0 for h in hidden):
            raise ValueError(f"hidden sizes must be positive, got {hidden}")
        gain = nn.init.calculate_gain("relu" if activation in ("relu", "silu", "elu") else activation)
        layers: list[nn.Module] = []
        size = input_size
        for h in hidden:
            lin = nn.Linear(size, h)
            nn.init.orthogonal_(lin.weight, gain)
            nn.init.zeros_(lin.bias)
            layers += [lin, ACTIVATIONS[activation]()]
            size = h
        if output_size is not None:
            out = nn.Linear(size, output_size)
            if output_gain is not None:
                nn.init.orthogonal_(out.weight, output_gain)
                nn.init.zeros_(out.bias)
            layers.append(out)
            size = output_size
        self.output_size = size
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def snapshot_forward(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """An inference-only ``forward`` of the current weights for 2-D inputs (no autograd).

        The same operations as :meth:`forward` (``x @ W^T + b`` and the activation) on a copy of the
        weights transposed once, without the per-module call overhead: what the rollout actors run
        every control step on a few dozen observations, where that overhead, not the arithmetic,
        dominates. A snapshot: build a new one after the weights change.
        """
        steps: list[tuple[torch.Tensor, torch.Tensor] | Callable[[torch.Tensor], torch.Tensor]] = []
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                steps.append((layer.weight.detach().t().contiguous(), layer.bias.detach().clone()))
            else:
                steps.append(_INPLACE_ACTIVATIONS[type(layer)])

        def forward(x: torch.Tensor) -> torch.Tensor:
            with torch.inference_mode():
                for step in steps:
                    x = torch.addmm(step[1], x, step[0]) if isinstance(step, tuple) else step(x)
            return x

        return forward


def gaussian_sample(mean: torch.Tensor, std: torch.Tensor, noise: torch.Tensor,
                    out: torch.Tensor | None = None) -> torch.Tensor:
    """Actions of a diagonal Gaussian from standard normal ``noise``: ``mean + std * noise`` as one fused
    ``addcmul`` (``out`` receives them without allocating). The one sampling rule of every caller."""
    return torch.addcmul(mean, std, noise, out=out)


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Log density of a diagonal Gaussian, summed over the last (action) axis."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - _LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor, batch_shape: torch.Size) -> torch.Tensor:
    """Entropy of a diagonal Gaussian (state-independent std) broadcast to ``batch_shape``."""
    ent = (0.5 + _LOG_SQRT_2PI + log_std).sum(-1)
    return ent.expand(batch_shape)


class Policy(nn.Module):
    """Gaussian policy: an MLP gives the action mean, ``log_std`` is a state-independent parameter.

    AMP uses a fixed, small std; here it is a parameter initialised at
    ``init_log_std`` and learnable unless ``learn_std=False``.
    """

    def __init__(self, obs_size: int, action_size: int, hidden: Sequence[int] = (1024, 512),
                 activation: str = "relu", init_log_std: float = -1.0, learn_std: bool = True):
        super().__init__()
        self.obs_size, self.action_size = int(obs_size), int(action_size)
        self.mean_net = MLP(obs_size, action_size, hidden, activation, output_gain=0.01)
        self.log_std = nn.Parameter(torch.full((action_size,), float(init_log_std)), requires_grad=learn_std)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Action mean, shape ``obs.shape[:-1] + (action_size,)``."""
        return self.mean_net(obs)


class ValueNet(nn.Module):
    """Separate critic ``V(s)`` (AMP does not share a trunk between actor and critic)."""

    def __init__(self, obs_size: int, hidden: Sequence[int] = (1024, 512), activation: str = "relu"):
        super().__init__()
        self.net = MLP(obs_size, 1, hidden, activation, output_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Values, shape ``obs.shape[:-1]``."""
        return self.net(obs).squeeze(-1)


class ActorCritic(nn.Module):
    """Holds the :class:`Policy` (``.actor``) and the :class:`ValueNet` (``.critic``).

    Every network takes *normalised* observations; the normalisers live outside the modules so that
    their statistics travel on their own. ``act`` samples without gradients; ``evaluate`` is what PPO
    calls on stored ``(obs, actions)`` (with gradients). ``log_prob`` is summed over action
    dimensions; ``value`` has the batch shape. (The attribute names are the keys of the checkpoints'
    ``state_dict``.)
    """

    def __init__(self, obs_size: int, action_size: int, hidden: Sequence[int] = (1024, 512),
                 activation: str = "relu", init_log_std: float = -1.0, learn_std: bool = True,
                 critic_hidden: Sequence[int] | None = None):
        super().__init__()
        self.obs_size, self.action_size = int(obs_size), int(action_size)
        self.actor = Policy(obs_size, action_size, hidden, activation, init_log_std, learn_std)
        self.critic = ValueNet(obs_size, hidden if critic_hidden is None else critic_hidden, activation)

    @property
    def log_std(self) -> torch.Tensor:
        """The policy's state-independent log standard deviation, shape ``(action_size,)``."""
        return self.actor.log_std

    def mean_snapshot(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The action mean of the current weights as :meth:`MLP.snapshot_forward` (inference only, 2-D
        inputs): what a rollout runs every control step. Build a new one after the weights change."""
        return self.actor.mean_net.snapshot_forward()

    def _as_obs(self, obs) -> torch.Tensor:
        p = self.actor.log_std
        obs = torch.as_tensor(obs, dtype=p.dtype, device=p.device)
        if obs.shape[-1] != self.obs_size:
            raise ValueError(f"obs last dim {obs.shape[-1]} != obs_size {self.obs_size}")
        return obs

    @torch.no_grad()
    def act(self, obs, deterministic: bool = False, generator: torch.Generator | None = None):
        """Sample ``(action, log_prob, value)`` for a batch of (normalised) observations.

        ``deterministic=True`` returns the mean action (and its log density).
        Noise is drawn from ``generator`` so a seeded rollout is reproducible.
        """
        obs = self._as_obs(obs)
        mean = self.actor(obs)
        log_std = self.actor.log_std
        if deterministic:
            action = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            action = gaussian_sample(mean, torch.exp(log_std), noise)
        return action, gaussian_log_prob(mean, log_std, action), self.critic(obs)

    def evaluate(self, obs, actions, *, with_mean: bool = False):
        """``(log_prob, entropy, value)`` of given actions; ``with_mean=True`` appends the action mean."""
        obs = self._as_obs(obs)
        actions = torch.as_tensor(actions, dtype=obs.dtype, device=obs.device)
        mean = self.actor(obs)
        log_std = self.actor.log_std
        out = (gaussian_log_prob(mean, log_std, actions), gaussian_entropy(log_std, mean.shape[:-1]),
               self.critic(obs))
        return out + (mean,) if with_mean else out

    @torch.no_grad()
    def value(self, obs) -> torch.Tensor:
        """``V(s)`` without gradients (e.g. bootstrap values of final observations)."""
        return self.critic(self._as_obs(obs))


class Discriminator(nn.Module):
    """AMP discriminator: MLP trunk + a linear ``logits`` layer, ``D(x)`` of shape ``x.shape[:-1]``.

    The last layer is kept separate so the learner can regularise its weights
    (:meth:`logit_weights`); :meth:`all_weights` lists every weight matrix for
    weight decay.
    """

    def __init__(self, amp_obs_size: int, hidden: Sequence[int] = (1024, 512), activation: str = "relu"):
        super().__init__()
        self.amp_obs_size = int(amp_obs_size)
        self.trunk = MLP(amp_obs_size, None, hidden, activation)
        self.logits = nn.Linear(self.trunk.output_size, 1)
        nn.init.zeros_(self.logits.bias)

    def forward(self, amp_obs: torch.Tensor) -> torch.Tensor:
        return self.logits(self.trunk(amp_obs)).squeeze(-1)

    @torch.no_grad()
    def style_reward(self, amp_obs: torch.Tensor, form: str, normalizer=None) -> torch.Tensor:
        """Per-observation style reward :func:`style_reward` ``(D(x), form)`` of AMP observations
        ``amp_obs`` (float32, ``(..., amp_obs_size)``), normalised with ``normalizer`` first when one is
        given (a :class:`~nets.normalizer.RunningNormalizer`)."""
        x = amp_obs if normalizer is None else normalizer.normalize(amp_obs)
        return style_reward(self(x), form)

    def logit_weights(self) -> torch.Tensor:
        return self.logits.weight

    def all_weights(self) -> list[torch.Tensor]:
        return [m.weight for m in self.modules() if isinstance(m, nn.Linear)]


STYLE_REWARD_FORMS = ("lsgan", "bce")


def style_reward(logits, form: str = "lsgan"):
    """Style reward from discriminator logits ``d`` (numpy in -> numpy out, torch in -> torch out).

    * ``lsgan``: ``max(0, 1 - 0.25 * (d - 1)^2)`` (AMP paper, in ``[0, 1]``).
    * ``bce``: ``-log(max(1 - sigmoid(d), 1e-4))`` (MimicKit / IsaacGymEnvs),
      computed stably as ``min(softplus(d), -log(1e-4))`` since
      ``-log(1 - sigmoid(d)) = softplus(d)``; in ``[0, 9.21]``.
    """
    if form not in STYLE_REWARD_FORMS:
        raise ValueError(f"unknown style reward form {form!r}; choose from {STYLE_REWARD_FORMS}")
    is_numpy = not isinstance(logits, torch.Tensor)
    d = torch.as_tensor(np.asarray(logits, dtype=np.float32)) if is_numpy else logits
    if form == "lsgan":
        r = torch.clamp(1.0 - 0.25 * (d - 1.0) ** 2, min=0.0)
    else:
        r = torch.clamp(nn.functional.softplus(d), max=_BCE_REWARD_CAP)
    return r.numpy() if is_numpy else r


def state_to_arrays(module: nn.Module) -> dict[str, np.ndarray]:
    """Copy a module's state (parameters + buffers) into contiguous float32 numpy arrays."""
    out: dict[str, np.ndarray] = {}
    for name, t in module.state_dict().items():
        if not torch.is_floating_point(t):
            raise ValueError(f"state entry {name!r} has non-floating dtype {t.dtype}; cannot send as float32")
        out[name] = np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy(), dtype=np.float32).copy()
    return out


def load_arrays(module: nn.Module, arrays: Mapping[str, np.ndarray]) -> None:
    """Load arrays from :func:`state_to_arrays` in place; names, shapes and dtype (float32) must match exactly.

    Raises ``ValueError`` naming every missing / unexpected entry or mismatch;
    nothing is loaded if any check fails.
    """
    target = module.state_dict()
    missing = sorted(set(target) - set(arrays))
    unexpected = sorted(set(arrays) - set(target))
    problems = []
    if missing:
        problems.append(f"missing {missing}")
    if unexpected:
        problems.append(f"unexpected {unexpected}")
    for name in sorted(set(target) & set(arrays)):
        a = arrays[name]
        if not isinstance(a, np.ndarray):
            problems.append(f"{name!r} is {type(a).__name__}, not np.ndarray")
        elif a.dtype != np.float32:
            problems.append(f"{name!r} has dtype {a.dtype}, expected float32")
        elif tuple(a.shape) != tuple(target[name].shape):
            problems.append(f"{name!r} has shape {tuple(a.shape)}, expected {tuple(target[name].shape)}")
    if problems:
        raise ValueError(f"cannot load arrays into {type(module).__name__}: " + "; ".join(problems))
    # np.array(copy) because msgpack/frombuffer arrays are read-only.
    module.load_state_dict({k: torch.from_numpy(np.array(arrays[k], dtype=np.float32)) for k in target})
