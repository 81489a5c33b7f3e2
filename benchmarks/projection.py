"""Projected wall time of the paper budget (10,000 learner steps) on 1, 2, 4 and 8 nodes, from the learner
update and one rollout actor's sampling measured here, for the paper preset and (for comparison) the default."""
from __future__ import annotations

import time
from typing import Any

import torch

from actors.rollout import RolloutWorker
from benchmarks.learner import _sizes, _update_rate, update_difference
from learner.app.config import preset_config
from nets.networks import ActorCritic, Discriminator, state_to_arrays
from nets.normalizer import RunningNormalizer
from protocol.messages import encode_broadcast

PAPER_STEPS = 10_000  # experiments/paper.toml's `paper` budget
NODES = (1, 2, 4, 8)
PRESETS = ("paper", "default")


def projected_seconds(learner_seconds: float, sampling_seconds: float, nodes: int, steps: int = PAPER_STEPS,
                      overlapped: bool = False) -> float:
    """Wall seconds of ``steps`` learner steps when each step's batch is sampled by ``nodes`` nodes side by
    side (one actor each, the batch split evenly: ``sampling_seconds`` / nodes, a perfect split) and
    updated on the one central learner (``learner_seconds``, whatever the nodes): one after the other when
    synchronous, at the same time (the slower one sets the pace) when overlapped."""
    if nodes < 1 or steps < 0 or learner_seconds < 0 or sampling_seconds < 0:
        raise ValueError(f"nodes = {nodes}, steps = {steps}, learner {learner_seconds} s, sampling "
                         f"{sampling_seconds} s: expected nodes >= 1 and nothing negative")
    sampling = sampling_seconds / nodes
    per_step = max(learner_seconds, sampling) if overlapped else learner_seconds + sampling
    return steps * per_step


def projection(preset: str, learner_seconds: float, sampling_seconds: float, nodes: tuple[int, ...] = NODES,
               steps: int = PAPER_STEPS) -> dict[str, float]:
    """``projection_{preset}_{N}_nodes_{sync,overlapped}_hours`` for each N of ``nodes``."""
    figures = {}
    for n in nodes:
        for mode in ("sync", "overlapped"):
            wall = projected_seconds(learner_seconds, sampling_seconds, n, steps, overlapped=mode == "overlapped")
            figures[f"projection_{preset}_{n}_nodes_{mode}_hours"] = wall / 3600
    return figures


def _broadcast(cfg, sizes: tuple[int, int, int]) -> tuple[bytes, float]:
    """A broadcast of the preset's networks (fresh weights) and the seconds its encoding took."""
    obs, act, amp = sizes
    net = cfg.network
    torch.manual_seed(0)
    policy = ActorCritic(obs, act, net.policy_hidden, net.activation, net.init_log_std)
    disc = Discriminator(amp, net.disc_hidden, net.activation)
    t0 = time.perf_counter()
    data = encode_broadcast(policy=state_to_arrays(policy), disc=state_to_arrays(disc), style_form=cfg.amp.form,
                            obs_norm_state=RunningNormalizer(obs).state_dict(),
                            amp_norm_state=RunningNormalizer(amp).state_dict(), policy_version=1, weights_version=1)
    return data, time.perf_counter() - t0


def sampling_seconds_per_step(cfg, broadcast: bytes, seconds: float) -> float:
    """Seconds one rollout actor (in this process, the preset's envs, horizon, networks and physics threads)
    takes for one step's whole batch (actors x envs x horizon transitions), from whole batches after a
    warm-up batch over about ``seconds``."""
    rc, net = cfg.run, cfg.network
    worker = RolloutWorker("projection", cfg.env.to_dict(), num_envs=rc.envs_per_actor, horizon=rc.horizon,
                           seed=0, policy_hidden=net.policy_hidden, disc_hidden=net.disc_hidden,
                           activation=net.activation, init_log_std=net.init_log_std, sim_threads=rc.sim_threads)
    worker.sample(broadcast)
    batches, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or batches == 0:
        worker.sample(broadcast)
        batches += 1
    per_actor_batch = (time.perf_counter() - start) / batches
    return per_actor_batch * rc.actors


