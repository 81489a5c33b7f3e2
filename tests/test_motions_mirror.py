"""Mirrored clips: reflected poses that the symmetric humanoid can take, in the library and the env."""
import mujoco
import numpy as np
import pytest

from actors.env_config import EnvConfig
from actors.vec_env import VecHumanoidEnv
from motions import MotionLibrary, load_clip, load_model
from motions.mirror import mirror_qpos, mirrored_clip


@pytest.fixture(scope="module")
def model():
    return load_model()


def _body_names(model):
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)]


def test_mirroring_twice_is_the_identity(model):
    clip = load_clip("walk", model)
    np.testing.assert_allclose(mirror_qpos(model, mirror_qpos(model, clip.qpos)), clip.qpos, atol=0, rtol=0)


@pytest.mark.parametrize("motion", ["walk", "run"])
def test_mirrored_pose_puts_each_body_at_the_reflection_of_its_partner(model, motion):
    clip = load_clip(motion, model)
    names = _body_names(model)
    partner = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
               for n in names]
    data = mujoco.MjData(model)
    for q in clip.qpos[::7]:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        original = data.xpos.copy()
        data.qpos[:] = mirror_qpos(model, q[None])[0]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.xpos[partner], original * [1.0, -1.0, 1.0], atol=1e-9)


def test_mirrored_clip_moves_like_the_clip_reflected(model):
    clip = load_clip("walk", model)
    mirror = mirrored_clip(clip, model)
    assert mirror.name == "walk-mirrored" and mirror.num_frames == clip.num_frames
    np.testing.assert_allclose(mirror.root_drift, clip.root_drift * [1.0, -1.0, 1.0], atol=1e-12)
    assert mirror.speed == pytest.approx(clip.speed)
    np.testing.assert_allclose(mirror.qvel[:, 2], clip.qvel[:, 2], atol=1e-9)  # vertical root speed kept
    assert not np.allclose(mirror.qpos[:, 7:], clip.qpos[:, 7:], atol=1e-3)   # an asymmetric clip changes


def test_library_with_mirror_holds_both_and_samples_them(model):
    lib = MotionLibrary(["walk"], model=model, mirror=True, amp_excluded_joints=("neck_x", "neck_y", "neck_z"))
    assert lib.clip_names == ("walk", "walk-mirrored") and [c.name for c in lib.source_clips] == ["walk"]
    np.testing.assert_allclose(lib.weights, [0.5, 0.5])
    ids, _ = lib.sample_times(np.random.default_rng(0), 2000)
    assert 0.45 < ids.mean() < 0.55
    demos = lib.sample_amp_demos(np.random.default_rng(0), 64)
    assert demos.shape == (64, lib.amp_obs_size) and np.isfinite(demos).all()
    weighted = MotionLibrary(["walk", "run"], model=model, mirror=True, weights=[3, 1])
    np.testing.assert_allclose(weighted.weights, [0.375, 0.375, 0.125, 0.125])


def test_env_with_mirrored_clips_starts_from_both(model):
    env = VecHumanoidEnv(EnvConfig(mirror_clips=True, default_pose_share=0.0), num_envs=16, seed=3)
    env.reset(seed=3)
    assert set(env.batch.clip_ids.tolist()) == {0, 1}
    obs, reward, *_ = env.step(np.zeros((16, env.batch.action_size)))
    assert np.isfinite(obs).all() and np.isfinite(reward).all()
