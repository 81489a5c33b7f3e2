"""Physics of the env on real MuJoCo: model set-up, action mapping, stability, resets, observations."""
import numpy as np
import pytest

import motions
from actors.env import HumanoidEnv
from actors.sim_model import ActionMap, prepare_model
from actors.env_config import EnvConfig
from actors.vec_env import VecHumanoidEnv


@pytest.fixture(scope="module")
def env():
    return HumanoidEnv(EnvConfig())


# ------------------------------------------------------------------------------------ set-up

def test_sizes(env):
    amp = motions.AmpObservation(env.model, 2)
    assert env.action_size == 28 and amp.frame_size == 84
    assert env.observation_size == 84 + 2
    assert env.amp_obs_size == 2 * 84 == env.library.amp_obs_size
    layout = env.observation_layout
    assert layout["target"] == slice(84, 86) and layout["root_height"] == slice(0, 1)
    assert layout["key_body_positions"] == slice(69, 84)


def test_timestep_substeps_and_gains_follow_the_config():
    original = motions.load_model()
    kp0, kv0 = original.actuator_gainprm[:, 0].copy(), original.actuator_biasprm[:, 2].copy()
    cfg = EnvConfig(sim_hz=240, pd_kp_scale=0.5, pd_kd_scale=2.0)
    m = prepare_model(cfg, original)
    assert m.opt.timestep == pytest.approx(1 / 240) and cfg.substeps == 8
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 0.5 * kp0)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -0.5 * kp0)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], 2.0 * kv0)
    np.testing.assert_array_equal(original.actuator_gainprm[:, 0], kp0)  # the caller's model is untouched
    assert original.opt.timestep == pytest.approx(1 / 120)
    env = HumanoidEnv(cfg)
    env.reset(seed=0)
    env.step(np.zeros(env.action_size))
    assert env.data.time == pytest.approx(8 / 240)


def test_action_map_by_joint_name(env):
    m = env.model
    amap = ActionMap(m, action_scale=1.0)
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, size=amap.size)
    targets = amap.targets(a)
    for k, name in enumerate(amap.joint_names):
        lo, hi = m.joint(name).range
        assert targets[k] == pytest.approx((lo + hi) / 2 + (hi - lo) / 2 * a[k])
        assert m.actuator_trnid[amap.actuator_ids[k], 0] == m.joint(name).id
    np.testing.assert_allclose(amap.actions_for_targets(targets), a, atol=1e-12)
    np.testing.assert_allclose(amap.targets(np.full(amap.size, 7.0)), m.jnt_range[1:, 1])  # clipped to [-1, 1]
    assert amap.joint_names[:3] == ("abdomen_x", "abdomen_y", "abdomen_z")


def _reversed_actuator_model():
    import mujoco
    spec = mujoco.MjSpec.from_file(str(motions.MODEL_PATH))
    acts = [(a.name, a.target, a.gainprm[0], -a.biasprm[2]) for a in spec.actuators]
    for a in list(spec.actuators):
        spec.delete(a)
    for name, target, kp, kv in reversed(acts):
        act = spec.add_actuator(name=name, target=target, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv, inheritrange=1.0)
    return spec.compile()


def test_action_map_does_not_assume_actuator_order():
    """Reversing the MJCF's actuator order changes nothing an action does."""
    m = _reversed_actuator_model()
    amap = ActionMap(m)
    assert not amap.identity
    for k, name in enumerate(amap.joint_names):
        assert m.actuator(amap.actuator_ids[k]).name == name
    shipped, reordered = HumanoidEnv(EnvConfig()), HumanoidEnv(EnvConfig(), model=m)
    rng = np.random.default_rng(0)
    a_obs, _ = shipped.reset(seed=3)
    b_obs, _ = reordered.reset(seed=3)
    for _ in range(10):
        action = rng.uniform(-1, 1, size=shipped.action_size)
        a_obs, a_r, *_ = shipped.step(action)
        b_obs, b_r, *_ = reordered.step(action)
        np.testing.assert_array_equal(a_obs, b_obs)
        assert a_r == b_r


# ---------------------------------------------------------------------------------- stability

