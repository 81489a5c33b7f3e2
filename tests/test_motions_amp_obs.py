"""The AMP observation: one definition, same numbers from a clip state and from a simulated MjData."""
import math

import mujoco
import numpy as np
import pytest

from motions import (CLIP_NAMES, KEY_BODIES, AmpObservation, MotionLibrary, compute_amp_features,
                     load_clip, load_model)
from motions.amp_obs import features_from_kinematics, root_heading
from motions.rotations import quat_from_axis_angle, quat_mul, quat_rotate, quat_to_mat, yaw_quat


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def amp(model):
    return AmpObservation(model, num_frames=2)


@pytest.fixture(scope="module")
def walk(model):
    return load_clip("walk", model)


def test_sizes_and_layout(amp):
    assert amp.frame_size == 84 and amp.size == 168 and amp.num_frames == 2
    widths = {name: s.stop - s.start for name, s in amp.layout.items()}
    assert widths == {"root_height": 1, "root_rotation": 6, "root_linear_velocity": 3,
                      "root_angular_velocity": 3, "joint_positions": 28, "joint_velocities": 28,
                      "key_body_positions": 15}
    assert AmpObservation(amp.model, num_frames=3).size == 252


def test_clip_state_and_simulated_state_give_identical_features(model, amp):
    lib = MotionLibrary(list(CLIP_NAMES), model=model)
    rng = np.random.default_rng(3)
    clip_ids, times = lib.sample_times(rng, 20)
    qpos, qvel = lib.states(clip_ids, times)
    from_clip = compute_amp_features(model, qpos, qvel)
    sim = mujoco.MjData(model)
    for i in range(len(times)):
        # Leave the simulation somewhere else first, so stale MjData fields would show.
        sim.qpos[:], sim.qvel[:] = lib.state((clip_ids[i] + 1) % 3, 0.1)
        for _ in range(3):
            mujoco.mj_step(model, sim)
        sim.qpos[:] = qpos[i]
        sim.qvel[:] = qvel[i]
        mujoco.mj_forward(model, sim)
        np.testing.assert_array_equal(amp.frame_features(sim), from_clip[i])


def test_features_from_simulation_rollout_are_consistent(model, amp, walk):
    """After real mj_step calls, frame_features(data) equals the batch function on the logged state."""
    sim = mujoco.MjData(model)
    sim.qpos[:], sim.qvel[:] = walk.sample(0.3)
    logged_q, logged_v, live = [], [], []
    for _ in range(5):
        mujoco.mj_step(model, sim)
        mujoco.mj_kinematics(model, sim)
        logged_q.append(sim.qpos.copy())
        logged_v.append(sim.qvel.copy())
        live.append(amp.frame_features(sim))
    np.testing.assert_array_equal(np.array(live), amp.features_batch(np.array(logged_q), np.array(logged_v)))


def _reference_features(root_pos, root_rot, qpos, qvel, key_pos):
    """The straightforward definition (motions' implementation before the fast one), as a slow reference."""
    hx, hy = root_rot[:, 0, 0], root_rot[:, 1, 0]
    norm = np.hypot(hx, hy)
    degenerate = norm < 1e-9
    safe = np.where(degenerate, 1.0, norm)
    c, s = np.where(degenerate, 1.0, hx / safe), np.where(degenerate, 0.0, hy / safe)

    def to_heading(v):
        shape = (-1,) + (1,) * (v.ndim - 2)
        cc, ss = c.reshape(shape), s.reshape(shape)
        return np.stack([cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1], v[..., 2]], axis=-1)

    w = qvel[:, 3:6]
    w_world = root_rot[:, :, 0] * w[:, 0:1] + root_rot[:, :, 1] * w[:, 1:2] + root_rot[:, :, 2] * w[:, 2:3]
    key_rel = to_heading(key_pos - root_pos[:, None, :]).reshape(len(root_pos), -1)
    return np.concatenate([root_pos[:, 2:3], to_heading(root_rot[:, :, 0]), to_heading(root_rot[:, :, 2]),
                           to_heading(qvel[:, 0:3]), to_heading(w_world), qpos[:, 7:], qvel[:, 6:], key_rel],
                          axis=1), c, s


def _random_kinematics(rng, n, degenerate=False, nq=35, nv=34, k=5):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    rot = np.array([quat_to_mat(qi) for qi in q]).reshape(n, 3, 3)
    if degenerate:  # root x axis straight up / straight down: heading undefined
        rot[0] = [[0, 0, -1], [0, 1, 0], [1, 0, 0]]
        if n > 2:
            rot[2] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    return (rng.normal(size=(n, 3)), rot, rng.normal(size=(n, nq)), rng.normal(size=(n, nv)),
            rng.normal(size=(n, k, 3)))


