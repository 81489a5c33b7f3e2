"""Actor-side pieces: policy sampling, style reward, weight arrays, running normaliser."""
import math

import numpy as np
import pytest
import torch

from nets.networks import (ActorCritic, Discriminator, MLP, load_arrays, state_to_arrays,
                             style_reward)
from nets.normalizer import RunningNormalizer

torch.set_num_threads(2)


# ----------------------------------------------------------------------------- style reward

def test_style_reward_lsgan_hand_values():
    d = torch.tensor([1.0, 0.0, 2.0, -0.5, 3.0, -1.0, 5.0])
    # 1 - 0.25 (d - 1)^2, floored at 0:  1, 0.75, 0.75, 1 - 0.25 * 2.25, 0 (exactly), 0, 0 (not -3)
    expected = torch.tensor([1.0, 0.75, 0.75, 0.4375, 0.0, 0.0, 0.0])
    torch.testing.assert_close(style_reward(d, "lsgan"), expected)


def test_style_reward_bce_hand_values():
    d = torch.tensor([0.0, 2.0, -3.0, 9.0, 9.5, 100.0])
    expected = torch.tensor([
        math.log(2.0),                         # -log(1 - 0.5)
        -math.log(1.0 - 1.0 / (1.0 + math.exp(-2.0))),   # 2.126928
        math.log(1.0 + math.exp(-3.0)),        # 0.048587
        9.0 + math.log(1.0 + math.exp(-9.0)),  # 9.000123 < cap
        -math.log(1e-4),                       # 1 - sigmoid(9.5) < 1e-4 -> capped at 9.210340
        -math.log(1e-4),
    ])
    torch.testing.assert_close(style_reward(d, "bce"), expected, rtol=1e-6, atol=1e-6)
    assert abs(expected[1].item() - 2.126928) < 1e-6


def test_style_reward_bce_stable_at_extreme_logits():
    d = torch.tensor([-1e4, -100.0, 50.0, 1e4], requires_grad=True)
    r = style_reward(d, "bce")
    assert torch.isfinite(r).all()
    assert r[0].item() == 0.0 and r[1].item() < 1e-30
    assert r[2].item() == pytest.approx(-math.log(1e-4)) and r[3].item() == pytest.approx(-math.log(1e-4))
    r.sum().backward()
    assert torch.isfinite(d.grad).all()


def test_style_reward_numpy_in_numpy_out_and_bad_form():
    r = style_reward(np.array([1.0, 0.0]), "lsgan")
    assert isinstance(r, np.ndarray) and r.dtype == np.float32
    np.testing.assert_allclose(r, [1.0, 0.75])
    with pytest.raises(ValueError, match="form"):
        style_reward(np.zeros(2), "wgan")


# ----------------------------------------------------------------------------- policy

def _ac(**kw):
    torch.manual_seed(0)
    return ActorCritic(5, 3, hidden=(16, 16), init_log_std=-1.0, **kw)


def test_act_reproducible_with_generator_and_log_prob_matches_normal():
    ac = _ac()
    obs = torch.randn(7, 5)
    a1, lp1, v1 = ac.act(obs, generator=torch.Generator().manual_seed(3))
    a2, lp2, v2 = ac.act(obs, generator=torch.Generator().manual_seed(3))
    a3, _, _ = ac.act(obs, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a1, a2) and torch.equal(lp1, lp2) and torch.equal(v1, v2)
    assert not torch.equal(a1, a3)
    assert a1.shape == (7, 3) and lp1.shape == (7,) and v1.shape == (7,)
    mean = ac.actor(obs)
    dist = torch.distributions.Normal(mean, torch.full_like(mean, math.exp(-1.0)))
    torch.testing.assert_close(lp1, dist.log_prob(a1).sum(-1))
    # evaluate() agrees with act() and gives the Normal's entropy
    lp_e, ent, v_e = ac.evaluate(obs, a1)
    torch.testing.assert_close(lp_e, lp1)
    torch.testing.assert_close(ent, dist.entropy().sum(-1))
    torch.testing.assert_close(v_e, v1)


def test_act_deterministic_returns_mean_and_std_init():
    ac = _ac()
    obs = torch.randn(4, 5)
    a, _, _ = ac.act(obs, deterministic=True)
    torch.testing.assert_close(a, ac.actor(obs))
    torch.testing.assert_close(ac.actor.log_std.detach(), torch.full((3,), -1.0))
    assert ac.actor.log_std.requires_grad
    assert not _ac(learn_std=False).actor.log_std.requires_grad
    with pytest.raises(ValueError, match="obs_size"):
        ac.act(torch.zeros(2, 4))


def test_mlp_rejects_unknown_activation():
    with pytest.raises(ValueError, match="activation"):
        MLP(3, 1, (4,), activation="gelu9")


# ----------------------------------------------------------------------------- weight arrays

def test_arrays_round_trip_through_raw_bytes():
    torch.manual_seed(1)
    src = Discriminator(6, hidden=(8, 4))
    torch.manual_seed(2)
    dst = Discriminator(6, hidden=(8, 4))
    x = torch.randn(5, 6)
    assert not torch.allclose(src(x), dst(x))
    arrays = state_to_arrays(src)
    assert all(a.dtype == np.float32 and a.flags.c_contiguous for a in arrays.values())
    # what msgpack would carry: name -> (shape, raw bytes); frombuffer gives read-only arrays
    wire = {k: (a.shape, a.tobytes()) for k, a in arrays.items()}
    back = {k: np.frombuffer(b, dtype=np.float32).reshape(s) for k, (s, b) in wire.items()}
    load_arrays(dst, back)
    torch.testing.assert_close(src(x), dst(x), rtol=0, atol=0)
    # the arrays are copies: mutating them does not touch the module
    arrays["logits.bias"][:] = 123.0
    assert src.logits.bias.item() != 123.0


