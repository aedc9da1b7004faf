"""Closed-form execution of an action: the hand's rigid motion that minimises the action's potential.

For a rigidly held tool moved by a hand translation t, the a_VV potential φ_V = Σ_m |v_m + t − g_m|² is
minimised by t = mean_m (g_m − v_m) (000 §III-A5): an a_VV translates the hand (its orientation held). The
a_RP / a_RV potential φ_R of the hand frame (position and orientation, `atgjax.actions.potentials`) is zero at
the frame's goal pose, reached by the rigid motion x ↦ ΔR (x − p) + p + t of the hand with t = goal − p and
ΔR = q_goal ⊗ q⁻¹ (p, q the frame's current pose; `frame_command`); the action's other frames (fingertips) get
their goal positions. These are exact, so the agent loop (`atgjax.agent`) uses them instead of descending φ
numerically; the body (`atgjax.agent.HandBody`) then realises them. `combine_pair_moves` also offers robust
variants of the a_VV's mean (median, consensus) for features that are re-found on the wrong part of an object.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from atgjax.actions.potentials import action_goals, goals_from_features, goals_from_frames, match_features
from atgjax.actions.types import KIND_RP, KIND_VV, ActionArrays
from atgjax.geometry import se3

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
    features + offset (features and frames in one frame). The translation part of `frame_command`.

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


IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


@struct.dataclass
class FrameCommand:
    """The full frame goals of one a_RP / a_RV (one world; world frame).

    Attributes:
      move: (3,) translation of the hand frame (slot 0), metres (`frame_translation`).
      turn: (4,) its rotation ΔR = q_goal ⊗ q⁻¹ (w, x, y, z), about `pivot`; identity without an orientation goal.
      pivot: (3,) the hand frame's current position, metres: the hand moves by x ↦ ΔR (x − pivot) + pivot + move.
      frame_ids: (R,) int32 the action's controlled frames; goal_pos: (R, 3) their goal positions, metres;
      goal_valid: (R,) bool the goal could be computed (every slot, the hand's included; fingertip slots are
        what a body turns into finger targets).
      ok: () bool the hand frame's goal could be computed (an a_RP / a_RV with a valid slot 0).
    """

    move: jnp.ndarray
    turn: jnp.ndarray
    pivot: jnp.ndarray
    frame_ids: jnp.ndarray
    goal_pos: jnp.ndarray
    goal_valid: jnp.ndarray
    ok: jnp.ndarray


def frame_command(action: ActionArrays, feature_ids, feature_xyz, feature_valid, frame_pos, frame_quat) -> FrameCommand:
    """The `FrameCommand` of an a_RP or a_RV (an a_VV gives ok = False: use `vv_translation`).

    Goals are `atgjax.actions.action_goals`'s: a_RP offsets from the current frames (offset_quat relative, in the
    end-effector or body reference), a_RV features + offsets with goal_quat absolute. Slot 0 is the hand frame;
    where its orientation is controlled (`orient_valid[0]`), turn = q_goal ⊗ q_cur⁻¹, else identity.

    Args:
      action: ActionArrays (R, K); feature_ids (N, 3), feature_xyz (N, 3), feature_valid (N,): the observed
        features; frame_pos (F, 3), frame_quat (F, 4): the robot frames (one frame for all, e.g. world).
    """
    goals = action_goals(action, feature_ids, feature_xyz, feature_valid, frame_pos, frame_quat)
    idx = jnp.clip(action.frame_ids[0], 0, frame_pos.shape[0] - 1)
    # = frame_translation's (the same goal, the same arithmetic)
    ok = goals.valid[0] & (action.frame_ids[0] >= 0) & (action.kind != KIND_VV)
    move = jnp.where(ok, goals.pos[0] - frame_pos[idx], 0.0)
    cur_q = se3.quat_normalize(frame_quat[idx])
    turn = se3.quat_normalize(se3.quat_mul(goals.quat[0], se3.quat_conj(cur_q)))
    orient = ok & goals.orient_valid[0]
    identity = jnp.asarray(IDENTITY_QUAT, jnp.float32)
    return FrameCommand(move=move, turn=jnp.where(orient, turn, identity), pivot=frame_pos[idx],
                        frame_ids=action.frame_ids, goal_pos=goals.pos, goal_valid=goals.valid & ok, ok=ok)
