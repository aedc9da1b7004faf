"""Visual servoing with a visuomotor Jacobian learned online by Broyden's rank-one update (002 §2).

The servo needs no predefined features and no inverse kinematics: its observation is a vector y of image-plane
feature locations (u, v, pixels) and orientations (angles in the image, radians) of whatever keypoints the
current observation and the target aspect share, and its control is the hand's actuator configuration q (the
floating hand's x, y, z slide targets in metres and rx, ry, rz hinge targets in radians). The visuomotor
Jacobian J = ∂y/∂q (F, D) is estimated online from the executed moves with Broyden's ("good") rank-one update

    J ← J + (Δy − J Δq) Δqᵀ / (Δqᵀ Δq)                                   (Broyden 1965; 002 §2)

and each step descends the image error e = W (y − y*) (angles wrapped to (−π, π]) by damped least squares

    Δq = −gain · (Jᵀ W² J + λ² I)⁻¹ Jᵀ W e,   scaled down so that |Δq_d| ≤ max_step_d.

All functions take one world's arrays (vmap them over worlds); they are pure and jit-able.

Beyond the papers: `exact_jacobian` differentiates the same features through MJX kinematics and the pinhole
projection with `jax.jacfwd`, the analytic alternative to Broyden's estimate.

    y, w, is_angle = image_features(points_world, axis_pairs, cam_pos, cam_rot, camera)
    dq, err = servo_step(J, y, y_target, w, is_angle, gain=0.5, damping=1.0, max_step=...)
    ... execute q + dq, observe y_new ...
    J = broyden_update(J, q_new - q, feature_delta(y_new, y, is_angle))
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from atgjax.geometry import se3
from atgjax.geometry.camera import Camera, project_points


def wrap_angle(a):
    """Angles wrapped to (−π, π] (radians, any shape)."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def feature_delta(y_new, y_old, is_angle):
    """(F,) y_new − y_old with the angle components wrapped to (−π, π] (pixels / radians)."""
    d = y_new - y_old
    return jnp.where(is_angle, wrap_angle(d), d)


def broyden_update(jac, dq, dy, min_step: float = 1e-7):
    """Broyden's rank-one update of a visuomotor Jacobian estimate (002 §2).

    J_new = J + (dy − J dq) dqᵀ / (dqᵀ dq): the smallest change (Frobenius) of J that explains the observed
    feature change dy of the executed actuator change dq (the secant condition J_new dq = dy).

    Args:
      jac: (F, D) current estimate ∂y/∂q (pixels or radians per actuator unit).
      dq: (D,) executed change of the actuator configuration (metres / radians).
      dy: (F,) observed feature change (`feature_delta`), pixels / radians.
      min_step: a move shorter than this (|dq|, actuator units) leaves J unchanged (no information, and the
        division would amplify noise).

    Returns:
      (F, D) updated estimate.
    """
    jac, dq, dy = jnp.asarray(jac), jnp.asarray(dq), jnp.asarray(dy)
    denom = jnp.dot(dq, dq)
    ok = denom > min_step ** 2
    upd = jnp.outer(dy - jac @ dq, dq) / jnp.where(ok, denom, 1.0)
    return jnp.where(ok, jac + upd, jac)


def feature_error(y, y_target, weight, is_angle):
    """(F,) weighted image error W (y − y*) (angles wrapped); weight 0 drops a feature (unseen / unmatched)."""
    return weight * feature_delta(y, y_target, is_angle)


def servo_step(jac, y, y_target, weight, is_angle, gain=0.5, damping=1.0, max_step=None):
    """One visual-servoing step: the actuator change that descends the image error (002 §2, Fig. 2).

    Damped least squares on the linearisation y(q + Δq) ≈ y + J Δq:
    Δq = −gain (Jᵀ W² J + λ² I)⁻¹ Jᵀ W e with e = W (y − y*); λ (`damping`) keeps the step finite where J is
    singular (e.g. the wrist's gimbal lock) or badly estimated.

    Args:
      jac: (F, D) visuomotor Jacobian (Broyden's estimate or `exact_jacobian`).
      y, y_target: (F,) current and target features (pixels; radians where is_angle).
      weight: (F,) ≥ 0 per feature (0 = not observed or not matched); scales pixels and radians to a common
        unit (e.g. radians × 20 px/rad).
      is_angle: (F,) bool the component is an orientation (wrapped).
      gain: fraction of the Gauss-Newton step taken.
      damping: λ, in the weighted feature unit (pixels) per actuator unit.
      max_step: (D,) largest |Δq_d| per actuator (metres / radians); the whole step is scaled down to respect
        it (its direction kept). None = unbounded.

    Returns:
      (dq (D,), error (): RMS of the weighted error over the features with weight > 0).
    """
    e = feature_error(y, y_target, weight, is_angle)
    jw = weight[:, None] * jac
    d = jac.shape[1]
    a = jw.T @ jw + jnp.asarray(damping, jnp.float32) ** 2 * jnp.eye(d, dtype=jw.dtype)
    dq = -gain * jnp.linalg.solve(a, jw.T @ e)
    if max_step is not None:
        ratio = jnp.max(jnp.abs(dq) / jnp.asarray(max_step, dq.dtype))
        dq = dq / jnp.maximum(ratio, 1.0)
    n = jnp.maximum(jnp.sum(weight > 0), 1)
    return dq, jnp.sqrt(jnp.sum(e ** 2) / n)


