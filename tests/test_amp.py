"""AMP discriminator: loss terms on hand-checked inputs, replay buffer, and a real training run."""
import math

import numpy as np
import pytest
import torch
from torch import nn

from nets.networks import Discriminator, style_reward
from learner.amp import (AMPConfig, AMPDiscriminatorTrainer, bce_loss, discriminator_accuracy,
                         gradient_penalty, logit_regularization, lsgan_loss, weight_decay_loss)
from learner.replay import ReplayBuffer

torch.set_num_threads(2)


# ----------------------------------------------------------------------------- loss terms

def test_gradient_penalty_linear_discriminator_is_half_weight_times_norm_w_squared():
    torch.manual_seed(0)
    lin = nn.Linear(3, 1)
    with torch.no_grad():
        lin.weight.copy_(torch.tensor([[1.0, -2.0, 2.0]]))   # ||w||^2 = 9
    x = torch.randn(16, 3, requires_grad=True)
    gp = gradient_penalty(lin(x).squeeze(-1), x, weight=10.0)
    assert gp.item() == pytest.approx(10.0 / 2 * 9.0)
    # the penalty is differentiable w.r.t. the weights: d/dw (5 ||w||^2) = 10 w
    gp.backward()
    torch.testing.assert_close(lin.weight.grad, 10.0 * lin.weight.detach())


def test_gradient_penalty_is_per_sample_mean():
    # D(x) = 0.5 ||x||^2 -> grad = x -> penalty = w/2 * mean_i ||x_i||^2
    x = torch.tensor([[1.0, 0.0], [3.0, 4.0]], requires_grad=True)
    gp = gradient_penalty(0.5 * (x ** 2).sum(-1), x, weight=2.0)
    assert gp.item() == pytest.approx(1.0 * (1.0 + 25.0) / 2)


def test_lsgan_and_bce_losses_hand_values():
    demo = torch.tensor([1.0, 0.0])    # (d - 1)^2: 0, 1 -> mean 0.5
    agent = torch.tensor([-1.0, 1.0])  # (d + 1)^2: 0, 4 -> mean 2
    assert lsgan_loss(demo, agent).item() == pytest.approx(0.5 * (0.5 + 2.0))
    # bce: demo -log(sigmoid(d)) = softplus(-d), agent -log(1 - sigmoid(d)) = softplus(d)
    sp = lambda z: math.log1p(math.exp(z))  # noqa: E731
    expected = 0.5 * ((sp(-1.0) + sp(0.0)) / 2 + (sp(-1.0) + sp(1.0)) / 2)
    assert bce_loss(demo, agent).item() == pytest.approx(expected)


def test_regularisers_and_accuracy():
    disc = Discriminator(2, hidden=(3,))
    with torch.no_grad():
        disc.logits.weight.copy_(torch.tensor([[1.0, 2.0, -2.0]]))      # sum w^2 = 9
        disc.trunk.net[0].weight.fill_(0.5)                               # 6 * 0.25 = 1.5
    assert logit_regularization(disc, 0.05).item() == pytest.approx(0.45)
    assert weight_decay_loss(disc, 1e-4).item() == pytest.approx(1e-4 * (9.0 + 1.5))
    demo_acc, agent_acc = discriminator_accuracy(torch.tensor([0.5, -0.1, 2.0, 0.1]),
                                                 torch.tensor([-3.0, 0.2]))
    assert demo_acc == 0.75 and agent_acc == 0.5


def test_amp_config_validation():
    with pytest.raises(ValueError, match="form"):
        AMPConfig(form="wgan")
    with pytest.raises(ValueError, match="replay_fraction"):
        AMPConfig(replay_fraction=1.0)
    with pytest.raises(ValueError, match="gp_weight"):
        AMPConfig(gp_weight=-1.0)


# ----------------------------------------------------------------------------- replay

def test_replay_ring_buffer_wraps_and_keeps_latest():
    buf = ReplayBuffer(5, 2)
    rows = lambda a, b: np.stack([np.arange(a, b)] * 2, axis=1).astype(np.float32)  # noqa: E731
    buf.add(rows(0, 3))
    assert len(buf) == 3 and buf.head == 3
    buf.add(rows(3, 7))          # 3, 4 fill the end; 5, 6 overwrite slots 0, 1
    assert len(buf) == 5 and buf.head == 2
    np.testing.assert_array_equal(buf.data[:, 0], [5, 6, 2, 3, 4])
    buf.add(rows(10, 22))        # larger than capacity: only the last 5 rows (17..21) survive
    assert sorted(buf.data[:, 0].tolist()) == [17, 18, 19, 20, 21]
    with pytest.raises(ValueError):
        buf.add(np.zeros((2, 3)))


