"""Vectorised quaternion and rotation helpers (numpy): products, matrices, Euler angles, slerp, heading.

Quaternions are ``(..., 4)`` arrays, scalar first (w, x, y, z), the MuJoCo convention. Every function
broadcasts over leading dimensions and never modifies its inputs.
"""
from __future__ import annotations

import numpy as np

#: Rotation taking DeepMimic's Y-up frame to MuJoCo's Z-up frame: +90 degrees about x.
Y_UP_TO_Z_UP = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) in the direction of q (q must be non-zero)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation by ``angle`` (radians) about the unit vector ``axis``."""
    axis = np.asarray(axis, dtype=float)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector(s) v (..., 3) by unit quaternion(s) q (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s) q."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def mat_to_euler_xyz(r: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ Euler angles (a, b, c) with R = Rx(a) Ry(b) Rz(c); b in [-pi/2, pi/2]."""
    r = np.asarray(r, dtype=float)
    a = np.arctan2(-r[..., 1, 2], r[..., 2, 2])
    b = np.arcsin(np.clip(r[..., 0, 2], -1.0, 1.0))
    c = np.arctan2(-r[..., 0, 1], r[..., 0, 0])
    return np.stack([a, b, c], axis=-1)


def quat_to_euler_xyz(q: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ Euler angles of unit quaternion(s) q (see mat_to_euler_xyz)."""
    return mat_to_euler_xyz(quat_to_mat(q))


def euler_xyz_to_quat(angles: np.ndarray) -> np.ndarray:
    """Quaternion of Rx(a) Ry(b) Rz(c) for angles (..., 3) = (a, b, c)."""
    angles = np.asarray(angles, dtype=float)
    qx = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), angles[..., 0])
    qy = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), angles[..., 1])
    qz = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), angles[..., 2])
    return quat_mul(quat_mul(qx, qy), qz)


def quat_slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation from q0 (w=0) to q1 (w=1) along the shorter arc; w has shape (...)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    w = np.asarray(w, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)  # q and -q are the same rotation: take the short way
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    k0 = np.where(near, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    k1 = np.where(near, w, np.sin(w * theta) / safe)
    return quat_normalize(k0 * q0 + k1 * q1)


def heading_angle(q: np.ndarray) -> np.ndarray:
    """Yaw (radians, about world +z) of the body x axis of Z-up orientation(s) q."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    # First column of the rotation matrix = the rotated x axis; its horizontal direction is the heading.
    return np.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def to_heading_frame(vec: np.ndarray, cos_heading, sin_heading, out: np.ndarray | None = None) -> np.ndarray:
    """World vectors (..., 2) or (..., 3) in the heading frame: turned by -heading about +z (z unchanged).

    ``cos_heading`` / ``sin_heading`` broadcast against ``vec[..., 0]``; ``out`` (the shape of ``vec``,
    may be a view, not overlapping ``vec``) receives the result if given.
    """
    vec = np.asarray(vec, dtype=float)
    if out is None:
        out = np.empty(vec.shape)
    x, y = vec[..., 0], vec[..., 1]
    out[..., 0] = cos_heading * x + sin_heading * y
    out[..., 1] = cos_heading * y - sin_heading * x
    if vec.shape[-1] == 3:
        out[..., 2] = vec[..., 2]
    return out


def yaw_quat(angle: np.ndarray) -> np.ndarray:
    """Rotation(s) by ``angle`` about world +z."""
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), angle)


def y_up_to_z_up_vec(v: np.ndarray) -> np.ndarray:
    """Map vector(s) from DeepMimic's Y-up frame to MuJoCo's Z-up frame: (x, y, z) -> (x, -z, y)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def y_up_to_z_up_quat(q: np.ndarray) -> np.ndarray:
    """Express rotation(s) q given in the Y-up frame in the Z-up frame: qc * q * qc^-1."""
    return quat_mul(quat_mul(Y_UP_TO_Z_UP, q), quat_conj(Y_UP_TO_Z_UP))
