"""The AMP + PPO algorithm step without Ray or files: the reward combination, versions and their
normalisers, the broadcast it makes, and a state round trip that continues bit for bit."""
import io

import numpy as np
import pytest
import torch

from learner.amp import AMPConfig
from learner.amp_ppo import AMPPPO
from learner.ppo import PPOConfig
from nets.networks import ActorCritic, Discriminator
from protocol.messages import make_codec, unpack_normalizer
from protocol.records import Weights

OBS, ACT, AMP, T, N = 5, 3, 4, 4, 6


def _algorithm(seed=0):
    torch.manual_seed(seed)
    return AMPPPO(ActorCritic(OBS, ACT, (16,)), Discriminator(AMP, (16,)),
                  PPOConfig(epochs=2, minibatch_size=8), AMPConfig(disc_minibatch_size=8, disc_epochs=1, replay_size=64),
                  lambda rng, n: rng.normal(0.5, 1.0, (n, AMP)).astype(np.float32), seed)


def _batch(version, seed):
    rng = np.random.default_rng(seed)
    f = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
    return {"policy_version": version, "obs": f(T, N, OBS), "actions": f(T, N, ACT),
            "log_probs": -np.abs(f(T, N)), "values": f(T, N), "task_rewards": np.abs(f(T, N)),
            "style_rewards": np.abs(f(T, N)), "amp_obs": f(T, N, AMP), "terminated": np.zeros((T, N), bool),
            "truncated": np.zeros((T, N), bool), "final_values": np.zeros((T, N), np.float32),
            "last_values": f(N)}


W = Weights(0.3, 0.7, 2, "adaptive", 0)


def test_update_trains_on_exactly_the_weighted_rewards_and_versions_its_normalisers():
    alg = _algorithm()
    first, second = _batch(0, 1), _batch(0, 2)
    stats = alg.update([first, second], W)
    assert alg.policy_version == 1 and stats["policy_lag"] == 0.0
    task = np.concatenate([first["task_rewards"], second["task_rewards"]], axis=1)
    style = np.concatenate([first["style_rewards"], second["style_rewards"]], axis=1)
    np.testing.assert_array_equal(alg.last_combination["trained_rewards"], 0.3 * task + 0.7 * style)
    assert stats["total_reward_mean"] == pytest.approx(float((0.3 * task + 0.7 * style).mean()))
    # The broadcast carries the new version, its normalisers and the style form.
    msg = make_codec().decode(alg.broadcast(weights_version=5), expect="broadcast")
    assert (msg["policy_version"], msg["weights_version"], msg["style_form"]) == (1, 5, "lsgan")
    np.testing.assert_array_equal(unpack_normalizer(msg["obs_norm"])["mean"], alg.obs_norm.mean)
    assert set(msg["disc"]) == set(alg.amp.snapshot())
    # A batch sampled under version 0 (overlap) is still normalised with version 0's statistics.
    lagged = alg.update([_batch(0, 3)], W)
    assert lagged["policy_lag"] == 1.0 and alg.policy_version == 2


def test_a_lagged_batch_is_trained_against_the_current_policy():
    # The batches' log-probs are not this policy's: taken as the old policy (a batch of the current
    # version), nearly every ratio is clipped; a lagged batch is compared with the proximal policy instead.
    alg = _algorithm()
    current = alg.update([_batch(0, 1)], W)
    assert current["clip_fraction"] > 0.5 and current["behaviour_kl"] == 0.0
    lagged = alg.update([_batch(0, 2)], W)
    assert lagged["policy_lag"] == 1.0
    assert lagged["clip_fraction"] < 0.5 * current["clip_fraction"] and lagged["behaviour_kl"] > 0.1


def test_state_round_trip_continues_bit_for_bit():
    a = _algorithm()
    a.update([_batch(0, 1)], W)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = _algorithm(seed=9)
    b.load_state_dict(torch.load(buffer, weights_only=True))
    assert b.policy_version == 1
    batch = _batch(1, 4)
    assert a.update([batch], W) == b.update([batch], W)
    for (name, pa), pb in zip(a.actor_critic.state_dict().items(), b.actor_critic.state_dict().values()):
        assert torch.equal(pa, pb), name
    for (name, pa), pb in zip(a.discriminator.state_dict().items(), b.discriminator.state_dict().values()):
        assert torch.equal(pa, pb), name
    assert a.broadcast(3) == b.broadcast(3)