@pytest.mark.parametrize("substeps", [1, 4])
def test_control_step_equals_plain_mj_step_per_substep(substeps):
    """The engine's batched physics (mujoco.batch, substeps then the velocity stage) is bit-identical to
    one mj_step per substep on an MjData of its own with the PD targets as controls; its state rows are
    mj_getState(mjSTATE_INTEGRATION) and its contact flags those of MuJoCo's contact list."""
    import mujoco

    config = EnvConfig(sim_hz=30 * substeps, control_hz=30)
    venv = VecHumanoidEnv(config, 3, seed=1)
    venv.reset()
    b = venv.batch
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    row = np.empty(mujoco.mj_stateSize(b.model, spec))
    shadows = []
    for i in range(b.num_envs):
        shadow = mujoco.MjData(b.model)
        mujoco.mj_copyData(shadow, b.model, b.data(i))
        shadows.append(shadow)
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-1, 1, size=(3, venv.action_size))
        b.step(actions)
        targets = b.actions.targets(actions)
        for i, shadow in enumerate(shadows):
            shadow.ctrl[b.actions.actuator_ids] = targets[i]
            for _ in range(substeps):
                mujoco.mj_step(b.model, shadow)
            mujoco.mj_forward(b.model, shadow)  # kinematics and contacts of the new state
            np.testing.assert_array_equal(b.qpos[i], shadow.qpos)
            np.testing.assert_array_equal(b.qvel[i], shadow.qvel)
            np.testing.assert_array_equal(b.xpos[i], shadow.xpos)
            np.testing.assert_array_equal(b.xmat[i], shadow.xmat)
            mujoco.mj_getState(b.model, shadow, row, spec)
            np.testing.assert_array_equal(b.sims.state[i], row)
            assert b.contact_fall[i] == b.floor_contacts.of_data(shadow)


@pytest.mark.parametrize("config", [EnvConfig(), EnvConfig(fall_height=0.0, fall_on_contact=False)],
                         ids=["with-falls", "no-falls-full-episodes"])
def test_random_actions_stay_finite_and_bounded(config):
    """5,000 control steps of random actions (with resets) per config, 10,000 in all: no NaN, no explosion."""
    venv = VecHumanoidEnv(config, num_envs=8, seed=11)
    obs, info = venv.reset()
    rng = np.random.default_rng(0)
    max_qvel = max_pos = 0.0
    for _ in range(625):
        obs, r, term, trunc, info = venv.step(rng.uniform(-1, 1, size=(8, venv.action_size)))
        assert np.isfinite(obs).all() and np.isfinite(info["amp_obs"]).all() and np.isfinite(r).all()
        max_qvel = max(max_qvel, float(np.abs(venv.batch.qvel).max()))
        max_pos = max(max_pos, float(np.abs(venv.batch.qpos[:, :3]).max()))
    totals = venv.totals()
    assert totals["unstable"] == 0
    assert max_qvel < 100.0, max_qvel  # ~30 rad/s in practice
    assert max_pos < 20.0, max_pos
    assert int(venv.batch.sims.warning.sum()) == 0  # no MuJoCo warnings/resets
    if config.fall_on_contact:
        assert totals["falls"] > 0 and totals["truncations"] == 0
    else:
        assert totals["falls"] == 0 and totals["truncations"] >= 8  # 300-step episodes ran to the time limit


# ------------------------------------------------------------------------------ reference starts

def _lowest(env):
    return motions.lowest_geom_height(env.model, env.data)


@pytest.mark.parametrize("t", [0.0, 0.37, 0.81, 1.2])
def test_reference_state_init_matches_the_clip(env, t):
    obs, info = env.reset(seed=1, options={"default_pose": False, "clip_id": 0, "time": t})
    clip = env.library.clips[0]
    qpos, qvel = clip.sample(t)
    lift = env.data.qpos[2] - qpos[2]
    assert 0.0 <= lift < 0.05
    np.testing.assert_allclose(env.data.qpos[[0, 1]], qpos[[0, 1]], atol=1e-12)
    np.testing.assert_allclose(env.data.qpos[3:], qpos[3:], atol=1e-12)
    np.testing.assert_allclose(env.data.qvel, qvel, atol=1e-12)
    assert _lowest(env) >= env.config.reset_lift_margin - 1e-9  # nothing starts under the floor
    assert not info["default_pose"] and info["clip_time"] == t
    # The first AMP observation is the clip's own history (t - dt, t), with the same lift.
    demo = env.library.exact_amp_demos(np.array([0]), np.array([t]))[0]
    amp = info["amp_obs"]
    for k in range(2):
        frame, ref = amp[84 * k:84 * (k + 1)], demo[84 * k:84 * (k + 1)]
        assert frame[0] == pytest.approx(ref[0] + lift, abs=1e-5)
        np.testing.assert_allclose(frame[1:], ref[1:], atol=1e-4)
    assert np.abs(amp[:84] - amp[84:]).max() > 1e-3  # not a repeated frame


def test_a_fixed_reference_frame_is_never_replaced_by_the_default_pose():
    # With clip_id / time and no default_pose, every reset starts from that frame, also where the env's
    # own draw would have picked the default pose (default_pose_share of the resets).
    env = HumanoidEnv(EnvConfig(default_pose_share=0.5))
    draws_default = 0
    for seed in range(40):
        env.reset(seed=seed)
        draws_default += env.reset(seed=seed)[1]["default_pose"]
        for options in ({"clip_id": 0, "time": 0.4}, {"clip_id": 0}, {"time": 0.4}):
            obs, info = env.reset(seed=seed, options=options)
            assert not info["default_pose"], (seed, options)
            if "time" in options:
                assert info["clip_time"] == 0.4
                np.testing.assert_allclose(env.data.qpos[3:], env.library.clips[0].sample(0.4)[0][3:], atol=1e-12)
        assert env.reset(seed=seed, options={"clip_id": 0, "default_pose": True})[1]["default_pose"]
    assert 5 < draws_default < 35  # the seeds cover draws of both kinds


