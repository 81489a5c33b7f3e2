"""A learning check that can fail: a few minutes of training on walk must beat the untrained policy.

Both policies are scored by the same judge (the trained run's discriminator and normalisers) on the
same evaluation episodes (deterministic mean actions, fixed seed). Measured on this 2-core machine
(`pytest -s tests/test_learning.py`, ~60 s; default preset: 1 actor x 32 envs, overlap on): after 300
learner steps (307k env steps) the mean episode length went from 20.8 control steps (untrained) to
30.1 (32.5 in an earlier 2-actor run) and the style reward from 0.022 to 0.205. The test asks for
under half of each gain (+5 steps, +0.03), so run-to-run spread does not make it flaky while a learner
that learns nothing still fails it.
"""
import pytest

from learner.app.config import preset_config
from learner.app.evaluate import evaluate_policy, load_run, untrained_policy
from learner.app.trainer import Trainer

ITERATIONS = 300
MIN_EXTRA_EPISODE_STEPS = 5.0
MIN_EXTRA_STYLE_REWARD = 0.03


@pytest.mark.slow
def test_training_on_walk_beats_the_untrained_policy(ray_local, tmp_path):
    run_dir = tmp_path / "walk"
    cfg = preset_config("default", iterations=ITERATIONS, update_interval=10, overlap=True, seed=0,
                        out=str(run_dir), checkpoint_every=ITERATIONS)
    trainer = Trainer(cfg, run_dir, quiet=True)
    try:
        trainer.train()
    finally:
        trainer.close()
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
