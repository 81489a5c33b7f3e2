"""A learning check that can fail: a short training run on walk must make healthy updates and progress.

Healthy: PPO steps stay small (approx KL near the recipe's target, clip fraction well under a half) and the
discriminator does not win from the start (its accuracy on agent samples is below 0.99 at some point after
the warm-up). Progress: the training episodes get longer, and the trained policy beats the untrained one
under the same judge (the trained run's discriminator and normalisers, the same evaluation episodes).
Thresholds are about half of what the default recipe reaches in this many steps on this machine
(`pytest -s tests/test_learning.py` prints the figures), so run-to-run spread does not make the test flaky
while a learner that learns nothing, or takes huge steps, fails it.
"""
import statistics

import pytest

from learner.app.config import preset_config
from learner.app.evaluate import evaluate_policy, load_run, untrained_policy
from learner.app.monitoring import read_metrics
from learner.app.trainer import Trainer

ITERATIONS = 150
WARMUP = 10
WINDOW = 30
MIN_EXTRA_TRAINING_EPISODE_STEPS = 5.0
MIN_EXTRA_EPISODE_STEPS = 5.0
MIN_EXTRA_STYLE_REWARD = 0.03


@pytest.mark.slow
def test_training_on_walk_makes_healthy_updates_and_progress(ray_local, tmp_path):
    run_dir = tmp_path / "walk"
    cfg = preset_config("default", iterations=ITERATIONS, update_interval=10, seed=0, out=str(run_dir),
                        checkpoint_every=ITERATIONS)
    trainer = Trainer(cfg, run_dir, quiet=True)
    try:
        trainer.train()
    finally:
        trainer.close()
    records = read_metrics(run_dir / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(ITERATIONS))
    after = records[WARMUP:]
    kl = statistics.median(r["approx_kl"] for r in after)
    clip = statistics.median(r["clip_fraction"] for r in after)
    agent_acc = min(r["disc_agent_acc"] for r in after)
    lengths = [r["episode_length_mean"] for r in records if r["episode_length_mean"] is not None]
    first, last = statistics.mean(lengths[:WINDOW]), statistics.mean(lengths[-WINDOW:])
    print(f"median approx KL {kl:.4f}, median clip fraction {clip:.3f}, lowest agent accuracy {agent_acc:.3f}, "
          f"training episode length {first:.1f} -> {last:.1f}")
    assert kl <= 0.05, kl
    assert clip <= 0.3, clip
    assert agent_acc < 0.99, agent_acc
    assert last >= first + MIN_EXTRA_TRAINING_EPISODE_STEPS, (first, last)

    run = load_run(run_dir)
    judge = dict(obs_norm=run.obs_norm, discriminator=run.discriminator, amp_norm=run.amp_norm,
                 style_form=run.config.amp.form, episodes=12, seed=123)
    trained = evaluate_policy(run.actor_critic, run.env, **judge)
    untrained = evaluate_policy(untrained_policy(run.env, run.config.network, seed=0), run.env, **judge)
    print(f"trained {trained}\nuntrained {untrained}")
    assert trained["episode_length_mean"] >= untrained["episode_length_mean"] + MIN_EXTRA_EPISODE_STEPS, \
        (trained["episode_length_mean"], untrained["episode_length_mean"])
    assert trained["disc_reward"] >= untrained["disc_reward"] + MIN_EXTRA_STYLE_REWARD, \
        (trained["disc_reward"], untrained["disc_reward"])