@pytest.mark.parametrize("n, degenerate", [(1, False), (16, False), (7, True), (1, True)])
def test_features_from_kinematics_bit_identical_to_reference_and_per_state(n, degenerate):
    args = _random_kinematics(np.random.default_rng(n), n, degenerate)
    ref, ref_c, ref_s = _reference_features(*args)
    got = features_from_kinematics(*args)
    assert got.shape == (n, 84) and got.dtype == np.float64
    np.testing.assert_array_equal(got, ref)
    for i in range(n):  # one state at a time = the batch, bit for bit
        np.testing.assert_array_equal(features_from_kinematics(*(a[i:i + 1] for a in args))[0], got[i])
    if degenerate:
        assert ref_c[0] == 1.0 and ref_s[0] == 0.0  # heading 0 where the x axis is vertical
    # In place into a strided view (e.g. the last slot of a frame history), with the heading returned.
    history = np.full((n, 3, 84), np.nan)
    out, c, s = features_from_kinematics(*args, out=history[:, -1], return_heading=True)
    assert np.shares_memory(out, history)
    np.testing.assert_array_equal(history[:, -1], ref)
    assert np.isnan(history[:, :-1]).all()
    np.testing.assert_array_equal(c, ref_c)
    np.testing.assert_array_equal(s, ref_s)


def test_features_from_kinematics_general_shapes():
    """Joint positions and velocities of different widths (e.g. ball joints), other key-body counts, no states."""
    args = _random_kinematics(np.random.default_rng(5), 4, nq=7 + 8, nv=6 + 6, k=2)
    np.testing.assert_array_equal(features_from_kinematics(*args), _reference_features(*args)[0])
    empty = _random_kinematics(np.random.default_rng(5), 0)
    assert features_from_kinematics(*empty).shape == (0, 84)
    with pytest.raises(ValueError):
        features_from_kinematics(*_random_kinematics(np.random.default_rng(5), 3), out=np.empty((3, 83)))


def test_features_from_kinematics_nan_state_stays_nan():
    args = _random_kinematics(np.random.default_rng(6), 3)
    args[1][1] = np.nan
    got = features_from_kinematics(*args)
    np.testing.assert_array_equal(got, _reference_features(*args)[0])  # NaN positions compare equal
    assert np.isnan(got[1, 1:7]).all() and np.isfinite(got[[0, 2]]).all()  # no silent heading 0


@pytest.mark.parametrize("degenerate", [False, True])
def test_root_heading_is_the_angle_of_the_features_heading(degenerate):
    """The scalar heading (the env's resets) and the features' cos/sin heading follow one rule."""
    args = _random_kinematics(np.random.default_rng(9), 8, degenerate)
    _, c, s = features_from_kinematics(*args, return_heading=True)
    for i in range(8):
        heading = root_heading(args[1][i].reshape(9))
        assert isinstance(heading, float)
        assert heading == pytest.approx(math.atan2(s[i], c[i]), abs=1e-12)
    if degenerate:
        assert root_heading(args[1][0].reshape(9)) == 0.0 and root_heading(args[1][2].reshape(9)) == 0.0


def _yaw_and_shift(qpos, qvel, yaw, shift):
    """The same state turned by ``yaw`` about world z and moved horizontally by ``shift``."""
    q, v = qpos.copy(), qvel.copy()
    turn = yaw_quat(np.array(yaw))
    q[:3] = quat_rotate(turn, qpos[:3]) + np.array([shift[0], shift[1], 0.0])
    q[3:7] = quat_mul(turn, qpos[3:7])
    v[:3] = quat_rotate(turn, qvel[:3])  # world-frame linear velocity turns; body-frame angular does not
    return q, v


def test_features_ignore_heading_and_horizontal_position(model, amp, walk):
    qpos, qvel = walk.sample_batch(np.linspace(0, walk.duration, 13))
    base = amp.features_batch(qpos, qvel)
    for yaw, shift in [(0.7, (3.0, -2.0)), (-2.9, (-10.0, 4.0)), (math.pi, (0.0, 0.0))]:
        moved = [_yaw_and_shift(q, v, yaw, shift) for q, v in zip(qpos, qvel)]
        got = amp.features_batch(np.array([m[0] for m in moved]), np.array([m[1] for m in moved]))
        np.testing.assert_allclose(got, base, atol=1e-10)


def test_features_change_with_tilt_and_height(model, amp, walk):
    qpos, qvel = walk.sample(0.2)
    base = amp.features_batch(qpos, qvel)[0]
    tilted = qpos.copy()
    tilted[3:7] = quat_mul(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array(0.3)), qpos[3:7])
    assert np.abs(amp.features_batch(tilted, qvel)[0][amp.layout["root_rotation"]]
                  - base[amp.layout["root_rotation"]]).max() > 0.05
    raised = qpos.copy()
    raised[2] += 0.1
    assert amp.features_batch(raised, qvel)[0][0] == pytest.approx(base[0] + 0.1)


