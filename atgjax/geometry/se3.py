"""SE(3) helpers: quaternions (w, x, y, z, as MuJoCo), rotation matrices, poses.

A pose is a pair (pos (3,), quat (4,)) or a 4x4 matrix; points are transformed with `R @ p + t`.
These are the one place for frame math in atgjax.
"""

from __future__ import annotations

import jax.numpy as jnp


def quat_normalize(q: jnp.ndarray) -> jnp.ndarray:
    """Unit quaternion (..., 4)."""
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix (..., 3, 3) of a quaternion (..., 4) in (w, x, y, z) order."""
    q = quat_normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(m: jnp.ndarray) -> jnp.ndarray:
    """Quaternion (w, x, y, z) with w >= 0 of a rotation matrix (3, 3) (unbatched; vmap for batches)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    cands = jnp.stack(
        [
            jnp.array([1 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]),
            jnp.array([m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]]),
            jnp.array([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]]),
            jnp.array([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2]]),
        ]
    )
    diag = jnp.array([1 + tr, 1 + m[0, 0] - m[1, 1] - m[2, 2], 1 - m[0, 0] + m[1, 1] - m[2, 2], 1 - m[0, 0] - m[1, 1] + m[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product a * b of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: jnp.ndarray) -> jnp.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def axis_angle_to_quat(axis: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Quaternion of a rotation by `angle` (radians) about unit `axis` (3,)."""
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], -1)


def rot_z(theta: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix (..., 3, 3) about the z axis by `theta` radians."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, zero], -1), jnp.stack([s, c, zero], -1), jnp.stack([zero, zero, one], -1)], -2
    )


def pose_matrix(pos: jnp.ndarray, rot: jnp.ndarray) -> jnp.ndarray:
    """4x4 homogeneous matrix from a position (3,) and a rotation matrix (3, 3)."""
    top = jnp.concatenate([rot, pos[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], top.dtype)], axis=0)


def pose_inverse(pos: jnp.ndarray, rot: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Inverse of the pose (pos, rot): returns (pos', rot') with rot' = rot^T, pos' = -rot^T pos."""
    rot_t = jnp.swapaxes(rot, -1, -2)
    return -(rot_t @ pos[..., None])[..., 0], rot_t


def transform_points(points: jnp.ndarray, pos: jnp.ndarray, rot: jnp.ndarray) -> jnp.ndarray:
    """Apply the pose (pos (3,), rot (3, 3)) to points (..., 3): rot @ p + pos."""
    return points @ jnp.swapaxes(rot, -1, -2) + _lift(pos, points)


def camera_to_world(points_cam: jnp.ndarray, cam_pos: jnp.ndarray, cam_rot: jnp.ndarray) -> jnp.ndarray:
    """Camera-frame points (..., 3) to the world frame, with the camera's world pose (MuJoCo cam_xpos, cam_xmat)."""
    return transform_points(points_cam, cam_pos, cam_rot)


def world_to_camera(points_world: jnp.ndarray, cam_pos: jnp.ndarray, cam_rot: jnp.ndarray) -> jnp.ndarray:
    """World-frame points (..., 3) to the camera frame (inverse of `camera_to_world`)."""
    return (points_world - _lift(cam_pos, points_world)) @ cam_rot


def _lift(vec: jnp.ndarray, like: jnp.ndarray) -> jnp.ndarray:
    """Reshape a (3,) vector to broadcast explicitly against (..., 3) points (rank promotion stays strict)."""
    vec = jnp.asarray(vec)
    return vec.reshape((1,) * (jnp.ndim(like) - vec.ndim) + vec.shape)