def test_reference_state_stays_up_under_reference_pd_targets(env):
    clip = env.library.clips[0]
    for t in (0.0, 0.5, 1.0):
        obs, info = env.reset(seed=2, options={"default_pose": False, "clip_id": 0, "time": t})
        for k in range(1, 11):
            ref, _ = clip.sample(t + k / 30)
            obs, r, term, trunc, info = env.step(env.action_for_targets(ref[7:]))
            assert not term and not trunc
            assert abs(env.data.qpos[2] - ref[2]) < 0.06


def test_gridded_random_starts_are_clip_frames(env):
    clip = env.library.clips[0]
    for seed in range(10):
        obs, info = env.reset(seed=seed, options={"default_pose": False})
        t = info["clip_time"]
        assert 0.0 <= t < clip.duration
        qpos, qvel = clip.sample(t)
        np.testing.assert_allclose(env.data.qpos[3:], qpos[3:], atol=1e-12)
        np.testing.assert_allclose(env.data.qvel, qvel, atol=1e-12)
        assert 0.0 <= env.data.qpos[2] - qpos[2] < 0.05


def test_default_pose_reset(env):
    headings = []
    for seed in range(4):
        obs, info = env.reset(seed=seed, options={"default_pose": True})
        assert info["default_pose"]
        assert _lowest(env) == pytest.approx(env.config.reset_lift_margin, abs=1e-9)  # feet on the floor
        np.testing.assert_array_equal(env.data.qpos[7:], 0.0)
        np.testing.assert_array_equal(info["amp_obs"][:84], info["amp_obs"][84:])  # repeated frame
        rot = env.data.xmat[1].reshape(3, 3)
        headings.append(np.arctan2(rot[1, 0], rot[0, 0]))
        hold = env.action_for_targets(np.zeros(env.action_size))
        for _ in range(5):
            obs, r, term, trunc, info = env.step(hold)
            assert not term
    assert np.ptp(headings) > 0.5  # the heading is randomised


def test_default_pose_share_is_respected():
    venv = VecHumanoidEnv(EnvConfig(default_pose_share=0.3), num_envs=400, seed=5)
    venv.reset()
    share = venv.batch.from_default_pose.mean()
    assert 0.22 < share < 0.38
    venv = VecHumanoidEnv(EnvConfig(default_pose_share=0.0), num_envs=50, seed=5)
    venv.reset()
    assert not venv.batch.from_default_pose.any()


# ----------------------------------------------------------------------------------- observation

def test_observation_is_amp_features_plus_target(env):
    amp = motions.AmpObservation(env.model, 2)
    obs, info = env.reset(seed=7)
    rng = np.random.default_rng(0)
    prev_frame = amp.frame_features(env.data)
    np.testing.assert_allclose(obs[:84], prev_frame, atol=1e-5)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, size=env.action_size))
        frame = amp.frame_features(env.data)  # the MjData's kinematics are those of the new state
        np.testing.assert_allclose(obs[:84], frame, atol=1e-5)
        np.testing.assert_allclose(info["amp_obs"], np.concatenate([prev_frame, frame]), atol=1e-5)
        assert obs.dtype == np.float32 and info["amp_obs"].dtype == np.float32
        prev_frame = frame


def test_every_start_state_is_clear_of_the_floor():
    """All precomputed starts (walk and run grids + default pose): lowest point at/above the margin; frames
    that were under it are lifted exactly onto it (run has frames up to ~7 cm under)."""
    import mujoco
    from actors.batch import HumanoidBatch
    b = HumanoidBatch(EnvConfig(motions=("walk", "run")), 1, seed=0)
    st, m = b.starts, b.model
    d = mujoco.MjData(m)
    margin = b.config.reset_lift_margin
    lifted = 0
    for e in range(st.qpos.shape[0]):
        d.qpos[:] = st.qpos[e]
        mujoco.mj_kinematics(m, d)
        low = motions.lowest_geom_height(m, d)
        assert low >= margin - 1e-9
        if st.clip_id[e] >= 0:
            ref, _ = b.library.state(st.clip_id[e], st.time[e])
            lift = st.qpos[e, 2] - ref[2]
            assert lift >= 0.0
            if lift > 0:
                lifted += 1
                assert low == pytest.approx(margin, abs=1e-9)
            np.testing.assert_allclose(st.history[e, 0, 0] - st.history[e, 1, 0],
                                       b.library.state(st.clip_id[e], st.time[e] - 1 / 30)[0][2] - ref[2], atol=1e-9)
    assert lifted > 50