def test_feature_values(model, amp, walk):
    qpos, qvel = walk.sample(0.5)
    f = amp.features_batch(qpos, qvel)[0]
    assert f[0] == pytest.approx(qpos[2])
    np.testing.assert_array_equal(f[amp.layout["joint_positions"]], qpos[7:])
    np.testing.assert_array_equal(f[amp.layout["joint_velocities"]], qvel[6:])
    # Independent heading frame: yaw of the root x axis, undone by a rotation matrix.
    rot = quat_to_mat(qpos[3:7] / np.linalg.norm(qpos[3:7]))
    heading = math.atan2(rot[1, 0], rot[0, 0])
    undo = quat_to_mat(yaw_quat(np.array(-heading)))
    local = undo @ rot
    np.testing.assert_allclose(f[amp.layout["root_rotation"]], np.concatenate([local[:, 0], local[:, 2]]),
                               atol=1e-12)
    assert abs(f[amp.layout["root_rotation"]][1]) < 1e-12  # no heading left in the x axis
    np.testing.assert_allclose(f[amp.layout["root_linear_velocity"]], undo @ qvel[:3], atol=1e-12)
    np.testing.assert_allclose(f[amp.layout["root_angular_velocity"]], undo @ rot @ qvel[3:6], atol=1e-12)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    root = data.xpos[model.body("pelvis").id]
    keys = np.concatenate([undo @ (data.xpos[model.body(b).id] - root) for b in KEY_BODIES])
    np.testing.assert_allclose(f[amp.layout["key_body_positions"]], keys, atol=1e-12)


def test_root_angular_velocity_uses_body_frame_qvel(model, amp, walk):
    """A root spinning about world z at 1 rad/s reads (0, 0, 1) whatever its tilt."""
    qpos, _ = walk.sample(0.1)
    qpos[3:7] = quat_mul(quat_from_axis_angle(np.array([0.6, 0.8, 0.0]), np.array(0.4)), qpos[3:7])
    qvel = np.zeros(model.nv)
    rot = quat_to_mat(qpos[3:7])
    qvel[3:6] = rot.T @ np.array([0.0, 0.0, 1.0])  # free-joint angular velocity is in the body frame
    f = amp.features_batch(qpos, qvel)[0]
    np.testing.assert_allclose(f[amp.layout["root_angular_velocity"]], [0.0, 0.0, 1.0], atol=1e-12)


def test_walk_moves_forward_in_heading_frame(amp, walk):
    qpos, qvel = walk.sample_batch(np.linspace(0, walk.duration, 200, endpoint=False))
    vel = amp.features_batch(qpos, qvel)[:, amp.layout["root_linear_velocity"]]
    assert vel[:, 0].mean() == pytest.approx(walk.speed, rel=0.05)
    assert abs(vel[:, 1].mean()) < 0.1


def test_stacking_helpers(amp):
    a, b, c = (np.full(84, v) for v in (1.0, 2.0, 3.0))
    history = amp.new_history(a)
    assert history.shape == (2, 84)
    history = amp.push(history, b)
    np.testing.assert_array_equal(amp.stack(history), np.concatenate([a, b]))  # oldest first
    history = amp.push(history, c)
    np.testing.assert_array_equal(amp.stack(history), np.concatenate([b, c]))
    assert amp.stack(np.zeros((5, 2, 84))).shape == (5, 168)
    with pytest.raises(ValueError):
        amp.stack(np.zeros((3, 84)))


def test_excluded_joints_leave_exactly_their_columns_out_on_both_sides():
    from actors.env_config import EnvConfig
    from actors.vec_env import VecHumanoidEnv

    neck = ("neck_x", "neck_y", "neck_z")
    model = load_model()
    full, part = AmpObservation(model, 2), AmpObservation(model, 2, neck)
    assert part.size == full.size - 2 * 2 * len(neck)
    dropped = sorted(set(range(full.frame_size)) - set(part.kept_columns.tolist()))
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, model.njnt)]
    jp, jv = full.layout["joint_positions"].start, full.layout["joint_velocities"].start
    assert dropped == sorted([jp + names.index(n) for n in neck] + [jv + names.index(n) for n in neck])
    frames = np.random.default_rng(0).normal(size=(3, 2, full.frame_size))
    np.testing.assert_array_equal(part.stack(frames), frames[..., part.kept_columns].reshape(3, -1))

    # The env's policy samples and the library's demonstrations are cut the same way.
    lib_full = MotionLibrary(["walk"], model=model)
    lib_part = MotionLibrary(["walk"], model=model, amp_excluded_joints=neck)
    ids, times = np.zeros(4, dtype=np.int64), np.array([0.0, 0.3, 0.61, 1.1])
    np.testing.assert_array_equal(lib_part.amp_demos(ids, times),
                                  lib_full.amp_demos(ids, times).reshape(4, 2, -1)[..., part.kept_columns].reshape(4, -1))
    env = VecHumanoidEnv(EnvConfig(amp_excluded_joints=neck), num_envs=3, seed=1)
    env_full = VecHumanoidEnv(EnvConfig(), num_envs=3, seed=1)
    (obs, info), (obs_full, info_full) = env.reset(seed=1), env_full.reset(seed=1)
    np.testing.assert_array_equal(obs, obs_full)  # the policy still sees every joint
    np.testing.assert_array_equal(info["amp_obs"], info_full["amp_obs"].reshape(3, 2, -1)[..., part.kept_columns].reshape(3, -1))
    with pytest.raises(ValueError, match="not a hinge joint"):
        AmpObservation(model, 2, ("root",))
    with pytest.raises(ValueError, match="amp_excluded_joints"):
        EnvConfig(amp_excluded_joints=("neck_x", ""))
