"""A shared judge for a grid's runs: one discriminator per motion, trained once on the reference clip
against rollouts pooled from every run's final policy, then scoring each run's own (held-out) rollouts."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from learner.amp import gradient_penalty, lsgan_loss
from learner.app.diagnose import rollout_amp_obs
from learner.app.evaluate import load_run
from nets.networks import Discriminator, style_reward
from nets.normalizer import RunningNormalizer

#: Rollout seeds: the judge learns from one set of each run's rollouts and scores another.
TRAIN_SEED, SCORE_SEED = 1000, 2000


def train_judge(demo: np.ndarray, agent: np.ndarray, *, updates: int, minibatch: int, lr: float, gp_weight: float,
                hidden: Sequence[int], seed: int = 0) -> tuple[Discriminator, RunningNormalizer]:
    """A discriminator (LSGAN targets +1 demo / -1 agent, gradient penalty on demos, Adam) and the
    normaliser of its inputs, fitted on the pooled samples."""
    norm = RunningNormalizer(demo.shape[1])
    norm.update(np.concatenate([demo, agent]))
    x_demo = torch.as_tensor(norm.normalize(demo))
    x_agent = torch.as_tensor(norm.normalize(agent))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        judge = Discriminator(demo.shape[1], tuple(hidden))
        optimiser = torch.optim.Adam(judge.parameters(), lr=lr)
        generator = torch.Generator().manual_seed(seed)
        for _ in range(int(updates)):
            d = x_demo[torch.randint(len(x_demo), (minibatch,), generator=generator)].requires_grad_(True)
            a = x_agent[torch.randint(len(x_agent), (minibatch,), generator=generator)]
            demo_logits = judge(d)
            loss = lsgan_loss(demo_logits, judge(a)) + gradient_penalty(demo_logits, d, gp_weight)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    judge.eval()
    return judge, norm


@torch.no_grad()
def judge_scores(judge: Discriminator, norm: RunningNormalizer, samples: np.ndarray) -> dict[str, float]:
    """Mean LSGAN style reward ``max(0, 1 - 0.25 (d - 1)^2)``, mean logit and share judged agent (logit < 0)."""
    logits = judge(torch.as_tensor(norm.normalize(samples)))
    return {"reward": float(style_reward(logits, "lsgan").mean()), "logit": float(logits.mean()),
            "agent_acc": float((logits < 0).float().mean())}


def judge_motion(policy_dirs: Mapping[str, Path], settings: Mapping[str, Any], seed: int = 0) -> dict[str, Any]:
    """Judge the runs of one motion: ``policy_dirs`` maps run name -> its exported policy folder.

    Returns ``{"runs": {name: scores}, "demo": scores of held-out demos, "samples": ...}``."""
    runs = {name: load_run(Path(d)) for name, d in sorted(policy_dirs.items())}
    envs, steps = int(settings["envs"]), int(settings["steps"])
    warmup = min(10, steps - 1)

    def rollouts(run, rollout_seed: int) -> np.ndarray:
        return rollout_amp_obs(run, num_envs=envs, steps=steps, seed=rollout_seed, deterministic=True, warmup=warmup)

    pooled = np.concatenate([rollouts(run, TRAIN_SEED) for run in runs.values()])
    library = next(iter(runs.values())).env.library
    rng = np.random.default_rng(seed)
    demo = library.sample_amp_demos(rng, len(pooled))
    held_out_demo = library.sample_amp_demos(rng, envs * (steps - warmup))
    judge, norm = train_judge(demo, pooled, updates=settings["updates"], minibatch=int(settings["minibatch"]),
                              lr=float(settings["lr"]), gp_weight=float(settings["gp_weight"]),
                              hidden=settings["hidden"], seed=seed)
    scored = {name: judge_scores(judge, norm, rollouts(run, SCORE_SEED)) for name, run in runs.items()}
    demo_scores = judge_scores(judge, norm, held_out_demo)
    return {"runs": scored, "demo": {**demo_scores, "demo_acc": 1.0 - demo_scores["agent_acc"]},
            "samples": {"pooled_agent": int(len(pooled)), "per_run_scored": int(envs * (steps - warmup))}}
