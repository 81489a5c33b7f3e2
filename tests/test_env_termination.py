"""Terminated (fell) vs truncated (time limit), the grace period, and auto-reset in the vector env."""
import numpy as np
import pytest

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from actors.vec_env import VecHumanoidEnv

NO_FALLS = dict(fall_height=0.0, fall_on_contact=False)


def _lying_on_the_back(env):
    qpos = env.model.qpos0.copy()
    qpos[2] = 0.12
    qpos[3:7] = (np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4), 0.0)  # pitched 90 degrees: lying on its back
    return qpos


def test_time_limit_truncates_and_does_not_terminate():
    env = HumanoidEnv(EnvConfig(episode_seconds=0.5, **NO_FALLS))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(1, 16):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, size=env.action_size))
        assert not term
        assert trunc == (k == 15), k
        assert info["episode_step"] == k


def test_reset_lying_down_terminates_at_once():
    env = HumanoidEnv(EnvConfig())
    obs, info = env.reset(seed=0, options={"qpos": _lying_on_the_back(env)})
    obs, r, term, trunc, info = env.step(env.action_for_targets(np.zeros(env.action_size)))
    assert term and not trunc and info["fell"] and not info["unstable"]


def test_contact_alone_terminates():
    """Lying down but with the root lifted over fall_height: only the body-floor contact can end it."""
    env = HumanoidEnv(EnvConfig(fall_height=0.0))
    obs, info = env.reset(seed=0, options={"qpos": _lying_on_the_back(env)})
    obs, r, term, trunc, info = env.step(np.zeros(env.action_size))
    assert term
    env = HumanoidEnv(EnvConfig(**NO_FALLS))
    env.reset(seed=0, options={"qpos": _lying_on_the_back(env)})
    obs, r, term, trunc, info = env.step(np.zeros(env.action_size))
    assert not term


def test_feet_contacts_do_not_terminate():
    env = HumanoidEnv(EnvConfig())
    env.reset(seed=0, options={"default_pose": True})
    hold = env.action_for_targets(np.zeros(env.action_size))
    for _ in range(3):
        obs, r, term, trunc, info = env.step(hold)
        assert not term
    names = {env.model.geom(g).name for g in env.data.contact.geom.ravel()}
    assert names and names <= {"floor", "right_foot", "left_foot"}


@pytest.mark.parametrize("fall_on_contact", [True, False])
def test_zero_gains_collapse_and_terminate(fall_on_contact):
    env = HumanoidEnv(EnvConfig(pd_kp_scale=0.0, pd_kd_scale=0.0, fall_on_contact=fall_on_contact))
    env.reset(seed=0, options={"default_pose": True})
    for k in range(1, 91):
        obs, r, term, trunc, info = env.step(np.zeros(env.action_size))
        if term:
            break
    assert term and not trunc and info["fell"], k
    if not fall_on_contact:
        assert env.data.qpos[2] < env.config.fall_height


def test_grace_steps_delay_fall_checks():
    env = HumanoidEnv(EnvConfig(termination_grace_steps=3))
    env.reset(seed=0, options={"qpos": _lying_on_the_back(env)})
    terms = [env.step(np.zeros(env.action_size))[2] for _ in range(4)]
    assert terms == [False, False, False, True]


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        HumanoidEnv(EnvConfig()).step(np.zeros(28))


def test_vector_env_auto_resets_and_reports_episodes():
    venv = VecHumanoidEnv(EnvConfig(episode_seconds=0.2, **NO_FALLS), num_envs=3, seed=0)
    obs, info = venv.reset()
    rng = np.random.default_rng(1)
    for k in range(1, 7):
        last_obs = obs
        obs, r, term, trunc, info = venv.step(rng.uniform(-1, 1, size=(3, venv.action_size)))
        assert not term.any()
        if k == 6:  # 0.2 s = 6 control steps
            assert trunc.all() and info["done"].all()
            np.testing.assert_array_equal(info["episode_length"], 6)
            # final_obs: the state the transition ended in (for bootstrapping), not the reset's obs.
            np.testing.assert_array_equal(info["final_obs"][:, :84], info["amp_obs"][:, 84:])
            assert np.abs(info["final_obs"] - obs).max() > 1e-3
            # the returned obs is the first observation of the next episode
            np.testing.assert_array_equal(obs[:, :84], venv.batch.history[:, -1].astype(np.float32))
            np.testing.assert_array_equal(venv.batch.episode_steps, 0)
        else:
            assert not trunc.any()
            np.testing.assert_array_equal(info["final_obs"], obs)
            np.testing.assert_array_equal(info["episode_length"], 0)
    totals = venv.totals()
    assert totals["episodes"] == 3 and totals["truncations"] == 3 and totals["falls"] == 0
    assert totals["episode_steps"] / totals["episodes"] == 6


def test_vector_env_falls_are_terminations_with_pre_reset_amp_obs():
    venv = VecHumanoidEnv(EnvConfig(pd_kp_scale=0.0, pd_kd_scale=0.0), num_envs=4, seed=2)
    venv.reset()
    seen = 0
    for _ in range(90):
        prev_amp_last = venv.batch.amp_obs[:, 84:].copy()
        obs, r, term, trunc, info = venv.step(np.zeros((4, venv.action_size)))
        assert not trunc.any()
        if term.any():
            i = np.flatnonzero(term)
            assert info["fell"][i].all() and (info["episode_length"][i] > 0).all()
            # amp_obs of the transition: (previous frame, terminal frame), both from before the reset
            np.testing.assert_array_equal(info["amp_obs"][i, :84], prev_amp_last[i])
            np.testing.assert_array_equal(info["amp_obs"][i, 84:], info["final_obs"][i, :84])
            seen += len(i)
    assert seen >= 4 and venv.totals()["falls"] == seen


def test_numerical_blow_ups_are_reported_unstable(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    venv = VecHumanoidEnv(EnvConfig(), num_envs=3, seed=0)
    venv.reset()
    hold = np.zeros((3, venv.action_size))
    venv.step(hold)
    venv.batch.qvel[0, 0] = np.nan    # MuJoCo resets such a simulation silently: caught by its clock
    venv.batch.qvel[1, 10] = 1e6      # an exploding joint velocity
    obs, r, term, trunc, info = venv.step(hold)
    np.testing.assert_array_equal(info["unstable"], [True, True, False])
    np.testing.assert_array_equal(term[:2], True)
    assert not info["fell"][:2].any()
    assert np.isfinite(obs).all()  # the unstable envs were reset
    assert venv.totals()["unstable"] == 2
