"""The env's per-step AMP features (motions.amp_obs.features_from_kinematics, batched over the envs and
written into the history in place) = motions' single-state features of each MjData, bit for bit."""
import numpy as np

import motions
from motions.rotations import to_heading_frame

from actors.batch import HumanoidBatch
from actors.env import HumanoidEnv
from actors.env_config import EnvConfig


def test_env_features_match_motions_on_simulated_states():
    env = HumanoidEnv(EnvConfig())
    amp = motions.AmpObservation(env.model, 1)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(rng.uniform(-1, 1, size=env.action_size))
        np.testing.assert_array_equal(env._batch.history[0, -1], amp.frame_features(env.data))


def test_batched_env_features_equal_single_state_features():
    """16 envs featurised in one call (into the strided history slot) = each MjData on its own, bit for bit;
    the task part of the observation uses the same heading."""
    batch = HumanoidBatch(EnvConfig(), 16, seed=1)
    amp = motions.AmpObservation(batch.model, 1)
    batch.reset_envs(np.arange(batch.num_envs))
    rng = np.random.default_rng(1)
    for _ in range(8):
        _, terminated, truncated, _, _ = batch.step(rng.uniform(-1, 1, size=(batch.num_envs, batch.action_size)))
        for i in range(batch.num_envs):
            d = batch.data(i)
            frame = amp.frame_features(d)
            np.testing.assert_array_equal(batch.history[i, -1], frame)
            np.testing.assert_array_equal(batch.obs[i, :batch.frame_size], frame.astype(batch.obs.dtype))
            rot = d.xmat[amp.root_id].reshape(3, 3)
            heading = np.arctan2(rot[1, 0], rot[0, 0])
            expected = to_heading_frame(batch.targets[i] - d.qpos[:2], np.cos(heading), np.sin(heading))
            np.testing.assert_allclose(batch.obs[i, batch.frame_size:], expected, atol=1e-9)
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            batch.reset_envs(done)
