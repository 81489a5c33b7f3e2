"""Rollout actors on a real local Ray: batch shapes and versions, reports to the balancer, determinism,
and broadcasts that are rejected whole."""
import numpy as np
import pytest
import ray

from actors.env_config import EnvConfig
from protocol.messages import decode_report, encode_broadcast, make_codec
from nets.networks import ActorCritic, Discriminator, state_to_arrays
from nets.normalizer import RunningNormalizer
from actors.process_memory import process_memory, release_free_heap
from actors.rollout import RolloutActor, RolloutWorker
from balancer import BalancerConfig
from balancer.service import start_balancer
from protocol.wire import WireError

HIDDEN = (32, 32)
ENV = EnvConfig().to_dict()


def _broadcast(codec, sizes, version=1, weights_version=1, seed=0, style_form="lsgan"):
    import torch

    torch.manual_seed(seed)
    policy = ActorCritic(sizes["obs"], sizes["action"], HIDDEN)
    disc = Discriminator(sizes["amp_obs"], HIDDEN)
    return encode_broadcast(policy=state_to_arrays(policy), disc=state_to_arrays(disc), style_form=style_form,
                            obs_norm_state=RunningNormalizer(sizes["obs"]).state_dict(),
                            amp_norm_state=RunningNormalizer(sizes["amp_obs"]).state_dict(),
                            policy_version=version, weights_version=weights_version, codec=codec)


def _worker(seed=0, **kw):
    return RolloutWorker("w", ENV, num_envs=3, horizon=8, seed=seed, policy_hidden=HIDDEN, disc_hidden=HIDDEN, **kw)


def test_two_actors_batches_versions_and_reports(ray_local):
    name = "rollout-test-balancer"
    balancer = start_balancer(BalancerConfig(schedule="ema", total_steps=10, update_interval=1), name=name)
    actors = [RolloutActor.remote(f"a{i}", ENV, num_envs=4, horizon=16, seed=i, policy_hidden=HIDDEN,
                                  disc_hidden=HIDDEN, balancer_name=name) for i in range(2)]
    try:
        sizes = ray.get(actors[0].sizes.remote())
        assert (sizes["obs"], sizes["action"], sizes["amp_obs"]) == (86, 28, 168)
        codec = make_codec()
        ref = ray.put(_broadcast(codec, sizes, version=7, weights_version=3))
        results = ray.get([a.sample.remote(ref) for a in actors])
        assert [ray.get(ack).outcome for _, _, ack in results] == ["accepted", "accepted"]
        batches = [codec.decode(data, expect="trajectory") for data, _, _ in results]
        reports = [decode_report(report) for _, report, _ in results]
        for i, (b, r) in enumerate(zip(batches, reports)):
            assert b["actor_id"] == f"a{i}" and b["seq"] == 1
            assert (b["policy_version"], b["weights_version"]) == (7, 3)
            assert b["obs"].shape == (16, 4, 86) and b["actions"].shape == (16, 4, 28)
            assert b["amp_obs"].shape == (16, 4, 168) and b["last_values"].shape == (4,)
            for key in ("log_probs", "values", "task_rewards", "style_rewards", "terminated", "truncated"):
                assert b[key].shape == (16, 4), key
            # What the actor reported is the batch's own raw magnitudes.
            assert (r.actor_id, r.seq, r.count, r.weights_version) == (f"a{i}", 1, 16 * 4, 3)
            assert r.task == pytest.approx(float(np.abs(b["task_rewards"]).mean()))
            assert r.style == pytest.approx(float(np.abs(b["style_rewards"]).mean()))
        # The two actors' envs differ (different seeds), and the balancer saw both reports.
        assert not np.array_equal(batches[0]["obs"], batches[1]["obs"])
        stats = ray.get(balancer.stats.remote())
        assert stats["reports_accepted"] == 2 and stats["actors_seen"] == 2
        first, second = sorted(reports, key=lambda r: r.actor_id)
        # EMA over two reports in either order: alpha * first + (1 - alpha) * second or the reverse.
        candidates = [0.9 * x.task + 0.1 * y.task for x, y in ((first, second), (second, first))]
        assert min(abs(stats["ma_task"] - c) for c in candidates) < 1e-6
    finally:
        for a in actors:
            ray.kill(a)
        ray.kill(balancer)


def test_same_seed_same_batch_and_state_round_trip():
    a, b = _worker(seed=4), _worker(seed=4)
    codec = make_codec()
    data = _broadcast(codec, a.sizes())
    batch_a = a.sample(data).trajectory
    batch_b = b.sample(data).trajectory
    assert batch_a.split(b"sample_seconds")[0] == batch_b.split(b"sample_seconds")[0]
    da, db = codec.decode(batch_a), codec.decode(batch_b)
    for key in ("obs", "actions", "log_probs", "task_rewards", "style_rewards", "amp_obs"):
        np.testing.assert_array_equal(da[key], db[key])
    # A worker restored from another's state continues identically.
    state = a.get_state()
    c = _worker(seed=99)
    c.set_state(state)
    na, nc = codec.decode(a.sample(data).trajectory), codec.decode(c.sample(data).trajectory)
    for key in ("obs", "actions", "task_rewards", "style_rewards"):
        np.testing.assert_array_equal(na[key], nc[key])
    assert na["seq"] == nc["seq"] == 2
    assert not np.array_equal(na["obs"], codec.decode(_worker(seed=5).sample(data).trajectory)["obs"])


