"""Quaternion helpers checked against MuJoCo's own quaternion routines."""
import mujoco
import numpy as np

from motions import rotations as rot


def _random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_mul_rotate_and_matrix_agree_with_mujoco():
    a, b = _random_quats(20, 1), _random_quats(20, 2)
    v = np.random.default_rng(3).normal(size=(20, 3))
    prod = rot.quat_mul(a, b)
    mats = rot.quat_to_mat(a)
    for i in range(20):
        expected, mat, vec = np.zeros(4), np.zeros(9), np.zeros(3)
        mujoco.mju_mulQuat(expected, a[i], b[i])
        mujoco.mju_quat2Mat(mat, a[i])
        mujoco.mju_rotVecQuat(vec, v[i], a[i])
        np.testing.assert_allclose(prod[i], expected, atol=1e-12)
        np.testing.assert_allclose(mats[i], mat.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(rot.quat_rotate(a[i], v[i]), vec, atol=1e-12)


def test_euler_xyz_round_trip():
    angles = np.random.default_rng(4).uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3))
    q = rot.euler_xyz_to_quat(angles)
    np.testing.assert_allclose(rot.quat_to_euler_xyz(q), angles, atol=1e-9)
    # Rx(a) Ry(b) Rz(c) is the product of the three single-axis rotations in that order.
    rx = rot.quat_to_mat(rot.quat_from_axis_angle(np.array([1.0, 0, 0]), angles[:, 0]))
    ry = rot.quat_to_mat(rot.quat_from_axis_angle(np.array([0, 1.0, 0]), angles[:, 1]))
    rz = rot.quat_to_mat(rot.quat_from_axis_angle(np.array([0, 0, 1.0]), angles[:, 2]))
    np.testing.assert_allclose(rot.quat_to_mat(q), rx @ ry @ rz, atol=1e-12)


def test_slerp_endpoints_sign_and_midpoint():
    a, b = _random_quats(10, 5), _random_quats(10, 6)
    np.testing.assert_allclose(rot.quat_slerp(a, b, np.zeros(10)), a, atol=1e-12)
    end = rot.quat_slerp(a, b, np.ones(10))
    np.testing.assert_allclose(np.abs(np.sum(end * b, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.quat_slerp(a, -b, np.full(10, 0.3)), rot.quat_slerp(a, b, np.full(10, 0.3)),
                               atol=1e-12)
    np.testing.assert_allclose(rot.quat_slerp(a, a, np.full(10, 0.5)), a, atol=1e-12)


def test_y_up_to_z_up():
    np.testing.assert_allclose(rot.y_up_to_z_up_vec(np.array([1.0, 2.0, 3.0])), [1.0, -3.0, 2.0])
    q = _random_quats(5, 7)
    v = np.random.default_rng(8).normal(size=(5, 3))
    # Rotating then converting equals converting then rotating with the converted quaternion.
    np.testing.assert_allclose(rot.y_up_to_z_up_vec(rot.quat_rotate(q, v)),
                               rot.quat_rotate(rot.y_up_to_z_up_quat(q), rot.y_up_to_z_up_vec(v)), atol=1e-12)
    yaw = rot.heading_angle(rot.yaw_quat(np.array([0.3, -2.0, 3.0])))
    np.testing.assert_allclose(yaw, [0.3, -2.0, 3.0], atol=1e-12)


def test_to_heading_frame_undoes_the_heading():
    heading = np.random.default_rng(9).uniform(-np.pi, np.pi, size=6)
    v = np.random.default_rng(10).normal(size=(6, 3))
    turned = rot.quat_rotate(rot.yaw_quat(heading), v)  # v seen from a frame turned by the heading
    c, s = np.cos(heading), np.sin(heading)
    np.testing.assert_allclose(rot.to_heading_frame(turned, c, s), v, atol=1e-12)
    np.testing.assert_allclose(rot.to_heading_frame(turned[:, :2], c, s), v[:, :2], atol=1e-12)
    out = np.full((6, 2, 3), np.nan)
    result = rot.to_heading_frame(turned, c, s, out=out[:, 1])
    assert np.shares_memory(result, out) and np.isnan(out[:, 0]).all()
    np.testing.assert_array_equal(out[:, 1], rot.to_heading_frame(turned, c, s))