def test_replay_sample_deterministic_and_only_filled_rows():
    buf = ReplayBuffer(100, 3)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1, np.random.default_rng(0))
    buf.add(np.full((4, 3), 7.0))
    for rng_a, rng_b in ((np.random.default_rng(1), np.random.default_rng(1)),
                         (torch.Generator().manual_seed(1), torch.Generator().manual_seed(1))):
        a, b = buf.sample(50, rng_a), buf.sample(50, rng_b)
        assert a.dtype == np.float32 and a.shape == (50, 3)
        np.testing.assert_array_equal(a, b)
        assert np.all(a == 7.0)   # never the unfilled zero rows


def test_replay_state_round_trip():
    buf = ReplayBuffer(4, 1)
    buf.add(np.arange(6, dtype=np.float32)[:, None])
    other = ReplayBuffer(4, 1)
    other.load_state_dict(buf.state_dict())
    assert len(other) == 4 and other.head == buf.head
    np.testing.assert_array_equal(other.data, buf.data)


# ----------------------------------------------------------------------------- real training

@pytest.mark.parametrize("form", ["lsgan", "bce"])
def test_discriminator_separates_gaussian_clouds(form):
    torch.manual_seed(0)
    dim = 6
    rng = np.random.default_rng(0)
    demo_mean, agent_mean = np.full(dim, 1.0), np.full(dim, -1.0)   # 4.9 std apart
    sample = lambda mu, n: rng.normal(mu, 1.0, size=(n, dim)).astype(np.float32)  # noqa: E731
    trainer = AMPDiscriminatorTrainer(
        Discriminator(dim, hidden=(64, 32)),
        AMPConfig(form=form, disc_lr=1e-3, disc_minibatch_size=128, disc_epochs=1, replay_size=2000))
    gen = torch.Generator().manual_seed(0)
    demo_pool = sample(demo_mean, 4096)
    for _ in range(50):                        # 50 iterations x 4 minibatches = 200 steps
        stats = trainer.update(sample(agent_mean, 512), demo_pool, gen)
    assert stats["num_minibatches"] == 4 and stats["replay_size"] == 2000
    assert stats["disc_demo_acc"] > 0.9 and stats["disc_agent_acc"] > 0.9, stats
    # held-out accuracy (Bayes-optimal here is 99.3%; an untrained discriminator is ~50%)
    with torch.no_grad():
        d_demo = trainer.disc(torch.from_numpy(sample(demo_mean, 4000)))
        d_agent = trainer.disc(torch.from_numpy(sample(agent_mean, 4000)))
    demo_acc, agent_acc = discriminator_accuracy(d_demo, d_agent)
    assert 0.5 * (demo_acc + agent_acc) > 0.9, (demo_acc, agent_acc)
    # the style reward prefers demo-like motion
    assert style_reward(d_demo, form).mean() > style_reward(d_agent, form).mean() + 0.2


def test_trainer_state_dict_round_trip():
    make = lambda: AMPDiscriminatorTrainer(Discriminator(3, hidden=(8,)),  # noqa: E731
                                           AMPConfig(disc_minibatch_size=16, disc_epochs=1, replay_size=50))
    torch.manual_seed(0)
    a = make()
    a.update(np.random.default_rng(0).normal(size=(32, 3)), np.ones((8, 3)), torch.Generator().manual_seed(0))
    b = make()
    b.load_state_dict(a.state_dict())
    assert len(b.replay) == 32 and b.num_updates == 1
    agent = np.random.default_rng(1).normal(size=(32, 3))
    sa = a.update(agent, np.ones((8, 3)), torch.Generator().manual_seed(3))
    sb = b.update(agent, np.ones((8, 3)), torch.Generator().manual_seed(3))
    assert sa == sb
    for pa, pb in zip(a.disc.parameters(), b.disc.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert set(a.snapshot()) == set(dict(a.disc.named_parameters()))