def image_features(points_world, axis_pairs, cam_pos, cam_rot, camera: Camera, with_depth: bool = False):
    """Image-plane feature locations and orientations of K keypoints seen by a fixed camera.

    Args:
      points_world: (K, 3) keypoints, world frame, metres.
      axis_pairs: tuple of (a, b) keypoint index pairs (static): each gives one orientation feature, the image
        angle atan2(v_b − v_a, u_b − u_a) of the segment a → b (radians; u right, v down).
      cam_pos: (3,), cam_rot: (3, 3) camera-to-world pose (MuJoCo camera frame); camera: intrinsics.
      with_depth: also each keypoint's depth along the optical axis (metres; an RGB-D camera's), appended
        (static; beyond 002's image-plane features: it makes the distance along the viewing ray observable).

    Returns:
      y: (2K + A [+ K],) [u_0, v_0, ..., u_K-1, v_K-1, angle_0, ..., (depth_0, ...)] pixels / radians / metres;
      visible: same shape, bool the feature is in front of the camera and inside the image (an orientation needs
        both ends);
      is_angle: same shape, bool.
    """
    uv, depth = project_points(se3.world_to_camera(points_world, cam_pos, cam_rot), camera)
    inside = (depth > 1e-3) & (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] <= camera.height)
    a = jnp.asarray([p[0] for p in axis_pairs], jnp.int32).reshape(-1)
    b = jnp.asarray([p[1] for p in axis_pairs], jnp.int32).reshape(-1)
    seg = uv[b] - uv[a]
    ang = jnp.arctan2(seg[:, 1], seg[:, 0])
    y = jnp.concatenate([uv.reshape(-1), ang] + ([depth] if with_depth else []))
    vis = jnp.concatenate([jnp.repeat(inside, 2), inside[a] & inside[b]] + ([inside] if with_depth else []))
    is_angle = jnp.concatenate([jnp.zeros((2 * uv.shape[0],), bool), jnp.ones((a.shape[0],), bool)]
                               + ([jnp.zeros((uv.shape[0],), bool)] if with_depth else []))
    return y, vis, is_angle


def body_points_at(mjx_model, data, qpos_adr, q, body_id, local_points):
    """World positions (K, 3) of points fixed in body `body_id` with the joints at qpos addresses `qpos_adr`
    (static tuple) set to q (D,): MJX forward kinematics (`mjx.kinematics`) of `data` with those joints replaced.

    Args:
      data: one world's `mjx.Data`; local_points: (K, 3) body frame, metres.
    """
    from mujoco import mjx

    qpos = data.qpos.at[jnp.asarray(qpos_adr)].set(q)
    d = mjx.kinematics(mjx_model, data.replace(qpos=qpos))
    return d.xpos[body_id][None, :] + local_points @ d.xmat[body_id].reshape(3, 3).T


def hand_features_at(mjx_model, data, qpos_adr, q, body_id, local_points, axis_pairs, cam_pos, cam_rot,
                     camera: Camera, with_depth: bool = False):
    """(F,) image features (`image_features`) of a hand's keypoints with its joints at q: MJX kinematics + the
    pinhole projection of a camera fixed in the world at (cam_pos (3,), cam_rot (3, 3)) (e.g. `data.cam_xpos[c]`
    of a forward-evaluated world; `mjx.kinematics` does not recompute cameras). The model the exact Jacobian
    differentiates."""
    pts = body_points_at(mjx_model, data, qpos_adr, q, body_id, local_points)
    y, _, _ = image_features(pts, axis_pairs, cam_pos, cam_rot, camera, with_depth)
    return y


def exact_jacobian(mjx_model, data, qpos_adr, q, body_id, local_points, axis_pairs, cam_pos, cam_rot,
                   camera: Camera, with_depth: bool = False):
    """(F, D) exact visuomotor Jacobian ∂y/∂q at q by forward-mode differentiation (`jax.jacfwd`) through MJX
    kinematics and the camera projection (beyond the papers: the analytic alternative to Broyden's estimate).

    Angles are differentiated as atan2 (smooth away from the branch cut, where the wrapped error is used)."""
    fn = lambda qq: hand_features_at(mjx_model, data, qpos_adr, qq, body_id, local_points, axis_pairs,  # noqa: E731
                                     cam_pos, cam_rot, camera, with_depth)
    return jax.jacfwd(fn)(jnp.asarray(q, jnp.float32))


def rigid_fit(src, dst, weight):
    """Least-squares rigid transform (R (3, 3), t (3,)) with dst ≈ R src + t (Kabsch / Umeyama without scale).

    Args: src, dst: (K, 3) matched points, metres; weight: (K,) ≥ 0 (0 = unmatched). Needs ≥ 3 non-collinear
    weighted points; a degenerate set gives the best rotation SVD finds (det fixed to +1).
    """
    w = weight / jnp.maximum(jnp.sum(weight), 1e-12)
    cs, cd = w @ src, w @ dst
    h = ((src - cs[None, :]) * w[:, None]).T @ (dst - cd[None, :])
    u, _, vt = jnp.linalg.svd(h)
    s = jnp.sign(jnp.linalg.det(vt.T @ u.T))
    r = vt.T @ jnp.diag(jnp.asarray([1.0, 1.0, 1.0]).at[2].set(s)) @ u.T
    return r, cd - r @ cs


__all__ = ["body_points_at", "broyden_update", "exact_jacobian", "feature_delta", "feature_error",
           "hand_features_at", "image_features", "rigid_fit", "servo_step", "wrap_angle"]
