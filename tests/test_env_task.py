"""The target-location task: the pure reward on hand-made states, and its wiring in the env
(target reached -> counted and resampled; the env's reward = the pure function of its state)."""
import math

import numpy as np
import pytest

from actors import task
from actors.env import HumanoidEnv
from actors.env_config import EnvConfig


def _r(d, towards, v_star):
    """Hand formula: 0.7 exp(-0.5 d^2) + 0.3 exp(-max(0, v* - u.v)^2)."""
    return 0.7 * math.exp(-0.5 * d * d) + 0.3 * math.exp(-max(0.0, v_star - towards) ** 2)


def test_standing_still():
    # 3 m away, not moving, v* = 1: 0.7 e^-4.5 + 0.3 e^-1
    r = task.task_reward([0.0, 0.0], [0.0, 0.0], [3.0, 0.0], 1.0)
    assert r == pytest.approx(0.7 * math.exp(-4.5) + 0.3 * math.exp(-1.0), abs=1e-12)
    assert r == pytest.approx(0.118140, abs=1e-6)


def test_moving_towards_at_target_speed_gets_full_velocity_term():
    r = task.task_reward([1.0, 1.0], [0.0, 1.0], [1.0, 3.0], 1.0)  # 2 m away, 1 m/s straight at it
    assert r == pytest.approx(0.7 * math.exp(-2.0) + 0.3, abs=1e-12)
    faster = task.task_reward([1.0, 1.0], [0.0, 2.5], [1.0, 3.0], 1.0)  # overshooting v* is not penalised
    assert faster == pytest.approx(r, abs=1e-12)


def test_moving_away_is_worse_than_standing_still():
    still = task.task_reward([0.0, 0.0], [0.0, 0.0], [2.0, 0.0], 1.0)
    away = task.task_reward([0.0, 0.0], [-1.0, 0.0], [2.0, 0.0], 1.0)
    towards = task.task_reward([0.0, 0.0], [0.6, 0.0], [2.0, 0.0], 1.0)
    assert away == pytest.approx(_r(2.0, -1.0, 1.0), abs=1e-12)  # shortfall 2: 0.3 e^-4
    assert towards == pytest.approx(_r(2.0, 0.6, 1.0), abs=1e-12)
    assert away < still < towards


def test_sideways_velocity_counts_as_standing_still():
    side = task.task_reward([0.0, 0.0], [0.0, 3.0], [2.0, 0.0], 2.8)
    assert side == pytest.approx(_r(2.0, 0.0, 2.8), abs=1e-12)


def test_on_the_target():
    assert task.task_reward([1.0, 2.0], [0.3, 0.0], [1.0, 2.0], 1.0) == pytest.approx(1.0)


def test_vectorised_matches_scalar():
    rng = np.random.default_rng(0)
    root, vel, tgt = rng.normal(size=(3, 50, 2))
    v_star = rng.uniform(0, 4, size=50)
    batch = task.task_reward(root, vel, tgt, v_star)
    for i in range(50):
        d = float(np.hypot(*(tgt[i] - root[i])))
        u = (tgt[i] - root[i]) / d
        assert batch[i] == pytest.approx(_r(d, float(u @ vel[i]), v_star[i]), abs=1e-12)


def test_target_in_heading_frame():
    # Facing +y (heading 90 deg): a target 2 m to the north is 2 m ahead; one to the east is to the right.
    out = task.target_in_heading_frame([1.0, 1.0], math.pi / 2, [[1.0, 3.0], [2.0, 1.0]])
    np.testing.assert_allclose(out, [[2.0, 0.0], [0.0, -1.0]], atol=1e-12)


def test_place_target_ranges():
    rng = np.random.default_rng(1)
    u = rng.random((2, 1000))
    tgt = task.place_target(np.array([5.0, -2.0]), 0.3, u[0], u[1], (1.0, 4.0), (-0.5, 0.5))
    delta = tgt - [5.0, -2.0]
    dist = np.hypot(delta[:, 0], delta[:, 1])
    angle = np.arctan2(delta[:, 1], delta[:, 0]) - 0.3
    assert dist.min() >= 1.0 and dist.max() <= 4.0
    assert angle.min() >= -0.5 - 1e-12 and angle.max() <= 0.5 + 1e-12


