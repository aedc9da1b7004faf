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


# ----------------------------------------------------------------------------------- rotations and screws

_SMALL = 1e-6  # below this angle (radians) the closed forms switch to their Taylor series (no 0 / 0)


def _safe_norm(x: jnp.ndarray) -> jnp.ndarray:
    """|x| of a (3,) vector with a finite gradient at 0 (jnp.linalg.norm's is NaN there)."""
    sq = jnp.sum(jnp.square(x))
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _skew(w: jnp.ndarray) -> jnp.ndarray:
    """(3, 3) cross-product matrix [w]× of w (3,): [w]× p = w × p."""
    z = jnp.zeros((), w.dtype)
    return jnp.stack([jnp.stack([z, -w[2], w[1]]), jnp.stack([w[2], z, -w[0]]), jnp.stack([-w[1], w[0], z])])


def quat_to_rotvec(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation vector (3,) = angle · axis (radians, angle in [0, π]) of a quaternion (4,) (w, x, y, z).

    The SO(3) logarithm, computed from the quaternion (stable at 0 and π): θ = 2 atan2(|v|, |w|).
    """
    q = quat_normalize(q)
    q = jnp.where(q[0] < 0, -q, q)  # q and -q are one rotation: take the angle in [0, π]
    w, v = q[0], q[1:]
    n = _safe_norm(v)
    small = n < _SMALL
    # 2 atan2(n, w) / n, and its limit 2 / w (1 - n² / (3 w²)) as n -> 0
    series = 2.0 / w * (1.0 - n * n / (3.0 * w * w))
    ratio = jnp.where(small, series, 2.0 * jnp.arctan2(n, w) / jnp.where(small, 1.0, n))
    return ratio * v


def rotvec_to_quat(w: jnp.ndarray) -> jnp.ndarray:
    """Quaternion (4,) of a rotation vector (3,) = angle · axis (the SO(3) exponential)."""
    theta = _safe_norm(w)
    small = theta < _SMALL
    half_sinc = jnp.where(small, 0.5 - theta * theta / 48.0, jnp.sin(0.5 * theta) / jnp.where(small, 1.0, theta))
    return jnp.concatenate([jnp.cos(0.5 * theta)[None], half_sinc * w])


def quat_angle(q: jnp.ndarray) -> jnp.ndarray:
    """() rotation angle in [0, π] of a quaternion (4,), radians."""
    q = quat_normalize(q)
    return 2.0 * jnp.arctan2(_safe_norm(q[1:]), jnp.abs(q[0]))


def _v_coeffs(theta):
    """(1 - cos θ) / θ², (θ - sin θ) / θ³ and their series near 0 (the SE(3) left Jacobian's coefficients)."""
    small = theta < 1e-3
    t = jnp.where(small, 1.0, theta)
    a = jnp.where(small, 0.5 - theta**2 / 24.0, (1.0 - jnp.cos(t)) / (t * t))
    b = jnp.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - jnp.sin(t)) / (t**3))
    return a, b


def se3_exp(twist: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The pose (rot (3, 3), pos (3,)) of a twist (6,) = (v, ω) (the SE(3) exponential).

    ω (rad) is the rotation vector; v (metres) the translational part: pos = V v with
    V = I + (1 - cos θ)/θ² [ω]× + (θ - sin θ)/θ³ [ω]×², θ = |ω|. exp(s · log T) for s in [0, 1] is the
    screw motion from the identity to T: a rotation about one fixed axis combined with a translation along it.
    """
    v, w = twist[:3], twist[3:]
    theta = _safe_norm(w)
    a, b = _v_coeffs(theta)
    k = _skew(w)
    vmat = jnp.eye(3, dtype=twist.dtype) + a * k + b * (k @ k)
    return quat_to_mat(rotvec_to_quat(w)), vmat @ v


def se3_log(rot: jnp.ndarray, pos: jnp.ndarray) -> jnp.ndarray:
    """The twist (6,) = (v, ω) of a pose (rot (3, 3), pos (3,)) (the SE(3) logarithm; inverse of `se3_exp`).

    ω = log(rot) (rotation vector, angle < π); v = V⁻¹ pos with
    V⁻¹ = I - ½ [ω]× + (1/θ²) (1 - θ sin θ / (2 (1 - cos θ))) [ω]×² (series 1/12 + θ²/720 near 0).
    """
    w = quat_to_rotvec(mat_to_quat(rot))
    theta = _safe_norm(w)
    small = theta < 1e-3
    t = jnp.where(small, 1.0, theta)
    c = jnp.where(small, 1.0 / 12.0 + theta**2 / 720.0, (1.0 - t * jnp.sin(t) / (2.0 * (1.0 - jnp.cos(t)))) / (t * t))
    k = _skew(w)
    vinv = jnp.eye(3, dtype=rot.dtype) - 0.5 * k + c * (k @ k)
    return jnp.concatenate([vinv @ pos, w])


def euler_xyz_to_mat(angles: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix (3, 3) R = Rx(a) · Ry(b) · Rz(c) of angles (3,) = (a, b, c) radians: the order of the
    floating hands' palm hinges rx, ry, rz (`atgjax.sim.scenes`; MuJoCo composes a body's joints in order)."""
    a, b, c = angles[0], angles[1], angles[2]
    ca, sa, cb, sb, cc, sc = jnp.cos(a), jnp.sin(a), jnp.cos(b), jnp.sin(b), jnp.cos(c), jnp.sin(c)
    return jnp.stack([
        jnp.stack([cb * cc, -cb * sc, sb]),
        jnp.stack([ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb]),
        jnp.stack([sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb]),
    ])


def mat_to_euler_xyz(rot: jnp.ndarray, ref: jnp.ndarray | None = None) -> jnp.ndarray:
    """Angles (3,) = (a, b, c) with R = Rx(a) · Ry(b) · Rz(c) (inverse of `euler_xyz_to_mat`; b in [-π/2, π/2]).

    From R's entries: sin b = R02, tan a = -R12 / R22, tan c = -R01 / R00, a and c in (-π, π]. At the gimbal lock
    (|b| = π/2 within 1e-4 rad) only c + sin(b) a = atan2(R10, R11) is determined: c is then `ref`'s (angles of a
    nearby rotation, e.g. the current joint targets; 0 without one) and a follows.
    """
    sb = jnp.clip(rot[0, 2], -1.0, 1.0)
    cb = jnp.sqrt(jnp.square(rot[0, 0]) + jnp.square(rot[0, 1]))
    lock = cb < 1e-4
    b = jnp.arctan2(sb, cb)
    c_ref = jnp.zeros((), rot.dtype) if ref is None else ref[2]
    sign = jnp.where(sb >= 0, 1.0, -1.0)
    a_lock = sign * (jnp.arctan2(rot[1, 0], rot[1, 1]) - c_ref)
    a = jnp.where(lock, a_lock, jnp.arctan2(-rot[1, 2], rot[2, 2]))
    c = jnp.where(lock, c_ref, jnp.arctan2(-rot[0, 1], rot[0, 0]))
    return jnp.stack([a, b, c])


def wrap_near(angles: jnp.ndarray, ref: jnp.ndarray) -> jnp.ndarray:
    """`angles` shifted by multiples of 2π to lie within π of `ref` (same shape): continuous joint targets."""
    return ref + jnp.mod(angles - ref + jnp.pi, 2.0 * jnp.pi) - jnp.pi
