"""`network.final_log_std`: a fixed action std that decays over the run, sampled and learnt with the same value."""
import math

import numpy as np
import pytest
import ray

from learner.app.config import ConfigError, NetworkConfig, preset_config
from learner.app.monitoring import read_metrics
from learner.app.trainer import Trainer


def test_schedule_is_linear_in_progress_and_off_by_default():
    assert NetworkConfig().log_std_at(0.5) is None
    net = NetworkConfig(init_log_std=-3.0, final_log_std=-4.0)
    assert net.log_std_at(0.0) == -3.0 and net.log_std_at(1.0) == -4.0
    assert net.log_std_at(0.25) == pytest.approx(-3.25)
    assert net.log_std_at(2.0) == -4.0 and net.log_std_at(-1.0) == -3.0


@pytest.mark.parametrize("kw, words", [
    (dict(final_log_std=float("nan")), "final_log_std"),
    (dict(final_log_std="low"), "final_log_std"),
    (dict(final_log_std=-4.0, learn_std=True), "learn_std"),
])
def test_bad_schedules_are_refused(kw, words):
    with pytest.raises(ConfigError, match=words):
        NetworkConfig(**kw)


def test_actors_sample_and_the_learner_learns_with_the_scheduled_std(ray_local, tmp_path):
    # Synchronous: with overlap the update of step s already has step s + 1's std (the broadcast of batch
    # s + 1 is made before it), and the lagged batch's own std enters through the behaviour weights.
    cfg = preset_config("default", iterations=4, actors=1, envs_per_actor=4, horizon=16, checkpoint_every=100,
                        out=str(tmp_path / "run"), overlap=False)
    cfg = cfg.with_settings(["network.init_log_std=-2.0", "network.final_log_std=-3.0",
                             "ppo.minibatch_size=64", "amp.disc_minibatch_size=64"])
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    sent = []
    submit = trainer._submit
    trainer._submit = lambda ref: sent.append(trainer.codec.decode(ray.get(ref))) or submit(ref)
    try:
        trainer.train()
    finally:
        trainer.close()
    expected = [-2.0 - s / 4 for s in range(4)]
    broadcast_log_std = [float(np.mean(msg["policy"]["actor.log_std"])) for msg in sent]
    assert broadcast_log_std == pytest.approx(expected)
    learnt_std = [r["action_std"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl")]
    assert learnt_std == pytest.approx([math.exp(v) for v in expected], rel=1e-5)