def test_load_arrays_mismatch_errors():
    net = ActorCritic(4, 2, hidden=(8,))
    good = state_to_arrays(net)
    before = {k: v.copy() for k, v in state_to_arrays(net).items()}

    missing = dict(good)
    missing.pop("actor.log_std")
    with pytest.raises(ValueError, match="missing.*actor.log_std"):
        load_arrays(net, missing)
    with pytest.raises(ValueError, match="unexpected.*extra"):
        load_arrays(net, {**good, "extra": np.zeros(1, np.float32)})
    bad_shape = {**good, "critic.net.net.0.weight": np.zeros((8, 5), np.float32)}
    with pytest.raises(ValueError, match=r"critic.net.net.0.weight.*shape \(8, 5\)"):
        load_arrays(net, bad_shape)
    with pytest.raises(ValueError, match="dtype float64"):
        load_arrays(net, {**good, "actor.log_std": good["actor.log_std"].astype(np.float64)})
    # nothing was partially loaded
    after = state_to_arrays(net)
    assert all(np.array_equal(before[k], after[k]) for k in before)


# ----------------------------------------------------------------------------- normaliser

def test_normalizer_matches_numpy_over_concatenated_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)) * np.array([1, 10, 0.1, 1]) for n in (1, 17, 250, 3)]
    norm = RunningNormalizer(4, clip=None)
    for b in batches:
        norm.update(b)
    allx = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean, allx.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.var, allx.var(0), rtol=1e-10)
    assert norm.count == len(allx)
    y = norm.normalize(allx)
    assert y.dtype == np.float32
    np.testing.assert_allclose(y.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(y.std(0), 1.0, atol=1e-5)
    # torch path, same numbers, dtype kept; extra leading axes allowed
    yt = norm.normalize(torch.as_tensor(allx[None], dtype=torch.float32))
    assert yt.dtype == torch.float32 and yt.shape == (1,) + allx.shape
    np.testing.assert_allclose(yt[0].numpy(), y, atol=1e-5)


def test_normalizer_clip_state_round_trip_and_errors():
    norm = RunningNormalizer(2, clip=5.0)
    np.testing.assert_allclose(norm.normalize(np.array([[0.5, -2.0]])), [[0.5, -2.0]], rtol=1e-6)  # identity
    norm.update(np.array([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, var 1
    np.testing.assert_allclose(norm.normalize(np.array([[100.0, -100.0], [2.0, 0.5]])),
                               [[5.0, -5.0], [1.0, -0.5]], rtol=1e-6)
    state = norm.state_dict()
    other = RunningNormalizer(2)
    other.load_state_dict(state)
    state["mean"][:] = 99.0   # the state dict is a copy
    np.testing.assert_array_equal(other.mean, [1.0, 1.0])
    assert other.count == 2.0
    other.update(np.array([[4.0, 4.0]]))
    np.testing.assert_allclose(other.mean, [2.0, 2.0])
    np.testing.assert_allclose(other.var, np.var([0.0, 2.0, 4.0]))
    with pytest.raises(ValueError):
        norm.update(np.zeros((3, 5)))
    with pytest.raises(ValueError):
        norm.update(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError):
        RunningNormalizer(3).load_state_dict(norm.state_dict())


@pytest.mark.parametrize("activation", ["relu", "elu", "tanh", "silu"])
def test_snapshot_forward_equals_the_module_and_is_a_snapshot(activation):
    torch.manual_seed(0)
    mlp = MLP(7, 3, (16, 8), activation)
    x = torch.randn(5, 7)
    fast = mlp.snapshot_forward()
    with torch.no_grad():
        expected = mlp(x)
    torch.testing.assert_close(fast(x), expected, rtol=1e-6, atol=1e-7)
    with torch.no_grad():
        for p in mlp.parameters():
            p.add_(1.0)
    torch.testing.assert_close(fast(x), expected, rtol=1e-6, atol=1e-7)  # old weights kept
    with torch.no_grad():
        torch.testing.assert_close(mlp.snapshot_forward()(x), mlp(x), rtol=1e-6, atol=1e-7)


def test_normalizer_numpy_and_torch_paths_are_bit_identical_and_out_is_filled():
    rng = np.random.default_rng(1)
    norm = RunningNormalizer(6, clip=2.0)
    norm.update(rng.normal(1.0, 3.0, size=(50, 6)))
    x = rng.normal(0.0, 5.0, size=(9, 6)).astype(np.float32)
    y = norm.normalize(x)
    assert y.dtype == np.float32
    np.testing.assert_array_equal(y, norm.normalize(torch.from_numpy(x)).numpy())
    out = np.empty_like(y)
    assert norm.normalize(x, out=out) is out
    np.testing.assert_array_equal(out, y)
    norm.update(rng.normal(-4.0, 1.0, size=(50, 6)))  # new statistics are used, not a stale cache
    np.testing.assert_array_equal(norm.normalize(x), norm.normalize(torch.from_numpy(x)).numpy())
    assert not np.array_equal(norm.normalize(x), y)
