"""Same seed -> the same trajectories (single env and vector env, auto-resets included)."""
import numpy as np

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from actors.vec_env import VecHumanoidEnv


def _rollout(env, seed, steps=60):
    rng = np.random.default_rng(123)
    obs, info = env.reset(seed=seed)
    out = [obs, info["amp_obs"], info["target_xy"]]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, size=env.action_size))
        out += [obs, np.array([r, term, trunc]), info["amp_obs"]]
        if term or trunc:
            obs, info = env.reset()
            out += [obs, info["target_xy"]]
    return out


def test_single_env_same_seed_same_trajectory():
    a, b = HumanoidEnv(EnvConfig()), HumanoidEnv(EnvConfig())
    ra, rb = _rollout(a, 5), _rollout(b, 5)
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        np.testing.assert_array_equal(x, y)
    # Re-seeding the same env after other use reproduces it too (resets leave no trace of the past).
    _rollout(a, 99)
    for x, y in zip(_rollout(a, 5), ra):
        np.testing.assert_array_equal(x, y)


def test_different_seeds_differ():
    a = HumanoidEnv(EnvConfig())
    ra, rb = _rollout(a, 1, 5), _rollout(a, 2, 5)
    assert any(x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(ra, rb))


def test_vector_env_same_seed_same_trajectory():
    def run():
        venv = VecHumanoidEnv(EnvConfig(), num_envs=4, seed=7)
        rng = np.random.default_rng(0)
        obs, info = venv.reset()
        out = [obs, info["amp_obs"]]
        for _ in range(80):  # random actions fall in ~20 steps: several auto-resets per env
            obs, r, term, trunc, info = venv.step(rng.uniform(-1, 1, size=(4, venv.action_size)))
            out += [obs, r, term, trunc, info["amp_obs"], info["final_obs"], info["episode_length"]]
        return out, venv.totals()

    (a, sa), (b, sb) = run(), run()
    assert sa == sb and sa["episodes"] >= 8
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    venv = VecHumanoidEnv(EnvConfig(), num_envs=4, seed=7)
    first, _ = venv.reset(seed=8)
    assert not np.array_equal(first, a[0])
    again, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(again, a[0])


def test_envs_in_a_vector_env_are_independent_streams():
    venv = VecHumanoidEnv(EnvConfig(), num_envs=4, seed=0)
    obs, _ = venv.reset()
    assert len({tuple(np.round(o[-2:], 6)) for o in obs}) == 4  # four different targets


def test_physics_threads_do_not_change_the_trajectories():
    # mujoco.batch steps each env on its own: 1 and 2 threads give the same bits (falls and resets included).
    runs = []
    for threads in (1, 2):
        env = VecHumanoidEnv(EnvConfig(), num_envs=8, seed=3, sim_threads=threads)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=3)
        out = [obs.copy()]
        for _ in range(60):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, (8, env.action_size)).astype(np.float32))
            out += [obs.copy(), r.copy(), term.copy()]
        runs.append(out)
    assert any(t.any() for t in runs[0][3::3])  # some episodes ended and were reset
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)
