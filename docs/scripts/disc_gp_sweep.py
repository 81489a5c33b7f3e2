"""Recipe experiment: does a stronger gradient penalty, or noise-free agent samples, let a trained run's
discriminator mistake its policy for the clip? Continues the run's discriminator on fixed rollouts of its
policy (sampled actions, or the deterministic mean with --deterministic) at several GP weights.

python docs/scripts/disc_gp_sweep.py RUN_DIR [--gp 10,40,100,300] [--updates 150] [--deterministic]
    [--envs 64] [--steps 300]
"""
from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import torch

from learner.amp import AMPConfig, AMPDiscriminatorTrainer
from learner.app.diagnose import rollout_amp_obs
from learner.app.evaluate import load_run
from nets.networks import style_reward


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--gp", default="10,40,100,300", help="comma-separated GP weights")
    parser.add_argument("--updates", type=int, default=150, help="discriminator updates per weight")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--envs", type=int, default=64, help="rollout environments")
    parser.add_argument("--steps", type=int, default=300, help="control steps per environment")
    parser.add_argument("--deterministic", action="store_true",
                        help="agent samples from the policy's mean action, without its exploration noise")
    args = parser.parse_args()
    torch.set_num_threads(1)
    run = load_run(args.run)
    amp = run.config.amp
    agent = rollout_amp_obs(run, args.envs, args.steps, args.seed, deterministic=args.deterministic)
    agent = run.amp_norm.normalize(agent).astype(np.float32)
    demos = run.env.library.sample_amp_demos(np.random.default_rng(args.seed + 1), 100_000)
    demos = run.amp_norm.normalize(demos).astype(np.float32)
    train, held_out = agent[: len(agent) // 2], torch.as_tensor(agent[len(agent) // 2:])
    for gp in (float(x) for x in args.gp.split(",")):
        disc = copy.deepcopy(run.discriminator)
        trainer = AMPDiscriminatorTrainer(disc, AMPConfig(
            form=amp.form, disc_lr=amp.disc_lr, gp_weight=gp, logit_reg_weight=amp.logit_reg_weight,
            weight_decay=amp.weight_decay, disc_minibatch_size=amp.disc_minibatch_size, disc_epochs=1,
            replay_fraction=0.0))
        generator = torch.Generator().manual_seed(args.seed)
        for _ in range(args.updates):
            trainer.update(train, demos, generator)
        disc.eval()
        with torch.no_grad():
            la = disc(held_out).squeeze(-1)
            ld = disc(torch.as_tensor(demos[:20_000])).squeeze(-1)
        print(f"GP {gp:6.1f}: agent accuracy {(la < 0).float().mean():.3f}, demo accuracy "
              f"{(ld > 0).float().mean():.3f}, logits {la.mean():+.2f} / {ld.mean():+.2f}, style reward "
              f"{style_reward(la, amp.form).mean():.3f} / {style_reward(ld, amp.form).mean():.3f} (agent / demo)",
              flush=True)


if __name__ == "__main__":
    main()