def test_bad_broadcast_is_rejected_whole():
    w = _worker()
    codec = make_codec()
    good = _broadcast(codec, w.sizes(), version=1)
    w.load_broadcast(good)
    before = {k: v.clone() for k, v in w.policy.state_dict().items()}
    with pytest.raises(WireError):
        w.load_broadcast(good[: len(good) // 2])        # truncated
    with pytest.raises(WireError):
        w.load_broadcast(b"\x93garbage")                 # not a message
    other = RolloutWorker("x", ENV, num_envs=1, horizon=2, policy_hidden=(16,), disc_hidden=(16,))
    other_before = {k: v.clone() for k, v in other.policy.state_dict().items()}
    wrong_shapes = _broadcast(codec, w.sizes(), version=2)
    with pytest.raises(ValueError):
        other.load_broadcast(wrong_shapes)               # policy of another size: nothing loaded
    assert other.versions == (-1, -1)
    for k, v in other.policy.state_dict().items():
        assert (v == other_before[k]).all(), k
    for k, v in w.policy.state_dict().items():
        assert (v == before[k]).all()
    assert w.versions == (1, 1)


def test_a_repeated_broadcast_is_not_decoded_again_and_a_new_one_is(monkeypatch):
    """The learner sends every batch of a step the same bytes: the actor skips decoding those, and only
    those (a new version, or a corrupt message after a good one, still goes through the decoder)."""
    w = _worker()
    codec = make_codec()
    first, second = _broadcast(codec, w.sizes(), version=1), _broadcast(codec, w.sizes(), version=2)
    assert w.load_broadcast(first) == (1, 1)
    decodes = []
    real_decode = w.codec.decode
    monkeypatch.setattr(w.codec, "decode", lambda *a, **k: decodes.append(1) or real_decode(*a, **k))
    assert w.load_broadcast(bytes(bytearray(first))) == (1, 1)   # equal bytes, another object
    assert decodes == []
    with pytest.raises(WireError):
        w.load_broadcast(first[:-1])                                  # differs: decoded, rejected
    assert w.load_broadcast(second) == (2, 1)
    assert len(decodes) == 2
    # After a restore the actor forgets what it applied: the next broadcast is decoded and applied.
    w.set_state(w.get_state())
    assert w.load_broadcast(second) == (2, 1)
    assert len(decodes) == 3


def test_batched_log_probs_values_and_style_match_the_networks():
    """The actor computes log-probs, values and style rewards once per batch (not per step): they must
    equal what the networks give for the stored (normalised) observations and actions."""
    import torch

    from nets.networks import style_reward

    worker = _worker(seed=2)
    codec = make_codec()
    batch = codec.decode(worker.sample(_broadcast(codec, worker.sizes(), seed=3)).trajectory)
    obs = torch.from_numpy(worker.obs_norm.normalize(batch["obs"]))
    actions = torch.from_numpy(np.array(batch["actions"]))
    with torch.no_grad():
        log_prob, _, value = worker.policy.evaluate(obs, actions)
        style = style_reward(worker.disc(worker.amp_norm.normalize(torch.from_numpy(np.array(batch["amp_obs"])))))
    np.testing.assert_allclose(batch["log_probs"], log_prob.numpy(), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(batch["values"], value.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(batch["style_rewards"], style.numpy(), rtol=1e-5, atol=1e-6)
    # The sampled actions spread around the policy mean with the policy's std (noise drawn per batch).
    with torch.no_grad():
        z = (actions - worker.policy.actor(obs)) / torch.exp(worker.policy.log_std)
    assert abs(float(z.mean())) < 0.1 and abs(float(z.std()) - 1.0) < 0.1


def test_the_style_form_travels_with_the_discriminator():
    """The broadcast carries the style reward form next to the discriminator: the batch's style rewards
    are that form's, and a broadcast with an unknown form is refused before any of it is applied."""
    import torch

    from nets.networks import style_reward

    codec = make_codec()
    w = _worker(seed=2)
    batch = codec.decode(w.sample(_broadcast(codec, w.sizes(), seed=3, style_form="bce")).trajectory)
    assert w.style_form == "bce"
    with torch.no_grad():
        logits = w.disc(w.amp_norm.normalize(torch.from_numpy(np.array(batch["amp_obs"]))))
    np.testing.assert_allclose(batch["style_rewards"], style_reward(logits, "bce").numpy(), rtol=1e-5, atol=1e-6)
    assert not np.allclose(batch["style_rewards"], style_reward(logits, "lsgan").numpy())
    before = {k: v.clone() for k, v in w.policy.state_dict().items()}
    with pytest.raises(ValueError, match="style_form"):
        w.load_broadcast(_broadcast(codec, w.sizes(), version=2, seed=4, style_form="wgan"))
    assert w.versions == (1, 1) and w.style_form == "bce"
    for k, v in w.policy.state_dict().items():
        assert torch.equal(v, before[k]), k


@pytest.mark.skipif(not release_free_heap(), reason="no malloc_trim in this C library")
def test_sampling_hands_free_heap_pages_back():
    """Freed C-heap space between chunks still in use stays resident unless handed back: the worker does so
    every HEAP_TRIM_EVERY batches (what keeps a long run's actor RSS from creeping up)."""
    from actors import rollout

    worker = _worker()
    broadcast = _broadcast(make_codec(), worker.sizes())
    for _ in range(rollout.HEAP_TRIM_EVERY):
        worker.sample(broadcast)  # seq now HEAP_TRIM_EVERY: the next batch starts with a trim
    # 64 MB of heap chunks (each below malloc's mmap threshold), every one pinned by a small chunk above it,
    # then freed: the heap cannot shrink from its top, so the 64 MB stay resident.
    blocks, pins = [], []
    for _ in range(640):
        blocks.append(bytearray(100_000))
        pins.append(bytearray(2_000))
    del blocks
    before = process_memory()["rss_mb"]
    worker.sample(broadcast)
    assert before - process_memory()["rss_mb"] > 40
    del pins
