"""Closed-form execution of an action by a hand that translates (its orientation held at the grasp's).

For a rigidly held tool moved by a hand translation t, the a_VV potential φ_V = Σ_m |v_m + t − g_m|² is
minimised by t = mean_m (g_m − v_m) (000 §III-A5); the a_RP / a_RV potentials of the hand frame by t = goal −
frame. These are exact, so the agent loop (`atgjax.agent`) uses them instead of descending φ numerically; the
position-controlled hand (`atgjax.sim`) then realises t. `combine_pair_moves` also offers robust variants of
the a_VV's mean (median, consensus) for features that are re-found on the wrong part of an object.
"""

from __future__ import annotations

import jax.numpy as jnp

from atgjax.actions.potentials import goals_from_features, goals_from_frames, match_features
from atgjax.actions.types import KIND_RP, KIND_VV, ActionArrays

COMBINE_MODES = ("mean", "median", "consensus")


def combine_pair_moves(moves, use, combine: str = "mean", consensus_m: float = 0.005):
    """The hand translation from the per-pair translations g_m − v_m of an a_VV (φ_V's minimiser over t).

    Args:
      moves: (M, 3) per-pair translations, metres; use: (M,) bool pairs found in this observation.
      combine: "mean" (the least-squares minimiser of φ_V = Σ_m |v_m + t − g_m|², 000 §III-A5), "median"
        (coordinate-wise median of the used pairs) or "consensus" (the largest set of pairs that agree within
        `consensus_m` of one of them, then their mean: a pair whose feature was re-found on another part of the
        object disagrees with the rest and is dropped; ties go to the lowest pair index).
      consensus_m: agreement radius of "consensus", metres.

    Returns:
      (3,) translation (0 when no pair is used), () int32 pairs that took part.
    """
    w = use.astype(jnp.float32)
    if combine == "mean":
        keep = use
    elif combine == "median":
        vals = jnp.where(use[:, None], moves, jnp.nan)
        med = jnp.nanmedian(vals, axis=0)
        n = jnp.sum(w)
        return jnp.where(n > 0, jnp.nan_to_num(med), 0.0), n.astype(jnp.int32)
    elif combine == "consensus":
        dist = jnp.linalg.norm(moves[:, None, :] - moves[None, :, :], axis=-1)  # (M, M)
        agree = (dist <= consensus_m) & use[:, None] & use[None, :]
        support = jnp.sum(agree, axis=1)
        best = jnp.argmax(support)
        keep = agree[best]
    else:
        raise ValueError(f"combine: expected one of {COMBINE_MODES}, got {combine!r}")
    wk = keep.astype(jnp.float32)
    n = jnp.sum(wk)
    return jnp.sum(moves * wk[:, None], axis=0) / jnp.maximum(n, 1.0), n.astype(jnp.int32)


def pair_translation(ctrl_ids, ref_ids, ref_valid, offsets, slot_valid, tool, target, combine: str = "mean",
                     consensus_m: float = 0.005):
    """The hand translation of an a_VV given as arrays: tool feature m (ctrl_ids (M, 3)) should reach the mean
    of its target features (ref_ids (M, K, 3) where ref_valid (M, K)) + offsets (M, 3); slot_valid (M,).

    tool, target: (ids (K', 3) int32, xyz (K', 3) metres, valid (K',) bool) of the tool's and the target's
    clusters (one frame for both). Returns (translation (3,), ok () bool: a pair was found, n_pairs () int32).
    """
    v, v_found = match_features(tool[0], tool[1], tool[2], ctrl_ids)  # (M, 3)
    ref, ref_found = match_features(target[0], target[1], target[2], ref_ids)  # (M, K, 3)
    goal, goal_ok = goals_from_features(ref, offsets, ref_found & ref_valid)
    use = v_found & goal_ok & slot_valid
    delta, n = combine_pair_moves(goal - v, use, combine, consensus_m)
    ok = n > 0
    return jnp.where(ok, delta, 0.0), ok, n


def vv_translation(action: ActionArrays, tool, target, combine: str = "mean", consensus_m: float = 0.005):
    """`pair_translation` of an a_VV's `ActionArrays` (R, K): ctrl_ids = tool features, ref_ids = target
    features, offset_pos = offsets. Returns (translation (3,) metres, ok () bool, n_pairs () int32)."""
    return pair_translation(action.ctrl_ids, action.ref_ids, action.ref_valid, action.offset_pos,
                            action.slot_valid, tool, target, combine, consensus_m)


def frame_translation(action: ActionArrays, feature_ids, feature_xyz, feature_valid, frame_pos, frame_quat):
    """The hand translation of an a_RP or a_RV: its first controlled frame's goal − that frame (metres).

    a_RP with the end-effector reference and no rotation is its offset; a_RV's goal is the mean of its referenced
    features + offset (features and frames in one frame). Orientation goals are not executed (the hand only
    translates; see the module docstring).

    Returns:
      (translation (3,), ok () bool: the goal could be computed).
    """
    idx = jnp.clip(action.frame_ids[0], 0, frame_pos.shape[0] - 1)
    rp_pos, _ = goals_from_frames(frame_pos, frame_quat, action.frame_ids, action.offset_pos, action.offset_quat,
                                  action.reference)
    ref, found = match_features(feature_ids, feature_xyz, feature_valid, action.ref_ids)
    rv_pos, rv_ok = goals_from_features(ref, action.offset_pos, found & action.ref_valid)
    is_rp = action.kind == KIND_RP
    goal = jnp.where(is_rp, rp_pos[0], rv_pos[0])
    ok = action.slot_valid[0] & (action.frame_ids[0] >= 0) & jnp.where(is_rp, True, rv_ok[0])
    return jnp.where(ok, goal - frame_pos[idx], 0.0), ok & (action.kind != KIND_VV)
