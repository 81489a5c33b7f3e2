"""GAE, rollout storage, PPO loss terms and a tiny learning check."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from nets.networks import ActorCritic
from learner.ppo import (PPO, PPOConfig, action_bound_loss, clipped_surrogate_loss, normalize_advantages, policy_diagnostics,
                         value_loss)
from learner.storage import RolloutStorage, compute_gae, minibatch_indices

torch.set_num_threads(2)

GAMMA, LAM = 0.5, 0.5   # gamma * lam = 0.25: every number below is an exact binary fraction

# T = 4 steps (rows) x N = 2 envs (columns).
# env 0: time-limit truncation at t = 1; V(final pre-reset obs) = 8, bootstrap after t = 3 is 8.
# env 1: termination at t = 2 (the next value, V3 = 4, belongs to a new episode and must be ignored).
REWARDS = [[1, 0], [1, 2], [2, 4], [1, 1]]
VALUES = [[1, 2], [2, 4], [3, 2], [4, 4]]
TERMINATED = [[0, 0], [0, 0], [0, 1], [0, 0]]
TRUNCATED = [[0, 0], [1, 0], [0, 0], [0, 0]]
FINAL_VALUES = [[0, 0], [8, 0], [0, 0], [0, 0]]   # read only where truncated
LAST_VALUES = [8, 4]
# next_values: env 0 = [V1=2, final=8, V3=4, last=8];  env 1 = [V1=4, V2=2, (V3=4, unused), last=4]
NEXT_VALUES = [[2, 4], [8, 2], [4, 4], [8, 4]]
# Hand computation, delta_t = r_t + gamma (1 - term_t) next_t - V_t, A_t = delta_t + 0.25 (1 - done_t) A_{t+1}
# env 0: deltas 1+1-1=1, 1+4-2=3, 2+2-3=1, 1+4-4=1
#        A3 = 1, A2 = 1 + 0.25*1 = 1.25, A1 = 3 (cut: truncated), A0 = 1 + 0.25*3 = 1.75
# env 1: deltas 0+2-2=0, 2+1-4=-1, 4+0-2=2 (terminal: no bootstrap), 1+2-4=-1
#        A3 = -1, A2 = 2 (cut), A1 = -1 + 0.25*2 = -0.5, A0 = 0 + 0.25*(-0.5) = -0.125
EXPECTED_ADV = [[1.75, -0.125], [3.0, -0.5], [1.25, 2.0], [1.0, -1.0]]
EXPECTED_RET = [[2.75, 1.875], [5.0, 3.5], [4.25, 4.0], [5.0, 3.0]]   # A + V


def test_gae_hand_checked_numpy():
    f = lambda x: np.array(x, dtype=np.float64)  # noqa: E731
    b = lambda x: np.array(x, dtype=bool)  # noqa: E731
    adv, ret = compute_gae(f(REWARDS), f(VALUES), f(NEXT_VALUES), b(TERMINATED), b(TRUNCATED), GAMMA, LAM)
    np.testing.assert_array_equal(adv, EXPECTED_ADV)
    np.testing.assert_array_equal(ret, EXPECTED_RET)


def test_gae_through_storage_torch():
    s = RolloutStorage.from_arrays(
        obs=np.zeros((4, 2, 3)), actions=np.zeros((4, 2, 1)), log_probs=np.zeros((4, 2)),
        values=VALUES, rewards=REWARDS, terminated=np.array(TERMINATED, bool),
        truncated=np.array(TRUNCATED, bool), final_values=FINAL_VALUES, last_values=LAST_VALUES)
    torch.testing.assert_close(s.next_values()[:, 0], torch.tensor(NEXT_VALUES, dtype=torch.float32)[:, 0])
    s.compute_returns(GAMMA, LAM)
    torch.testing.assert_close(s.advantages, torch.tensor(EXPECTED_ADV), rtol=0, atol=0)
    torch.testing.assert_close(s.returns, torch.tensor(EXPECTED_RET), rtol=0, atol=0)
    flat = s.flatten()
    assert len(flat) == 8 and flat.obs.shape == (8, 3)
    torch.testing.assert_close(flat.advantages, torch.tensor(EXPECTED_ADV).reshape(8))


def test_gae_terminated_and_truncated_together_is_terminal():
    r = torch.tensor([[1.0]])
    adv, _ = compute_gae(r, torch.zeros(1, 1), torch.full((1, 1), 100.0), torch.ones(1, 1, dtype=torch.bool),
                         torch.ones(1, 1, dtype=torch.bool), 0.9, 0.9)
    assert adv.item() == 1.0


def test_storage_insert_and_shape_errors():
    s = RolloutStorage(2, 3, 4, 2)
    s.insert(0, np.ones((3, 4)), np.ones((3, 2)), np.zeros(3), np.zeros(3), np.ones(3),
             np.zeros(3, bool), np.array([0, 1, 0], bool), final_values=np.array([0, 5.0, 0]))
    assert s.final_values[0, 1].item() == 5.0 and s.truncated[0].tolist() == [False, True, False]
    with pytest.raises(ValueError, match="obs"):
        s.insert(1, np.ones((3, 5)), np.ones((3, 2)), np.zeros(3), np.zeros(3), np.ones(3),
                 np.zeros(3, bool), np.zeros(3, bool))
    with pytest.raises(RuntimeError, match="compute_returns"):
        s.flatten()


def test_minibatch_indices_cover_once_and_are_seeded():
    a = list(minibatch_indices(10, 4, torch.Generator().manual_seed(0)))
    b = list(minibatch_indices(10, 4, torch.Generator().manual_seed(0)))
    assert [len(i) for i in a] == [4, 4, 2]
    assert sorted(torch.cat(a).tolist()) == list(range(10))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert [len(i) for i in minibatch_indices(10, 4, drop_last=True)] == [4, 4]


# ----------------------------------------------------------------------------- loss terms

def test_clipped_surrogate_exact_values_and_gradients():
    eps = 0.2
    ratio = torch.tensor([1.5, 0.5, 1.5, 0.5, 1.1], dtype=torch.float64)
    adv = torch.tensor([1.0, -1.0, -1.0, 1.0, 2.0], dtype=torch.float64)
    old = torch.tensor([0.3, -1.0, 0.0, 2.0, -0.7], dtype=torch.float64)
    new = (old + torch.log(ratio)).requires_grad_(True)
    loss = clipped_surrogate_loss(new, old, adv, eps)
    # per-sample objective min(r A, clip(r) A):
    #   r=1.5, A=+1 -> min(1.5, 1.2) = 1.2   (clipped, no gradient)
    #   r=0.5, A=-1 -> min(-0.5, -0.8) = -0.8 (clipped, no gradient)
    #   r=1.5, A=-1 -> min(-1.5, -1.2) = -1.5 (unclipped: pessimistic side)
    #   r=0.5, A=+1 -> min(0.5, 0.8) = 0.5    (unclipped)
    #   r=1.1, A=+2 -> 2.2                    (inside the trust region)
    # loss = -(1.2 - 0.8 - 1.5 + 0.5 + 2.2) / 5 = -0.32
    assert loss.item() == pytest.approx(-0.32, abs=1e-12)
    loss.backward()
    # d loss / d logp_i = -r_i A_i / 5 where unclipped, 0 where clipped
    torch.testing.assert_close(new.grad, torch.tensor([0.0, 0.0, 0.3, -0.1, -0.44], dtype=torch.float64))
    kl, clip_frac = policy_diagnostics(new.detach(), old, eps)
    assert clip_frac == pytest.approx(0.8)
    expected_kl = float(((ratio - 1) - torch.log(ratio)).mean())
    assert kl == pytest.approx(expected_kl) and kl > 0


def test_value_loss_plain_and_clipped():
    v = torch.tensor([1.0, 3.0, 0.0])
    ret = torch.tensor([2.0, 2.0, 0.0])
    old = torch.tensor([0.0, 3.0, 1.0])
    # plain: 0.5 * mean(1, 1, 0) = 1/3
    assert value_loss(v, ret).item() == pytest.approx(1.0 / 3.0)
    # clip 0.5: clipped values 0.5, 3.0, 0.5 -> errors (1.5^2=2.25, 1, 0.25); max with (1, 1, 0) -> 2.25, 1, 0.25
    assert value_loss(v, ret, old, 0.5).item() == pytest.approx(0.5 * (2.25 + 1.0 + 0.25) / 3)
    with pytest.raises(ValueError):
        value_loss(v, ret, None, 0.5)


def test_action_bound_loss():
    mu = torch.tensor([[0.5, -1.0], [1.5, -3.0]])
    # only 1.5 (excess 0.5) and -3 (excess 2) are out of [-1, 1]: sums (0, 0.25 + 4) -> mean 2.125
    assert action_bound_loss(mu, 1.0).item() == pytest.approx(2.125)


def test_ppo_config_validation():
    with pytest.raises(ValueError, match="clip_eps"):
        PPOConfig(clip_eps=0.0)
    with pytest.raises(ValueError, match="adv_norm"):
        PPOConfig(adv_norm="per_env")
    with pytest.raises(ValueError, match="epochs"):
        PPOConfig(epochs=0)
    assert PPOConfig().gamma == 0.95 and PPOConfig().actor_lr == 2e-4 and PPOConfig().critic_lr == 1e-3


# ----------------------------------------------------------------------------- learning check

def _bandit_batch(ac, a_star, n, gen):
    obs = torch.ones(1, n, 2)
    action, log_prob, value = ac.act(obs, generator=gen)
    reward = -((action - a_star) ** 2).sum(-1)
    done = torch.ones(1, n, dtype=torch.bool)   # one-step episodes
    s = RolloutStorage.from_arrays(obs=obs, actions=action, log_probs=log_prob, values=value, rewards=reward,
                                   terminated=done, truncated=~done, final_values=torch.zeros(1, n),
                                   last_values=torch.zeros(n))
    s.compute_returns(0.95, 0.95)
    return s


@pytest.mark.parametrize("adv_norm", ["batch", "minibatch"])
def test_ppo_bandit_moves_mean_towards_target(adv_norm):
    torch.manual_seed(0)
    ac = ActorCritic(2, 2, hidden=(32, 32), init_log_std=-0.5)
    ppo = PPO(ac, PPOConfig(epochs=4, minibatch_size=128, actor_lr=3e-3, critic_lr=1e-2, adv_norm=adv_norm,
                            bound_loss_coef=10.0, clip_value=True))
    a_star = torch.tensor([0.6, -0.4])
    gen = torch.Generator().manual_seed(1)
    mean = lambda: ac.actor(torch.ones(1, 2)).detach()[0]  # noqa: E731
    d0 = float((mean() - a_star).norm())
    for _ in range(25):
        stats = ppo.update(_bandit_batch(ac, a_star, 512, gen), gen)
    d1 = float((mean() - a_star).norm())
    assert d0 > 0.6 and d1 < 0.1 * d0, (d0, d1)
    for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"):
        assert math.isfinite(stats[k]), k
    assert stats["num_minibatches"] == 4 * 4 and stats["epochs_run"] == 4


def test_ppo_state_dict_round_trip_restores_optimisers():
    torch.manual_seed(0)
    make = lambda: PPO(ActorCritic(2, 2, hidden=(8,)), PPOConfig(epochs=1, minibatch_size=32))  # noqa: E731
    a = make()
    gen = torch.Generator().manual_seed(0)
    a.update(_bandit_batch(a.ac, torch.zeros(2), 64, gen), gen)
    b = make()
    b.load_state_dict(a.state_dict())
    assert b.num_updates == 1
    assert b.actor_optimizer.state_dict()["state"][0]["step"] == a.actor_optimizer.state_dict()["state"][0]["step"]
    batch = _bandit_batch(a.ac, torch.zeros(2), 64, torch.Generator().manual_seed(5))
    a.update(batch, torch.Generator().manual_seed(9))
    b.update(batch, torch.Generator().manual_seed(9))
    for pa, pb in zip(a.ac.parameters(), b.ac.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_ppo_target_kl_stops_early():
    torch.manual_seed(0)
    ac = ActorCritic(2, 2, hidden=(8,))
    ppo = PPO(ac, PPOConfig(epochs=10, minibatch_size=64, actor_lr=0.5, target_kl=1e-6))
    gen = torch.Generator().manual_seed(0)
    stats = ppo.update(_bandit_batch(ac, torch.tensor([1.0, 1.0]), 64, gen), gen)
    assert stats["epochs_run"] < 10


def test_proximal_takes_the_ratio_against_the_current_policy_and_weights_by_the_behaviour_ratio():
    torch.manual_seed(0)
    ac = ActorCritic(2, 2, hidden=(8,), init_log_std=-1.0)
    ppo = PPO(ac, PPOConfig(epochs=1, minibatch_size=64, max_behaviour_weight=1.5))
    gen = torch.Generator().manual_seed(0)
    batch = _bandit_batch(ac, torch.zeros(2), 64, gen).flatten()
    same, weights, stats = ppo.proximal(batch)  # sampled by this very policy: nothing to correct
    torch.testing.assert_close(same.log_probs, batch.log_probs)
    torch.testing.assert_close(weights, torch.ones(64))
    assert stats["behaviour_kl"] == pytest.approx(0.0, abs=1e-6)
    # Sampled by another (behaviour) policy: log-probs become the current policy's, the weights its ratio.
    behaviour = batch.log_probs - torch.linspace(-1.0, 1.0, 64)
    lagged = dataclasses.replace(batch, log_probs=behaviour)
    prox, weights, stats = ppo.proximal(lagged)
    torch.testing.assert_close(prox.log_probs, ac.evaluate(batch.obs, batch.actions)[0])
    torch.testing.assert_close(weights, torch.exp(torch.linspace(-1.0, 1.0, 64)).clamp(max=1.5))
    assert stats["behaviour_kl"] > 0.1 and stats["behaviour_weight_truncated"] == pytest.approx(
        float((torch.linspace(-1.0, 1.0, 64) > math.log(1.5)).float().mean()))


def test_advantage_weights_scale_the_surrogate_per_sample():
    torch.manual_seed(0)
    ac = ActorCritic(2, 2, hidden=(8,))
    ppo = PPO(ac, PPOConfig(epochs=1, minibatch_size=64))  # one minibatch: its loss is taken before any step
    gen = torch.Generator().manual_seed(0)
    storage = _bandit_batch(ac, torch.tensor([1.0, -1.0]), 64, gen)
    weights = torch.linspace(0.2, 2.0, 64)
    expected = -(weights * normalize_advantages(storage.flatten().advantages)).mean()  # every ratio is 1
    stats = ppo.update(storage, gen, weights)
    assert abs(float(expected)) > 1e-3
    assert stats["policy_loss"] == pytest.approx(float(expected), rel=1e-5)


def test_adaptive_actor_lr_follows_the_kl_and_stays_in_its_range():
    torch.manual_seed(0)
    ac = ActorCritic(2, 2, hidden=(8,))
    ppo = PPO(ac, PPOConfig(epochs=1, minibatch_size=16, actor_lr=1e-3, desired_kl=1e-9,
                            actor_lr_range=(5e-4, 1e-3)))
    gen = torch.Generator().manual_seed(0)
    lrs = [ppo.update(_bandit_batch(ac, torch.tensor([1.0, 1.0]), 64, gen), gen)["actor_lr"] for _ in range(6)]
    assert lrs == pytest.approx([1e-3 / 1.2, 1e-3 / 1.2 ** 2, 1e-3 / 1.2 ** 3, 5e-4, 5e-4, 5e-4])  # KL too high
    ppo.config.desired_kl = 1e3  # now far too low: the lr rises back to its ceiling
    lrs = [ppo.update(_bandit_batch(ac, torch.tensor([1.0, 1.0]), 64, gen), gen)["actor_lr"] for _ in range(6)]
    assert lrs[0] == pytest.approx(6e-4) and lrs[-1] == 1e-3
    assert ppo.critic_optimizer.param_groups[0]["lr"] == PPOConfig().critic_lr
    with pytest.raises(ValueError, match="expected within actor_lr_range"):
        PPOConfig(actor_lr=1e-2, desired_kl=0.01, actor_lr_range=(1e-5, 1e-3))