def learner_seconds_per_step(cfg, seconds: float, dtype: torch.dtype | None = None) -> float:
    """Seconds of one learner update of ``cfg`` on a synthetic batch of its size (as ``bench learner``;
    ``dtype``: under that autocast)."""
    torch.set_num_threads(cfg.run.learner_threads)
    return cfg.run.transitions_per_iteration / _update_rate(cfg, _sizes(cfg), seconds, dtype)[0]


def measure(preset: str, seconds: float, minibatches: tuple[int, ...] = (), bf16: bool = False) -> dict[str, float]:
    """The preset's learner seconds per step (one thread) and sampling seconds per step (one actor), and the
    projection from them; for each of ``minibatches``, the learner again with that PPO and discriminator
    minibatch (``projection_{preset}_minibatch_{M}_*``, the same sampling). With ``bf16``, the preset's
    learner again under bf16 autocast (``projection_{preset}_bf16_*``), and how far one bf16 update moves
    the weights from the fp32 one (``projection_{preset}_bf16_update_difference_{policy,discriminator}``)."""
    cfg = preset_config(preset, iterations=PAPER_STEPS)
    sizes = _sizes(cfg)
    learner_s = learner_seconds_per_step(cfg, seconds)
    data, encode_s = _broadcast(cfg, sizes)
    sampling_s = sampling_seconds_per_step(cfg, data, seconds)
    figures = {f"projection_{preset}_batch_transitions": cfg.run.transitions_per_iteration,
               f"projection_{preset}_learner_seconds_per_step": learner_s,
               f"projection_{preset}_sampling_seconds_per_step_1_actor": sampling_s,
               f"projection_{preset}_broadcast_mb": len(data) / 1e6,
               f"projection_{preset}_broadcast_encode_seconds": encode_s,
               **projection(preset, learner_s, sampling_s)}
    variants = [(f"{preset}_minibatch_{m}", cfg.with_settings([f"ppo.minibatch_size={m}",
                                                              f"amp.disc_minibatch_size={m}"]), None)
                for m in minibatches]
    for name, variant, dtype in variants + ([(f"{preset}_bf16", cfg, torch.bfloat16)] if bf16 else []):
        variant_s = learner_seconds_per_step(variant, seconds, dtype)
        figures[f"projection_{name}_learner_seconds_per_step"] = variant_s
        figures.update(projection(name, variant_s, sampling_s))
    if bf16:
        # Native bf16 matmuls need AVX-512 BF16 or AMX; elsewhere torch emulates them.
        figures["projection_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        figures["projection_cpu_native_bf16"] = float(torch.cpu._is_avx512_bf16_supported()
                                                      or torch.cpu._is_amx_tile_supported())
        torch.set_num_threads(cfg.run.learner_threads)
        for part, value in update_difference(cfg, sizes, torch.bfloat16).items():
            figures[f"projection_{preset}_bf16_update_difference_{part}"] = value
    return figures


#: Larger minibatches than the paper's 32 (a departure from its settings), measured beside it.
PAPER_MINIBATCHES = (256, 1024)


def run_benchmark(seconds: float = 2.0, presets: tuple[str, ...] = PRESETS,
                  paper_minibatches: tuple[int, ...] = PAPER_MINIBATCHES) -> dict[str, Any]:
    """Flat dict. Per preset: ``*_learner_seconds_per_step`` (the update measured here on one thread, on a
    synthetic batch), ``*_sampling_seconds_per_step_1_actor``, the broadcast's size and encoding time, and
    ``projection_{preset}_{N}_nodes_{sync,overlapped}_hours`` for N in NODES and PAPER_STEPS steps
    (:func:`projected_seconds`: a perfect split of the sampling, one central learner). The paper preset
    samples synchronously (overlapped is a departure), the default one overlapped; the paper preset's
    learner is measured again with each of ``paper_minibatches`` and under bf16 autocast (with the bf16
    update's distance from the fp32 one)."""
    figures: dict[str, Any] = {"projection_steps": PAPER_STEPS}
    for preset in presets:
        paper = preset == "paper"
        figures.update(measure(preset, seconds, paper_minibatches if paper else (), bf16=paper))
    return figures
