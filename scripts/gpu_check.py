"""Device check for the learner (run from the checkout where a GPU is: `make gpu-check`): the default
preset's first learner update computed on the CPU and on ``--device`` from the same state and batches must
agree within tolerance; then a short training run learns on the device (actors stay on CPUs)."""
from __future__ import annotations

import argparse
import copy
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from actors.batch import motion_library  # noqa: E402
from actors.env import HumanoidEnv  # noqa: E402
from actors.rollout import RolloutWorker  # noqa: E402
from learner.amp_ppo import AMPPPO  # noqa: E402
from learner.app.config import preset_config, resolve_device  # noqa: E402
from nets.networks import ActorCritic, Discriminator  # noqa: E402
from protocol.messages import make_codec  # noqa: E402
from protocol.records import Weights  # noqa: E402

#: Loss figures of the first update may differ by float rounding only (TF32 is switched off).
STAT_RTOL = 1e-3
STATS = ("policy_loss", "value_loss", "disc_loss", "grad_penalty", "approx_kl", "explained_variance")


def first_update(device: str, seed: int = 0, envs: int = 16, horizon: int = 32) -> dict:
    """The first update's stats and parameters on the CPU and on ``device``, from identical starts."""
    config = preset_config("default", envs_per_actor=envs, horizon=horizon)
    net = config.network
    library = motion_library(config.env)
    env = HumanoidEnv(config.env, library=library)
    torch.manual_seed(seed)
    actor_critic = ActorCritic(env.observation_size, env.action_size, net.policy_hidden, net.activation,
                               net.init_log_std, learn_std=net.learn_std)
    discriminator = Discriminator(env.amp_obs_size, net.disc_hidden, net.activation)
    names = ("cpu", device if device != "cpu" else "cpu again")  # cpu against cpu: the check's own test
    algorithms = {name: AMPPPO(copy.deepcopy(actor_critic).to(where), copy.deepcopy(discriminator).to(where),
                               config.ppo, config.amp, library.sample_amp_demos, seed)
                  for name, where in zip(names, ("cpu", device))}
    codec = make_codec()
    weights = Weights(0.5, 0.5, 1, "initial", 0)
    worker = RolloutWorker("actor-0", config.env.to_dict(), num_envs=envs, horizon=horizon, seed=seed,
                           policy_hidden=net.policy_hidden, disc_hidden=net.disc_hidden,
                           activation=net.activation, init_log_std=net.init_log_std)
    first = next(iter(algorithms.values()))
    batch = codec.decode(worker.sample(first.broadcast(weights.version, codec)).trajectory, expect="trajectory")
    out = {}
    for where, algorithm in algorithms.items():
        stats = algorithm.update([batch], weights)
        params = {f"ac.{k}": v.detach().cpu() for k, v in algorithm.actor_critic.state_dict().items()}
        params.update({f"d.{k}": v.detach().cpu() for k, v in algorithm.discriminator.state_dict().items()})
        out[where] = {"stats": stats, "params": params,
                      "device": str(next(algorithm.actor_critic.parameters()).device)}
    return out


def compare(results: dict) -> list[str]:
    """The differences beyond tolerance between the two results (empty: they agree)."""
    (a_name, a), (b_name, b) = results.items()
    problems = [f"{k}: {a_name} {a['stats'][k]:.6g} vs {b_name} {b['stats'][k]:.6g}" for k in STATS
                if abs(a["stats"][k] - b["stats"][k]) > STAT_RTOL * max(abs(a["stats"][k]), 1e-3)]
    # Adam moves each parameter by at most about lr per step: bound the drift by the update's steps.
    lr = 1e-3
    for k, v in a["params"].items():
        drift = float((v - b["params"][k]).abs().max())
        if drift > 10 * lr:
            problems.append(f"parameter {k} differs by {drift:.3g} after the first update")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="the device to check against the CPU (default cuda)")
    parser.add_argument("--steps", type=int, default=3, help="training steps on the device afterwards (0: none)")
    args = parser.parse_args(argv)
    try:
        device = resolve_device(args.device)
    except ValueError as exc:
        print(f"gpu-check: {exc}", file=sys.stderr)
        return 2
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    results = first_update(device)
    problems = compare(results)
    for where, r in results.items():
        print(f"{where:>9} ({r['device']}): " + "  ".join(f"{k} {r['stats'][k]:.6g}" for k in STATS))
    if problems:
        print("gpu-check: the first update differs:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    print(f"first update on {device} equals the CPU's within tolerance")
    if args.steps:
        from learner.app.trainer import Trainer

        with tempfile.TemporaryDirectory() as tmp:
            config = preset_config("default", iterations=args.steps, envs_per_actor=16, horizon=32, out=tmp,
                                   device=device)
            trainer = Trainer(config, Path(tmp), quiet=True)
            try:
                summary = trainer.train()
            finally:
                trainer.close()
        print(f"trained {summary['steps']} steps on {device}: final disc loss {summary['final']['disc_loss']:.4f}, "
              f"policy loss {summary['final']['policy_loss']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
