"""What tells a run's motion from its reference clip: the discriminator's view of fresh rollouts and the
separability of agent from demo samples, per AMP feature and per feature group (``phased-amp diagnose``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from actors.vec_env import VecHumanoidEnv
from learner.app.evaluate import RunArtifacts, load_run
from learner.app.files import write_json_atomic
from nets.networks import style_reward


def rollout_amp_obs(run: RunArtifacts, num_envs: int, steps: int, seed: int, deterministic: bool,
                    warmup: int = 10) -> np.ndarray:
    """AMP observations (num_envs * (steps - warmup), D) of ``run``'s policy in the training env (its
    own start-state draw; the first ``warmup`` steps after the first reset left out)."""
    env = VecHumanoidEnv(run.config.env, num_envs=num_envs, seed=seed)
    obs, _ = env.reset(seed=seed)
    generator = torch.Generator().manual_seed(seed)
    out = []
    for t in range(steps):
        x = torch.as_tensor(run.obs_norm.normalize(obs), dtype=torch.float32)
        with torch.no_grad():
            action, _, _ = run.actor_critic.act(x, deterministic=deterministic, generator=generator)
        obs, _, _, _, info = env.step(action.numpy())
        if t >= warmup:
            out.append(info["amp_obs"])
    return np.concatenate(out)


def auc_separation(agent: np.ndarray, demo: np.ndarray) -> np.ndarray:
    """Per column, ``|2 AUC - 1|`` of telling agent from demo by that column alone (0: the same
    distribution, 1: no overlap); 0 for columns constant up to rounding (e.g. the heading-frame y of the
    root x axis), whose tie order would otherwise count."""
    both = np.concatenate([agent, demo])
    ranks = both.argsort(axis=0, kind="stable").argsort(axis=0, kind="stable").astype(np.float64)
    n, m = len(agent), len(demo)
    auc = (ranks[:n].sum(axis=0) - n * (n - 1) / 2) / (n * m)
    constant = both.std(axis=0) <= 1e-9 * np.maximum(1.0, np.abs(both).max(axis=0))
    return np.where(constant, 0.0, np.abs(2 * auc - 1))


def probe_accuracy(agent: np.ndarray, demo: np.ndarray, seed: int = 0, hidden: int = 64,
                   steps: int = 400) -> float:
    """Held-out accuracy on agent samples of a fresh MLP classifier (one hidden layer, BCE, Adam 1e-3)
    trained on 80 % of the pooled, standardised samples; ~0.5 where the two are indistinguishable."""
    x = np.concatenate([agent, demo]).astype(np.float32)
    x = (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-6)
    y = np.concatenate([np.zeros(len(agent)), np.ones(len(demo))]).astype(np.float32)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(x))
    x, y = torch.as_tensor(x[order]), torch.as_tensor(y[order])
    cut = int(0.8 * len(x))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        for _ in range(steps):
            idx = torch.randint(0, cut, (min(1024, cut),))
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[idx]).squeeze(-1), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        predicted_demo = net(x[cut:]).squeeze(-1) > 0
    agent_rows = y[cut:] == 0
    return float((~predicted_demo[agent_rows]).float().mean())


def _discriminator_view(run: RunArtifacts, agent: np.ndarray, demo: np.ndarray) -> dict[str, float]:
    form = run.config.amp.form
    with torch.no_grad():
        la = run.discriminator(torch.as_tensor(run.amp_norm.normalize(agent), dtype=torch.float32)).squeeze(-1)
        ld = run.discriminator(torch.as_tensor(run.amp_norm.normalize(demo), dtype=torch.float32)).squeeze(-1)
    return {"agent_accuracy": float((la < 0).float().mean()), "demo_accuracy": float((ld > 0).float().mean()),
            "agent_logit_mean": float(la.mean()), "demo_logit_mean": float(ld.mean()),
            "agent_style_reward": float(style_reward(la, form).mean()),
            "demo_style_reward": float(style_reward(ld, form).mean())}


def diagnose_run(run_dir: Path, num_envs: int = 32, steps: int = 200, seed: int = 0, top: int = 15,
                 out: Path | None = None) -> dict[str, Any]:
    """Roll the run's latest policy out (sampled and deterministic actions), score both with the run's
    discriminator, and measure how separable the sampled rollouts are from demos drawn from its clips:
    per feature group (fresh probe classifiers on that group alone, both frames) and the ``top`` single
    columns. Written to ``out`` (JSON) when given."""
    if num_envs < 1 or steps < 20 or top < 1:
        raise ValueError(f"need num_envs >= 1, steps >= 20, top >= 1 (got {num_envs}, {steps}, {top})")
    run = load_run(Path(run_dir))
    amp = run.env.library.amp
    names = np.array(amp.column_names)
    sampled = rollout_amp_obs(run, num_envs, steps, seed, deterministic=False)
    deterministic = rollout_amp_obs(run, num_envs, steps, seed, deterministic=True)
    demo = run.env.library.sample_amp_demos(np.random.default_rng(seed), len(sampled))
    groups = list(amp.layout)
    group_of = np.array([n.split(".")[1] for n in names])
    separation = auc_separation(sampled, demo)
    order = np.argsort(-separation, kind="stable")[:top]
    result = {
        "run": str(run_dir), "checkpoint": str(run.checkpoint), "env_steps": run.env_steps,
        "samples_per_side": len(sampled), "seed": seed,
        "discriminator": {"sampled_actions": _discriminator_view(run, sampled, demo),
                          "deterministic_actions": _discriminator_view(run, deterministic, demo)},
        "probe_agent_accuracy": {
            "all": probe_accuracy(sampled, demo, seed),
            **{g: probe_accuracy(sampled[:, group_of == g], demo[:, group_of == g], seed)
               for g in groups if (group_of == g).any()},
        },
        "most_separating_columns": [
            {"column": str(names[c]), "separation": float(separation[c]),
             "agent_mean": float(sampled[:, c].mean()), "agent_std": float(sampled[:, c].std()),
             "demo_mean": float(demo[:, c].mean()), "demo_std": float(demo[:, c].std())}
            for c in order],
    }
    if out is not None:
        write_json_atomic(Path(out), result)
    return result


def format_report(result: dict[str, Any]) -> str:
    """The human-readable summary ``phased-amp diagnose`` prints."""
    lines = [f"{result['checkpoint']} ({result['env_steps']:,} env steps), "
             f"{result['samples_per_side']:,} agent and demo samples"]
    for label, view in result["discriminator"].items():
        lines.append(f"discriminator on {label.replace('_', ' ')}: agent accuracy {view['agent_accuracy']:.3f}, "
                     f"demo accuracy {view['demo_accuracy']:.3f}, logits {view['agent_logit_mean']:+.2f} / "
                     f"{view['demo_logit_mean']:+.2f}, style reward {view['agent_style_reward']:.3f} / "
                     f"{view['demo_style_reward']:.3f} (agent / demo)")
    lines.append("fresh probe classifier, agent accuracy on held-out samples (0.5: indistinguishable):")
    lines += [f"  {g:<22} {acc:.3f}" for g, acc in result["probe_agent_accuracy"].items()]
    lines.append("most separating single columns (|2 AUC - 1|; agent mean +- std vs demo mean +- std):")
    lines += [f"  {c['separation']:.3f}  {c['column']:<40} {c['agent_mean']:+.4f} +- {c['agent_std']:.4f}  vs  "
              f"{c['demo_mean']:+.4f} +- {c['demo_std']:.4f}" for c in result["most_separating_columns"]]
    return "\n".join(lines)
