"""The AMP observation: one definition, same numbers from a clip state and from a simulated MjData."""
import math

import mujoco
import numpy as np
import pytest

from motions import (CLIP_NAMES, KEY_BODIES, AmpObservation, MotionLibrary, compute_amp_features,
                     load_clip, load_model)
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