def test_scalar_helpers_match_the_vectorised_ones():
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, y, h, ud, ua = rng.uniform(-3, 3, size=5)
        ud, ua = abs(ud) / 3, abs(ua) / 3
        vec = task.place_target(np.array([x, y]), h, ud, ua, (1.0, 5.0), (-1.0, 2.0))
        np.testing.assert_allclose(task.place_target_scalar(x, y, h, ud, ua, (1.0, 5.0), (-1.0, 2.0)), vec, atol=1e-12)
        np.testing.assert_allclose(task.heading_frame_scalar(vec[0] - x, vec[1] - y, h),
                                   task.target_in_heading_frame([x, y], h, vec), atol=1e-12)


# ---------------------------------------------------------------------------------- env wiring

@pytest.fixture(scope="module")
def env():
    return HumanoidEnv(EnvConfig(target_distance=(2.0, 3.0)))


def test_env_reward_is_the_pure_function(env):
    obs, info = env.reset(seed=3, options={"default_pose": False, "clip_id": 0, "time": 0.4})
    v_star = env.library.target_speed(0)
    prev = env.data.qpos[0:2].copy()
    for _ in range(3):
        target = env.target_xy
        obs, r, term, trunc, info = env.step(env.action_for_targets(env.data.qpos[7:]))
        xy = env.data.qpos[0:2]
        assert r == pytest.approx(float(task.task_reward(xy, (xy - prev) * 30.0, target, v_star)), abs=1e-12)
        prev = xy.copy()
    assert v_star == pytest.approx(0.98, abs=0.05)  # walk clip speed


def test_target_reached_is_counted_and_resampled(env):
    obs, info = env.reset(seed=4, options={"default_pose": True})
    root = env.data.qpos[0:2].copy()
    obs, info = env.reset(seed=4, options={"default_pose": True, "target_xy": root + [0.2, 0.1]})
    assert info["targets_reached"] == 0 and not info["target_reached"]
    obs, r, term, trunc, info = env.step(env.action_for_targets(np.zeros(env.action_size)))
    assert info["target_reached"] and info["targets_reached"] == 1
    assert r > 0.7 * math.exp(-0.5 * 0.5 ** 2)  # computed with the old (reached) target, d < 0.5
    new = info["target_xy"]
    dist = float(np.hypot(*(new - env.data.qpos[0:2])))
    assert 2.0 - 1e-9 <= dist <= 3.0 + 1e-9
    # The task observation is the new target in the heading frame.
    rot = env.data.xmat[1].reshape(3, 3)
    heading = math.atan2(rot[1, 0], rot[0, 0])
    np.testing.assert_allclose(obs[-2:], task.target_in_heading_frame(env.data.qpos[0:2], heading, new), atol=1e-5)
    obs, r, term, trunc, info = env.step(env.action_for_targets(np.zeros(env.action_size)))
    assert not info["target_reached"] and info["targets_reached"] == 1


def test_reset_target_distance(env):
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        dist = float(np.hypot(*(info["target_xy"] - env.data.qpos[0:2])))
        assert 2.0 - 1e-9 <= dist <= 3.0 + 1e-9
        assert float(np.hypot(*obs[-2:])) == pytest.approx(dist, rel=1e-5)


def _loc(d, towards, v_star, facing_cos):
    """Hand formula of the location form: 0.5 exp(-0.5 d^2) + 0.4 exp(-4 max(0, v* - u.v)^2) [0 if u.v <= 0]
    + 0.1 max(0, u.f); velocity and facing terms 1 within d^2 < 0.5."""
    if d * d < 0.5:
        return 0.5 * math.exp(-0.5 * d * d) + 0.4 + 0.1
    vel = math.exp(-4.0 * max(0.0, v_star - towards) ** 2) if towards > 0 else 0.0
    return 0.5 * math.exp(-0.5 * d * d) + 0.4 * vel + 0.1 * max(0.0, facing_cos)


