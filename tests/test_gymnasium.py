"""The humanoid env as Gymnasium sees it: the registered id, ``check_env``, the spaces and dtypes, rendering,
and the batched vector env under Gymnasium's vector API (same-step auto-reset, per-env seeds, reset masks),
checked against Gymnasium's own SyncVectorEnv and RecordEpisodeStatistics."""
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from actors.gym_registration import ENV_ID
from actors.vec_env import VecHumanoidEnv
from motions import MotionError
from offscreen import headless_env

ROOT = Path(__file__).resolve().parents[1]
NO_FALLS = dict(fall_height=0.0, fall_on_contact=False)
#: check_env's only complaint: the observation Box is unbounded (as Gymnasium's own MuJoCo envs' are).
UNBOUNDED_OBS_WARNINGS = ("minimum value is -infinity", "maximum value is infinity")


def test_check_env_passes_on_the_registered_env():
    env = gym.make(ENV_ID, motion="jog", render_mode="rgb_array", width=64, height=48)
    assert env.unwrapped.config.motions == ("jog",)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # also makes the env again from its spec to check render modes and close
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2 and all(any(m in msg for m in UNBOUNDED_OBS_WARNINGS) for msg in messages), messages
    env.close()


def test_check_env_renders_with_no_gl_variable_and_no_display():
    """A fresh process with neither MUJOCO_GL, PYOPENGL_PLATFORM nor a display: the project picks a working
    offscreen backend itself before mujoco loads, so Gymnasium's render check passes."""
    code = ("import gymnasium, warnings\n"
            "from gymnasium.utils.env_checker import check_env\n"
            "import actors.gym_registration as reg\n"
            "env = gymnasium.make(reg.ENV_ID, render_mode='rgb_array', width=64, height=48)\n"
            "warnings.simplefilter('ignore')\n"
            "check_env(env.unwrapped)\n"
            "env.reset(seed=0)\n"
            "print('frame', env.render().std() > 5)\n")
    env = headless_env()
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["frame", "True"]


def test_spaces_dtypes_and_the_action_bounds():
    env = HumanoidEnv(EnvConfig())
    obs_space, act_space = env.observation_space, env.action_space
    assert obs_space.shape == (env.observation_size,) == (86,) and obs_space.dtype == np.float32
    assert act_space.shape == (env.action_size,) == (28,) and act_space.dtype == np.float32
    # The action bounds are the joints' ranges: PD target = mid + half_range * a (action_scale 1).
    m, actions = env.model, env._batch.actions
    joint_of_adr = {int(m.jnt_qposadr[j]): j for j in range(m.njnt)}
    ranges = np.array([m.jnt_range[joint_of_adr[int(adr)]] for adr in actions.qpos_adr])
    np.testing.assert_allclose(actions.targets(act_space.low.astype(float)), ranges[:, 0])
    np.testing.assert_allclose(actions.targets(act_space.high.astype(float)), ranges[:, 1])

    obs, info = env.reset(seed=3)
    assert obs in obs_space and isinstance(info, dict)
    obs, reward, terminated, truncated, info = env.step(act_space.sample())
    assert obs.dtype == np.float32 and obs.shape == obs_space.shape
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert info["amp_obs"].dtype == np.float32 and info["amp_obs"].shape == (env.amp_obs_size,)
    assert env.metadata["render_fps"] == EnvConfig().control_hz
    assert HumanoidEnv(EnvConfig(control_hz=60, sim_hz=240)).metadata["render_fps"] == 60


def test_reset_seed_is_gymnasiums_np_random():
    env = HumanoidEnv(EnvConfig())
    obs, _ = env.reset(seed=11)
    assert env.np_random_seed == 11 and env.np_random is env._batch.rngs[0]
    # Gymnasium seeds np_random as default_rng(seed), and a generator set from outside is the one drawn from.
    env2 = HumanoidEnv(EnvConfig())
    env2.np_random = np.random.default_rng(11)
    assert env2._batch.rngs[0] is env2.np_random
    np.testing.assert_array_equal(env2.reset()[0], obs)


def test_render_gives_rgb_frames_of_the_moving_character():
    env = gym.make(ENV_ID, render_mode="rgb_array", width=80, height=60, **NO_FALLS)
    env.reset(seed=0, options={"default_pose": False})
    first = env.render()
    assert first.shape == (60, 80, 3) and first.dtype == np.uint8 and first.std() > 5
    sky = first[:8].astype(int)  # above the horizon: the model's light blue skybox, not black
    assert sky.mean() > 150 and (sky[..., 2] > sky[..., 0] + 30).all()
    for _ in range(10):
        env.step(np.ones(28, dtype=np.float32))
    assert np.abs(env.render().astype(int) - first).mean() > 1  # the pose changed on screen
    env.close()
    env.close()
    plain = HumanoidEnv(EnvConfig())
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


def test_bad_keywords_are_named():
    with pytest.raises(MotionError, match="nope"):
        gym.make(ENV_ID, motion="nope")
    with pytest.raises(ValueError, match="foo"):
        gym.make(ENV_ID, foo=1)
    with pytest.raises(ValueError, match="render_mode = 'human'"):
        gym.make(ENV_ID, render_mode="human")
    with pytest.raises(ValueError, match="width"):
        HumanoidEnv(EnvConfig(), width=4)
    with pytest.raises(ValueError, match="episode_seconds"):
        gym.make_vec(ENV_ID, num_envs=2, episode_seconds=-1.0)


