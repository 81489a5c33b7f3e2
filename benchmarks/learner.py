"""Benchmark of the learning side: the learner update against bare passes over the same networks, measured
side by side in one run on this machine (the whole system against its sampling alone: ``bench train``)."""
from __future__ import annotations

import contextlib
import time

import torch

from actors.env import HumanoidEnv
from nets.networks import ActorCritic, Discriminator
from learner.amp import AMPDiscriminatorTrainer
from learner.app.config import preset_config
from learner.ppo import PPO
from learner.storage import RolloutStorage


def _sizes(cfg) -> tuple[int, int, int]:
    """(observation, action, AMP observation) sizes of the preset's env."""
    env = HumanoidEnv(cfg.env)
    return env.observation_size, env.action_size, env.amp_obs_size


def _fake_storage(cfg, ac: ActorCritic, g: torch.Generator) -> RolloutStorage:
    """A batch of the configured size whose actions and log-probs come from the policy itself, so PPO
    sees realistic ratios (random log-probs would overflow the ratio and fill the nets with NaN)."""
    T, N = cfg.run.horizon, cfg.run.actors * cfg.run.envs_per_actor
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    obs = r(T, N, ac.obs_size)
    actions, log_probs, values = ac.act(obs, generator=g)
    return RolloutStorage.from_arrays(obs=obs, actions=actions, log_probs=log_probs, values=values,
                                      rewards=r(T, N), terminated=torch.zeros(T, N, dtype=torch.bool),
                                      truncated=torch.zeros(T, N, dtype=torch.bool), final_values=r(T, N),
                                      last_values=r(N))


def _learner_parts(cfg, sizes: tuple[int, int, int], seed: int = 0):
    """The preset's networks and update rules (seeded), a synthetic batch for them and its AMP samples."""
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    net = cfg.network
    obs_size, action_size, amp_size = sizes
    ac = ActorCritic(obs_size, action_size, net.policy_hidden, net.activation, net.init_log_std)
    disc = Discriminator(amp_size, net.disc_hidden, net.activation)
    ppo, amp = PPO(ac, cfg.ppo), AMPDiscriminatorTrainer(disc, cfg.amp)
    storage = _fake_storage(cfg, ac, g)
    B = storage.num_steps * storage.num_envs
    agent, demo = torch.randn(B, amp_size, generator=g), torch.randn(B, amp_size, generator=g)
    return ac, disc, ppo, amp, storage, agent, demo, g


def _precision(dtype: torch.dtype | None):
    """bf16 autocast on the CPU for ``torch.bfloat16`` (the weights and Adam stay fp32), else fp32."""
    return contextlib.nullcontext() if dtype is None else torch.autocast("cpu", dtype=dtype)


def _update_rate(cfg, sizes: tuple[int, int, int], seconds: float,
                 dtype: torch.dtype | None = None) -> tuple[float, int, int]:
    _, _, ppo, amp, storage, agent, demo, g = _learner_parts(cfg, sizes)
    B = storage.num_steps * storage.num_envs
    samples, start = 0, time.perf_counter()
    ppo_mb = disc_mb = 0
    while time.perf_counter() - start < seconds or samples == 0:
        storage.compute_returns(cfg.ppo.gamma, cfg.ppo.lam)
        with _precision(dtype):
            s1 = ppo.update(storage, g)
            s2 = amp.update(agent, demo, g)
        ppo_mb, disc_mb = s1["num_minibatches"], s2["num_minibatches"]
        samples += B
    return samples / (time.perf_counter() - start), ppo_mb, disc_mb


def update_difference(cfg, sizes: tuple[int, int, int], dtype: torch.dtype | None) -> dict[str, float]:
    """How far one learner update in ``dtype`` (None: fp32) moves the weights from where the fp32 update
    moves them, from the same start on the same batch in the same minibatch order: ``|d - d_fp32| /
    |d_fp32|`` over the policy's and the discriminator's parameters (d: the update's change of the
    weights). ``*_reshuffled``: the same for an fp32 update that only draws its minibatches in another
    order, the spread an update has anyway (many Adam steps amplify any difference)."""
    def moved(precision, order_seed: int):
        ac, disc, ppo, amp, storage, agent, demo, _ = _learner_parts(cfg, sizes, seed=1)
        g = torch.Generator().manual_seed(order_seed)
        nets = (list(ac.parameters()), list(disc.parameters()))
        before = [[p.detach().clone() for p in ps] for ps in nets]
        storage.compute_returns(cfg.ppo.gamma, cfg.ppo.lam)
        with _precision(precision):
            ppo.update(storage, g)
            amp.update(agent, demo, g)
        return [torch.cat([(p.detach() - b).flatten() for p, b in zip(ps, bs)]) for ps, bs in zip(nets, before)]

    reference, other, reshuffled = moved(None, 0), moved(dtype, 0), moved(None, 1)
    figures = {}
    for i, part in enumerate(("policy", "discriminator")):
        scale = reference[i].norm()
        figures[part] = float((other[i] - reference[i]).norm() / scale)
        figures[f"{part}_reshuffled"] = float((reshuffled[i] - reference[i]).norm() / scale)
    return figures


def _bare_rate(cfg, sizes: tuple[int, int, int], seconds: float, ppo_mb: int, disc_mb: int) -> float:
    """Same passes with nothing but forward, mean, backward, Adam."""
    g = torch.Generator().manual_seed(1)
    net = cfg.network
    obs_size, action_size, amp_size = sizes
    ac = ActorCritic(obs_size, action_size, net.policy_hidden, net.activation)
    disc = Discriminator(amp_size, net.disc_hidden, net.activation)
    opt_a = torch.optim.Adam(ac.parameters(), lr=1e-4)
    opt_d = torch.optim.Adam(disc.parameters(), lr=1e-4)
    B = cfg.run.horizon * cfg.run.actors * cfg.run.envs_per_actor
    mb, dmb = cfg.ppo.minibatch_size, cfg.amp.disc_minibatch_size
    obs, amp_x = torch.randn(mb, obs_size, generator=g), torch.randn(2 * dmb, amp_size, generator=g)
    samples, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or samples == 0:
        for _ in range(ppo_mb):
            loss = ac.actor(obs).mean() + ac.critic(obs).mean()
            opt_a.zero_grad()
            loss.backward()
            opt_a.step()
        for _ in range(disc_mb):
            loss = disc(amp_x).mean()
            opt_d.zero_grad()
            loss.backward()
            opt_d.step()
        samples += B
    return samples / (time.perf_counter() - start)


def run_benchmark(seconds: float = 2.0) -> dict[str, float]:
    """Flat dict of floats:

    - ``learner_update_samples_per_s``: transitions per second through one full learner update (PPO epochs
      over the batch plus the discriminator epochs with gradient penalty and replay), default preset sizes;
    - ``learner_bare_samples_per_s``: the same number of forward/backward/Adam passes over the same network
      sizes, with nothing else (no losses beyond a mean, no GAE, no penalty), on the same threads;
    - ``learner_update_efficiency`` = update / bare (target >= 0.7).
    """
    cfg = preset_config("default", iterations=100)
    torch.set_num_threads(cfg.run.learner_threads)
    sizes = _sizes(cfg)
    update, ppo_mb, disc_mb = _update_rate(cfg, sizes, seconds * 2)
    bare = _bare_rate(cfg, sizes, seconds * 2, ppo_mb, disc_mb)
    return {
        "learner_update_samples_per_s": update,
        "learner_bare_samples_per_s": bare,
        "learner_update_efficiency": update / bare,
    }