@pytest.mark.parametrize("root, vel, target, heading, towards, facing", [
    ((0.0, 0.0), (0.9, 0.0), (3.0, 0.0), 0.0, 0.9, 1.0),           # at speed, facing it
    ((0.0, 0.0), (0.5, 0.0), (3.0, 0.0), math.pi / 2, 0.5, 0.0),    # slower, facing sideways
    ((1.0, 1.0), (0.0, -1.0), (1.0, 4.0), math.pi, -1.0, 0.0),      # walking away: no velocity term
    ((0.0, 0.0), (0.0, 0.0), (0.0, 2.0), math.pi / 4, 0.0, math.sqrt(0.5)),  # standing: no velocity term
    ((0.0, 0.0), (0.0, 0.0), (0.3, 0.4), math.pi, 0.0, -0.6),       # on the target: terms 1
])
def test_location_form_is_the_hand_formula(root, vel, target, heading, towards, facing):
    d = math.dist(root, target)
    r, dist = task.location_reward_and_distance(np.array(root), np.array(vel), np.array(target), 1.0,
                                                math.cos(heading), math.sin(heading))
    assert dist == pytest.approx(d) and r == pytest.approx(_loc(d, towards, 1.0, facing), abs=1e-12)


def test_location_form_ranks_heading_for_the_target_above_circling():
    root, target = np.zeros(2), np.array([3.0, 0.0])
    towards = task.location_reward_and_distance(root, np.array([0.9, 0.0]), target, 0.9, 1.0, 0.0)[0]
    side = task.location_reward_and_distance(root, np.array([0.0, 0.9]), target, 0.9, 0.0, 1.0)[0]
    amp_towards = task.task_reward(root, np.array([0.9, 0.0]), target, 0.9)
    amp_side = task.task_reward(root, np.array([0.0, 0.9]), target, 0.9)
    assert towards - side > 0.45 and amp_towards - amp_side < 0.2  # what the location form adds


def test_env_uses_the_location_form_and_times_targets_out():
    env = HumanoidEnv(EnvConfig(task_form="location", target_timeout_seconds=0.2, target_distance=(20.0, 30.0)))
    obs, info = env.reset(seed=5, options={"default_pose": True})
    v_star = env.library.target_speed(0)
    prev = env.data.qpos[0:2].copy()
    targets = [info["target_xy"].copy()]
    for step in range(1, 14):
        target = env.target_xy
        obs, r, term, trunc, info = env.step(env.action_for_targets(np.zeros(env.action_size)))
        xy = env.data.qpos[0:2]
        rot = env.data.xmat[1].reshape(3, 3)
        norm = math.hypot(rot[0, 0], rot[1, 0])
        expect, _ = task.location_reward_and_distance(xy, (xy - prev) * 30.0, target, v_star,
                                                      rot[0, 0] / norm, rot[1, 0] / norm)
        assert r == pytest.approx(float(expect), abs=1e-9)
        prev = xy.copy()
        targets.append(info["target_xy"].copy())
        # 0.2 s = 6 control steps: the target moves after steps 6 and 12, uncounted
        moved = not np.array_equal(targets[-1], targets[-2])
        assert moved == (step % 6 == 0), step
        assert info["targets_reached"] == 0
    with pytest.raises(ValueError, match="task_form"):
        EnvConfig(task_form="steer")
    with pytest.raises(ValueError, match="target_timeout_seconds"):
        EnvConfig(target_timeout_seconds=-1.0)


def test_direction_probe_tells_a_policy_that_walks_straight_from_one_that_steers(tmp_path):
    """The shipped walk policy walks like its straight clip: targets ahead get reached, targets behind not."""
    from pathlib import Path

    from learner.app.evaluate import PROBE_SECTORS, direction_probe, load_run

    run = load_run(Path(__file__).resolve().parents[1] / "pretrained" / "walk")
    probe = direction_probe(run, episodes=2, seed=0)
    assert set(probe) == set(PROBE_SECTORS) == {"ahead", "side", "behind"}
    assert all(p["episodes"] == 2 and p["fall_rate"] == 0.0 for p in probe.values())
    assert probe["ahead"]["targets_per_episode"] >= 1.5 and probe["behind"]["targets_per_episode"] == 0.0
