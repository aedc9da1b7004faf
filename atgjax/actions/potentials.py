"""Control-basis potentials φ_R, φ_V, their goals, and structural search (ICRA'17 §III-A5, Humanoids'16 §IV-B3).

    φ_V = Σ_{v∈V} ‖v − g_v‖²            (visual features, ℝ³)
    φ_R = Σ_{r∈R} ‖r − g_r‖² + w_o·d(R_r, G_r)   (robot frames, SE(3); d = 1 − ⟨q_r, q_g⟩², i.e. sin²(θ/2))

Goals are the mean of the referenced features plus the stored offsets (Humanoids'16 §IV-B3), or offsets
from the current robot frames (a_RP). Structural search adds zero-mean N(0, Σ) noise to the motor references.

All functions take one example (unbatched) and are pure; `vmap` them for batches. Positions are metres in
one common frame chosen by the caller (features and robot frames must be in the same frame).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from atgjax.actions.types import KIND_RP, KIND_VV, REF_END_EFFECTOR, ActionArrays
from atgjax.geometry import se3


@struct.dataclass
class Goals:
    """Goals of one action for its R controlled slots.

    Attributes:
      pos: (R, 3) float32 goal positions, metres.
      quat: (R, 4) float32 goal orientations (w, x, y, z); meaningful where orient_valid.
      valid: (R,) bool: the slot is controlled and its goal could be computed (its references observed).
      orient_valid: (R,) bool.
      kind: () int32 the action kind (KIND_RV / KIND_RP / KIND_VV).
      frame_ids: (R,) int32 controlled robot frames (a_VV: slot 0 holds the tool's frame).
      ctrl_ids: (R, 3) int32 controlled tool features (a_VV), else -1.
    """

    pos: jnp.ndarray
    quat: jnp.ndarray
    valid: jnp.ndarray
    orient_valid: jnp.ndarray
    kind: jnp.ndarray
    frame_ids: jnp.ndarray
    ctrl_ids: jnp.ndarray


def _safe_quat(q):
    # Zero quaternions (padded slots) become the identity, so normalising never divides by zero.
    ok = jnp.sum(jnp.square(q), axis=-1, keepdims=True) > 0
    return se3.quat_normalize(jnp.where(ok, q, jnp.array([1.0, 0.0, 0.0, 0.0], q.dtype)))


def match_features(obs_ids, obs_xyz, obs_valid, query_ids):
    """Look up features by filter tuple in an observation.

    Args:
      obs_ids: (N, 3) int32 observed filter tuples; obs_xyz: (N, 3) positions; obs_valid: (N,) bool.
      query_ids: (..., 3) int32 wanted tuples (entries with query_ids[..., 0] < 0 never match).

    Returns:
      xyz: (..., 3) position of the first valid observed feature with that tuple (0 where none).
      found: (...,) bool.
    """
    batch = query_ids.shape[:-1]
    q = query_ids.reshape(-1, 3)
    eq = jnp.all(q[:, None, :] == obs_ids[None, :, :], axis=-1)  # (Q, N)
    eq = eq & obs_valid[None, :] & (q[:, 0] >= 0)[:, None]
    found = jnp.any(eq, axis=-1)
    idx = jnp.argmax(eq, axis=-1)
    xyz = jnp.where(found[:, None], obs_xyz[idx], 0.0)
    return xyz.reshape(*batch, 3), found.reshape(batch)


def goals_from_features(feature_xyz, offsets, valid=None):
    """Goal positions = mean of the referenced features + offsets (Humanoids'16 §IV-B3).

    Args:
      feature_xyz: (R, K, 3) positions of the K referenced features of each slot, metres.
      offsets: (R, 3) stored offsets, metres.
      valid: (R, K) bool referenced feature present (default all).

    Returns:
      goal: (R, 3); goal_valid: (R,) (at least one referenced feature present; goal = 0 otherwise).
    """
    if valid is None:
        valid = jnp.ones(feature_xyz.shape[:-1], bool)
    w = valid.astype(feature_xyz.dtype)
    count = jnp.sum(w, axis=-1)
    mean = jnp.sum(feature_xyz * w[..., None], axis=-2) / jnp.maximum(count, 1.0)[..., None]
    goal_valid = count > 0
    return jnp.where(goal_valid[..., None], mean + offsets, 0.0), goal_valid


def goals_from_frames(frame_pos, frame_quat, frame_ids, offset_pos, offset_quat, reference):
    """a_RP goals: offsets from the current robot frames.

    Args:
      frame_pos: (F, 3) current robot frame positions; frame_quat: (F, 4).
      frame_ids: (R,) int32 controlled frames (-1 = unused slot).
      offset_pos: (R, 3); offset_quat: (R, 4).
      reference: () int32 REF_END_EFFECTOR (offset in each frame's own axes) or REF_BODY (in body axes).

    Returns:
      pos (R, 3), quat (R, 4).
    """
    idx = jnp.clip(frame_ids, 0, frame_pos.shape[0] - 1)
    cur_p, cur_q = frame_pos[idx], se3.quat_normalize(frame_quat[idx])
    off_q = _safe_quat(offset_quat)
    rot = se3.quat_to_mat(cur_q)  # (R, 3, 3)
    ee_pos = cur_p + jnp.einsum("rij,rj->ri", rot, offset_pos)
    ee_quat = se3.quat_mul(cur_q, off_q)
    body_pos = cur_p + offset_pos
    body_quat = se3.quat_mul(off_q, cur_q)
    is_ee = reference == REF_END_EFFECTOR
    return jnp.where(is_ee, ee_pos, body_pos), jnp.where(is_ee, ee_quat, body_quat)


def action_goals(action: ActionArrays, feature_ids, feature_xyz, feature_valid, frame_pos, frame_quat) -> Goals:
    """Goals of one action from the current observation.

    Args:
      action: ActionArrays of capacity (R, K).
      feature_ids: (N, 3) int32 observed features (all clusters together) in the common frame;
      feature_xyz: (N, 3) metres; feature_valid: (N,) bool.
      frame_pos: (F, 3) current robot frames; frame_quat: (F, 4).

    Returns:
      Goals (a_RV, a_VV: referenced-feature means + offsets; a_RP: offsets from the current frames).
    """
    ref_xyz, ref_found = match_features(feature_ids, feature_xyz, feature_valid, action.ref_ids)
    vis_pos, vis_ok = goals_from_features(ref_xyz, action.offset_pos, ref_found & action.ref_valid)
    rp_pos, rp_quat = goals_from_frames(frame_pos, frame_quat, action.frame_ids, action.offset_pos,
                                        action.offset_quat, action.reference)
    is_rp = action.kind == KIND_RP
    pos = jnp.where(is_rp, rp_pos, vis_pos)
    quat = jnp.where(is_rp, rp_quat, _safe_quat(action.offset_quat))
    valid = action.slot_valid & jnp.where(is_rp, True, vis_ok)
    orient = action.orient_valid & valid & (action.kind != KIND_VV)
    return Goals(pos=pos, quat=quat, valid=valid, orient_valid=orient, kind=action.kind,
                 frame_ids=action.frame_ids, ctrl_ids=action.ctrl_ids)


def phi_r(frame_pos, goal_pos, valid, frame_quat=None, goal_quat=None, orient_valid=None, orient_weight=1.0):
    """φ_R = Σ_r ‖r − g_r‖² + orient_weight · Σ_r (1 − ⟨q_r, q_g⟩²) over valid slots (ICRA'17 §III-A5).

    Args:
      frame_pos: (R, 3) controlled robot frame positions; goal_pos: (R, 3); valid: (R,) bool.
      frame_quat, goal_quat: (R, 4) optional; orient_valid: (R,) bool (default: all valid slots).
      orient_weight: weight of the orientation term (m² per unit of sin²(θ/2)).

    Returns:
      () scalar potential (smooth in positions and quaternions; differentiate with jax.grad).
    """
    d = jnp.sum(jnp.square(frame_pos - goal_pos), axis=-1)
    total = jnp.sum(jnp.where(valid, d, 0.0))
    if frame_quat is not None and goal_quat is not None:
        ov = valid if orient_valid is None else (orient_valid & valid)
        dot = jnp.sum(se3.quat_normalize(frame_quat) * se3.quat_normalize(goal_quat), axis=-1)
        total = total + orient_weight * jnp.sum(jnp.where(ov, 1.0 - jnp.square(dot), 0.0))
    return total


def phi_v(feature_xyz, goal_xyz, valid):
    """φ_V = Σ_v ‖v − g_v‖² over valid features (ICRA'17 §III-A5).

    Args: feature_xyz (M, 3), goal_xyz (M, 3) metres; valid (M,) bool. Returns: () scalar.
    """
    d = jnp.sum(jnp.square(feature_xyz - goal_xyz), axis=-1)
    return jnp.sum(jnp.where(valid, d, 0.0))


def controlled_state(goals: Goals, feature_ids, feature_xyz, feature_valid, frame_pos, frame_quat):
    """Current positions (R, 3), orientations (R, 4) and presence (R,) of the controlled slots of `goals`:
    robot frames for a_RV / a_RP, tool features for a_VV."""
    idx = jnp.clip(goals.frame_ids, 0, frame_pos.shape[0] - 1)
    tool_xyz, tool_found = match_features(feature_ids, feature_xyz, feature_valid, goals.ctrl_ids)
    is_vv = goals.kind == KIND_VV
    pos = jnp.where(is_vv, tool_xyz, frame_pos[idx])
    quat = frame_quat[idx]
    present = jnp.where(is_vv, tool_found, goals.frame_ids >= 0)
    return pos, quat, present


def action_potential(goals: Goals, pos, quat, present=None, orient_weight=1.0):
    """φ of one action at the current controlled state: φ_V for a_VV, φ_R otherwise.

    Args: goals; pos (R, 3); quat (R, 4); present (R,) bool (default all). Returns () scalar.
    """
    valid = goals.valid if present is None else goals.valid & present
    vis = phi_v(pos, goals.pos, valid)
    rob = phi_r(pos, goals.pos, valid, quat, goals.quat, goals.orient_valid, orient_weight)
    return jnp.where(goals.kind == KIND_VV, vis, rob)


def _cov_sqrt(cov):
    # Symmetric square root via eigh: well defined for a zero (no-search) or singular Σ, where Cholesky is not.
    sym = 0.5 * (cov + cov.T)
    w, v = jnp.linalg.eigh(sym)
    return v * jnp.sqrt(jnp.maximum(w, 0.0))[None, :]


def search_noise(key, search_cov, n_slots: int):
    """(n_slots, 3) zero-mean Gaussian samples with covariance `search_cov` (3, 3), metres (ICRA'17 §III-A5)."""
    z = jax.random.normal(key, (n_slots, 3), jnp.float32)
    return z @ _cov_sqrt(jnp.asarray(search_cov, jnp.float32)).T


def structural_search(key, goals: Goals, search_cov) -> Goals:
    """Add zero-mean N(0, Σ) noise to the goal positions of valid slots (the additive structural search of
    ICRA'17 §III-A5); resample with a fresh key each control step. Σ = 0 leaves the goals unchanged."""
    noise = search_noise(key, search_cov, goals.pos.shape[-2])
    return goals.replace(pos=goals.pos + jnp.where(goals.valid[:, None], noise, 0.0))


__all__ = [
    "Goals",
    "action_goals",
    "action_potential",
    "controlled_state",
    "goals_from_features",
    "goals_from_frames",
    "match_features",
    "phi_r",
    "phi_v",
    "search_noise",
    "structural_search",
]