def test_make_vec_builds_the_batched_vector_env():
    venv = gym.make_vec(ENV_ID, num_envs=3, motion="run", seed=2)
    assert isinstance(venv, VecHumanoidEnv) and isinstance(venv, gym.vector.VectorEnv)
    assert venv.config.motions == ("run",) and venv.spec.id == ENV_ID
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert venv.single_observation_space == HumanoidEnv(EnvConfig()).observation_space
    assert venv.observation_space.shape == (3, 86) and venv.action_space.shape == (3, 28)
    assert venv.action_space.dtype == np.float32
    obs, info = venv.reset(seed=0)
    assert obs in venv.observation_space
    obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
    assert obs.dtype == np.float32 and reward.dtype == np.float32 and reward.shape == (3,)
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    venv.close()
    venv.close()


def test_vector_env_equals_gymnasiums_sync_vector_of_single_envs():
    """Same seeds, same actions: the batched env and Gymnasium's SyncVectorEnv (same-step autoreset) of
    single envs give the same transitions, resets and final observations, bit for bit."""
    kwargs = dict(motion="walk", episode_seconds=0.5)
    ours = gym.make_vec(ENV_ID, num_envs=3, **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs)
    seeds = [5, 6, 7]
    np.testing.assert_array_equal(ours.reset(seed=seeds)[0], sync.reset(seed=seeds)[0])
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(40):  # falls in ~20 steps and truncations at 15: several resets of each env
        actions = rng.uniform(-1, 1, size=(3, 28)).astype(np.float32)
        o1, r1, te1, tr1, i1 = ours.step(actions)
        o2, r2, te2, tr2, i2 = sync.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2.astype(np.float32))
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(tr1, tr2)
        done = te1 | tr1
        np.testing.assert_array_equal(i1["_final_obs"], i2.get("_final_obs", np.zeros(3, bool)))
        for k in np.flatnonzero(done):
            np.testing.assert_array_equal(i1["final_obs"][k], i2["final_obs"][k])
            assert i1["episode_length"][k] == i2["final_info"]["episode_step"][k]
        finished += int(done.sum())
    assert finished >= 6 and ours.totals()["truncations"] > 0


def test_gymnasiums_episode_statistics_read_the_same_step_autoreset():
    venv = gym.wrappers.vector.RecordEpisodeStatistics(gym.make_vec(ENV_ID, num_envs=2, episode_seconds=0.2,
                                                                    **NO_FALLS))
    venv.reset(seed=0)
    for step in range(1, 13):
        _, _, _, truncated, info = venv.step(np.zeros((2, 28), dtype=np.float32))
        assert truncated.all() == (step % 6 == 0)
        if step % 6 == 0:
            np.testing.assert_array_equal(info["episode"]["l"], [6, 6])
            np.testing.assert_allclose(info["episode"]["r"], info["episode_return"], rtol=1e-6)
    assert list(venv.length_queue) == [6, 6, 6, 6]


def test_reset_mask_and_per_env_seeds():
    venv = VecHumanoidEnv(EnvConfig(**NO_FALLS), num_envs=3, seed=0)
    venv.reset()
    for _ in range(4):
        obs, *_ = venv.step(np.zeros((3, 28)))
    mask = np.array([False, True, False])
    after, _ = venv.reset(seed=[None, 9, None], options={"reset_mask": mask})
    np.testing.assert_array_equal(after[~mask], obs[~mask])
    np.testing.assert_array_equal(venv.batch.episode_steps, [4, 0, 4])
    # Env 1 now starts as a single env seeded 9 does.
    np.testing.assert_array_equal(after[1], HumanoidEnv(EnvConfig(**NO_FALLS)).reset(seed=9)[0])
    for bad in (np.array([1, 0, 0]), np.zeros(3, bool), np.ones(2, bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            venv.reset(options={"reset_mask": bad})
    with pytest.raises(ValueError, match="2 seeds for 3 envs"):
        venv.reset(seed=[1, 2])


def test_vector_render_gives_a_frame_per_env():
    venv = VecHumanoidEnv(EnvConfig(), num_envs=2, render_mode="rgb_array", width=32, height=24)
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and all(f.shape == (24, 32, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # two envs, two starts
    venv.close()


def test_registration_needs_neither_ray_nor_mujoco():
    code = ("import sys, gymnasium\n"
            "import actors.gym_registration as reg\n"
            "assert reg.ENV_ID in gymnasium.registry\n"
            "assert not {'ray', 'mujoco', 'torch'} & set(sys.modules), sorted({'ray', 'mujoco', 'torch'} & set(sys.modules))\n"
            "reg.register()\n"  # idempotent: no 'overriding' warning (turned into an error below)
            "env = gymnasium.make('actors.gym_registration:phased_amp/HumanoidAMP-v0', motion='walk')\n"
            "print(type(env.unwrapped).__name__)\n")
    proc = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "HumanoidEnv"


def test_render_without_a_usable_gl_backend_says_what_to_set():
    code = ("from actors.env import HumanoidEnv\nfrom actors.env_config import EnvConfig\n"
            "env = HumanoidEnv(EnvConfig(), render_mode='rgb_array')\nenv.reset(seed=0)\nenv.render()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(MUJOCO_GL="glfw", PYTHONPATH=str(ROOT))  # GLFW needs a display: there is none
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "RuntimeError: offscreen rendering failed with MUJOCO_GL='glfw'" in proc.stderr
    assert "set MUJOCO_GL=egl or osmesa" in proc.stderr
