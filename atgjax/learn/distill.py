"""Actions learned from one or several demonstrations of a step (000 §III-B2, §III-C2).

One entry point per action type; each takes a list of D demonstrations of the same task and the index of the
step, and returns the action (an `atgjax.actions` pytree) plus a selection record saying what was chosen
and why (for `atgjax.learn.report`):

- D = 1, single-demonstration rules (000 §III-B2): a_RV by proximity (the 5 conv5-level features nearest each
  palm and the 8 conv4-level features nearest each fingertip after the action); a_VV by stability of the tool
  features in the hand frame (then nearest the hand) and target features nearest to them after the action.
- D >= 2, distilled rules (000 §III-C2): a_RV keeps, per robot frame, the (frame, feature) pairs with the
  lowest variance of their XYZ offsets across demonstrations; a_VV keeps the N (tool feature, target feature)
  pairs with the lowest var(v, v') of their offsets after the action. Only pairs seen in every demonstration
  (by tuple id) are eligible.

Frames: offsets are in the world frame, metres. a_VV offset[m] = tool feature − target feature after the
action (target → tool), so goal(tool m) = xyz(target m) + offset[m]. a_RV offset = frame − mean(features).
Tool features after the action are the pre-action tool features carried rigidly with the hand
(`select.carry_with_hand`; the grasp is assumed rigid, as the paper does).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import numpy as np

from atgjax.actions import REF_BODY, REF_END_EFFECTOR, RobotProprio, RobotVisual, VisualVisual
from atgjax.geometry import se3
from atgjax.learn import select
from atgjax.learn.demonstration import Demonstration
from atgjax.learn.identify import StepNodes, fingertip_frames, identify_step


def check_demonstrations(demos) -> list[Demonstration]:
    """Check that `demos` are demonstrations of one task with the same sequence of steps; return a list.

    Raises:
      TypeError: an entry is not a `Demonstration`.
      ValueError: empty list, different tasks, different step counts or kinds, or different robot frames.
    """
    if isinstance(demos, Demonstration):
        demos = [demos]
    demos = list(demos)
    if not demos:
        raise ValueError("demos: expected at least one demonstration, got none")
    for i, d in enumerate(demos):
        if not isinstance(d, Demonstration):
            raise TypeError(f"demos[{i}]: expected a Demonstration, got {type(d).__name__}")
    ref = demos[0]
    for i, d in enumerate(demos[1:], 1):
        if d.task != ref.task:
            raise ValueError(f"demos[{i}]: task {d.task!r} differs from demos[0]'s {ref.task!r}")
        if len(d.steps) != len(ref.steps):
            raise ValueError(f"demos[{i}]: {len(d.steps)} steps, but demos[0] of task {ref.task!r} has "
                             f"{len(ref.steps)}; demonstrations of one task must have the same step count")
        if d.step_kinds != ref.step_kinds:
            raise ValueError(f"demos[{i}]: step kinds {d.step_kinds} differ from demos[0]'s {ref.step_kinds}")
        if d.frame_names != ref.frame_names:
            raise ValueError(f"demos[{i}]: robot frames {d.frame_names} differ from demos[0]'s {ref.frame_names}")
        if d.keyframes.num_features != ref.keyframes.num_features:
            raise ValueError(f"demos[{i}]: {d.keyframes.num_features} feature slots per cluster, demos[0] has "
                             f"{ref.keyframes.num_features}")
    return demos


def _resolve_step(demos: list[Demonstration], step: int | None, kind: str) -> int:
    kinds = demos[0].step_kinds
    if step is None:
        hits = [i for i, k in enumerate(kinds) if k == kind]
        if len(hits) != 1:
            raise ValueError(f"step: task {demos[0].task!r} has {len(hits)} {kind} steps (kinds {kinds}); pass step=")
        return hits[0]
    if not 0 <= step < len(kinds):
        raise ValueError(f"step: {step} out of range for {len(kinds)} steps")
    if kinds[step] != kind:
        raise ValueError(f"step: step {step} of task {demos[0].task!r} is {kinds[step]}, not {kind}")
    return step


def _np(x):
    return np.asarray(x)


def _mean_quat(rots: np.ndarray) -> np.ndarray:
    """Sign-aligned normalised mean (4,) of rotation matrices (D, 3, 3)."""
    qs = np.stack([_np(se3.mat_to_quat(np.asarray(r, np.float32))) for r in rots])
    qs = np.where((qs @ qs[0])[:, None] < 0, -qs, qs)
    q = qs.mean(0)
    return (q / np.linalg.norm(q)).astype(np.float32)


# ----------------------------------------------------------------------------------------------- a_VV


@dataclasses.dataclass(frozen=True)
class VVSelection:
    """What a learned a_VV chose and why (N = n_pairs rows; rows with valid False are padding).

    Attributes:
      rule: "stability+proximity" (one demonstration) or "lowest_variance" (distilled).
      tool_ids, target_ids: (N, 3) int32 tuples; offsets: (N, 3) world, metres (target → tool); valid: (N,).
      variance_m2: (N,) var(v, v') across demonstrations (0 for one demonstration).
      count: (N,) demonstrations in which the pair was seen.
      stability_m: (N,) mean hand-frame displacement of the tool feature (before vs after the action).
      hand_distance_m: (N,) mean distance of the tool feature to the hand after the action.
      tool_xyz, target_xyz: (D, N, 3) per-demonstration world positions (tool: carried to after the action).
      tool_uv, target_uv: (D, N, 2) pixels in keyframe t's image (for drawings).
      nodes: per demonstration, the clusters connected (tool, target at t; interaction at t + 1).
      n_candidates: (tool tuples, target tuples, eligible pairs) considered.
    """

    rule: str
    step: int
    tool_ids: np.ndarray
    target_ids: np.ndarray
    offsets: np.ndarray
    valid: np.ndarray
    variance_m2: np.ndarray
    count: np.ndarray
    stability_m: np.ndarray
    hand_distance_m: np.ndarray
    tool_xyz: np.ndarray
    target_xyz: np.ndarray
    tool_uv: np.ndarray
    target_uv: np.ndarray
    nodes: tuple[StepNodes, ...]
    n_candidates: tuple[int, int, int]


def _vv_demo_arrays(demo: Demonstration, t: int, stability_tol_m: float):
    nodes = identify_step(demo, t)
    b, a = demo.keyframe(t), demo.keyframe(t + 1)
    h = nodes.hand_index
    pb, rb, pa, ra = _np(b.frame_pos[h]), _np(b.frame_rot[h]), _np(a.frame_pos[h]), _np(a.frame_rot[h])
    tool = nodes.src
    disp, reobserved = select.tool_stability(
        b.feature_ids[tool], b.feature_xyz[tool], b.feature_valid[tool],
        _np(a.feature_ids[nodes.dst]), _np(a.feature_xyz[nodes.dst]), _np(a.feature_valid[nodes.dst]),
        pb, rb, pa, ra)
    disp, reobserved = _np(disp), _np(reobserved)
    stable = _np(b.feature_valid[tool]) & (disp <= stability_tol_m)
    verified = stable & reobserved
    if reobserved.any() and not verified.any():
        # Every re-observed feature moved in the hand: nothing is held rigidly. (When none is re-observed,
        # rigidity cannot be checked and the features are admitted unverified.)
        stable = np.zeros_like(stable)
    carried = _np(select.carry_with_hand(b.feature_xyz[tool], pb, rb, pa, ra))
    if not stable.any():
        raise ValueError(f"demonstration {demo.task!r} step {t}: no tool feature keeps its place in the hand "
                         f"frame within {stability_tol_m} m: the hand does not seem to hold a rigid tool")
    g = nodes.target
    return dict(
        nodes=nodes, tool_ids=_np(b.feature_ids[tool]), tool_xyz=carried, tool_present=stable, tool_disp=disp,
        tool_uv=_np(b.feature_uv[tool]), hand_after=pa,
        target_ids=_np(b.feature_ids[g]), target_xyz=_np(b.feature_xyz[g]), target_present=_np(b.feature_valid[g]),
        target_uv=_np(b.feature_uv[g]))


def _gather_union(per_demo, ids_key, xyz_key, present_key, extra_keys=()):
    """Match every demonstration's features to the union of their tuples: ids (U,3), xyz (D,U,3), present (D,U)."""
    ids = np.stack([p[ids_key] for p in per_demo])
    pres = np.stack([p[present_key] for p in per_demo])
    union = select.union_ids(ids, pres)
    xyz, present, extras = [], [], {k: [] for k in extra_keys}
    for p in per_demo:
        idx, found = select.match_features(union, p[ids_key], p[present_key])
        idx, found = _np(idx), _np(found)
        xyz.append(np.where(found[:, None], p[xyz_key][idx], 0.0))
        present.append(found)
        for k in extra_keys:
            v = p[k][idx]
            extras[k].append(np.where(found.reshape(found.shape + (1,) * (v.ndim - 1)), v, 0))
    return union, np.stack(xyz), np.stack(present), {k: np.stack(v) for k, v in extras.items()}


# A tool feature counts as held rigidly if its hand-frame displacement across the a_VV's keyframes is at most this
# (metres). One default for the library and the studies (the socket study's config key action.stability_tol_m): the
# traced features of the untrained embedded weights sit near the tool mask's centroid (docs/repeatability.md), which
# shifts in the hand frame as the visible part of the mask changes, so the tolerance is cm-level, not mm-level.
STABILITY_TOL_M = 0.05


def learn_visual_visual(
    demos, n_pairs: int = 5, *, step: int | None = None, stability_tol_m: float = STABILITY_TOL_M,
    converge_tol_m: float = 0.005, max_repeats: int = 5,
) -> tuple[VisualVisual, VVSelection]:
    """Learn the a_VV action of a step from one (single rule) or several (distilled rule) demonstrations.

    Args:
      demos: a `Demonstration` or a sequence of D demonstrations of one task (same steps).
      n_pairs: N, the number of (tool feature, target feature) pairs kept (fixed output size).
      step: index of the a_VV step; default the task's only a_VV step.
      stability_tol_m: a tool feature counts as rigidly held if its hand-frame displacement between the
        keyframes before and after the action is at most this (metres). Features not re-observed after the
        action are admitted unverified, provided some re-observed tool feature is stable (or none is re-observed).
        Tool features are re-matched only within the tool's cluster after the action (`StepNodes.dst`): the same
        tuple on the target (e.g. the bolt plate) must not count as the tool feature having moved.
      converge_tol_m, max_repeats: stored on the action (how it is repeated until convergence, 000 §III-A5c).

    Returns:
      action: `VisualVisual` with tool_ids (N, 3), target_ids (N, 1, 3), offset (N, 3) world frame (target →
        tool after the action), tool_valid (N,), frame_id = the holding hand's frame index.
      selection: `VVSelection` (the same arrays flat: tool_ids (N, 3), target_ids (N, 3), offsets (N, 3),
        valid (N,), plus scores, per-demo positions and the clusters used).

    Raises:
      ValueError: demonstrations of different step counts; no a_VV step; the hand holds no tool (the
        `holding` flag is False or no feature moves rigidly with the hand); fewer than two clusters.
    """
    demos = check_demonstrations(demos)
    t = _resolve_step(demos, step, "VV")
    n_pairs = int(n_pairs)
    if n_pairs < 1:
        raise ValueError(f"n_pairs: expected >= 1, got {n_pairs}")
    per = [_vv_demo_arrays(d, t, stability_tol_m) for d in demos]
    n_demos = len(per)
    tool_u, tool_xyz, tool_pres, tool_ex = _gather_union(per, "tool_ids", "tool_xyz", "tool_present",
                                                         ("tool_disp", "tool_uv"))
    tgt_u, tgt_xyz, tgt_pres, tgt_ex = _gather_union(per, "target_ids", "target_xyz", "target_present",
                                                     ("target_uv",))
    mean_off, var, count = (_np(x) for x in select.pair_offset_stats(tool_xyz, tool_pres, tgt_xyz, tgt_pres))
    hands = np.stack([p["hand_after"] for p in per])  # (D, 3)
    hand_dist = np.linalg.norm(tool_xyz - hands[:, None, :], axis=-1)  # (D, U_tool)
    w = tool_pres.astype(np.float64)
    mean_hand_dist = (hand_dist * w).sum(0) / np.maximum(w.sum(0), 1)
    if n_demos == 1:
        rule = "stability+proximity"
        # Tool features: rigidly held (stable), nearest the hand first; target: nearest to each after the action.
        ti, tok = (_np(x) for x in select.top_n(-mean_hand_dist, tool_pres[0], n_pairs))
        d_tg = np.linalg.norm(tool_xyz[0][ti][:, None, :] - tgt_xyz[0][None, :, :], axis=-1)
        d_tg = np.where(tgt_pres[0][None, :], d_tg, np.inf)
        gi = np.argmin(d_tg, axis=1).astype(np.int32)
        ok = tok & np.isfinite(d_tg.min(axis=1))
    else:
        rule = "lowest_variance"
        ti, gi, ok = (_np(x) for x in select.lowest_variance_pairs(
            var, count, np.ones_like(var, bool), n_pairs, min_count=n_demos))
    okf = ok[:, None]
    sel_tool = np.where(okf, tool_u[ti], -1).astype(np.int32)
    sel_tgt = np.where(okf, tgt_u[gi], -1).astype(np.int32)
    offsets = np.where(okf, mean_off[ti, gi], 0.0).astype(np.float32)
    disp = tool_ex["tool_disp"]
    mean_disp = (np.where(tool_pres, disp, 0.0)).sum(0) / np.maximum(tool_pres.sum(0), 1)
    selection = VVSelection(
        rule=rule, step=t, tool_ids=sel_tool, target_ids=sel_tgt, offsets=offsets, valid=ok.astype(bool),
        variance_m2=np.where(ok, var[ti, gi], np.nan).astype(np.float32), count=np.where(ok, count[ti, gi], 0),
        stability_m=np.where(ok, mean_disp[ti], np.nan).astype(np.float32),
        hand_distance_m=np.where(ok, mean_hand_dist[ti], np.nan).astype(np.float32),
        tool_xyz=tool_xyz[:, ti].astype(np.float32), target_xyz=tgt_xyz[:, gi].astype(np.float32),
        tool_uv=tool_ex["tool_uv"][:, ti].astype(np.float32), target_uv=tgt_ex["target_uv"][:, gi].astype(np.float32),
        nodes=tuple(p["nodes"] for p in per),
        n_candidates=(int(tool_u.shape[0]), int(tgt_u.shape[0]), int(np.sum(count >= n_demos))),
    )
    action = VisualVisual.create(
        sel_tool, sel_tgt[:, None, :], offsets, frame_id=per[0]["nodes"].hand_index,
        target_valid=ok[:, None], converge_tol_m=converge_tol_m, max_repeats=max_repeats)
    # tool_valid follows the selection (create() derives it from ids, which agree: padding ids are -1).
    return action, selection


# ----------------------------------------------------------------------------------------------- a_RV


@dataclasses.dataclass(frozen=True)
class RVSelection:
    """What a learned a_RV chose and why, per controlled robot frame (F frames × K reference slots).

    Attributes:
      rule: "proximity" (one demonstration) or "lowest_variance" (distilled).
      frame_names: (F,) controlled frames (palm first, then its fingertips).
      feature_ids: (F, K, 3) chosen tuples (-1 padding); valid: (F, K).
      variance_m2: (F, K) variance across demonstrations of the (frame, feature) offset (0 for one demo).
      distance_m: (F, K) mean distance frame-feature after the action.
      offsets: (F, 3) frame − mean(chosen features), world, metres (the action's offset_pos).
      feature_xyz: (D, F, K, 3); feature_uv: (D, F, K, 2) per demonstration (keyframe t).
      nodes: per demonstration, the source and destination clusters.
    """

    rule: str
    step: int
    frame_names: tuple[str, ...]
    feature_ids: np.ndarray
    valid: np.ndarray
    variance_m2: np.ndarray
    distance_m: np.ndarray
    offsets: np.ndarray
    feature_xyz: np.ndarray
    feature_uv: np.ndarray
    nodes: tuple[StepNodes, ...]


def learn_robot_visual(
    demos, *, step: int | None = None, n_palm: int = 5, n_fingertip: int = 8,
    palm_levels: Sequence[int] = (5,), fingertip_levels: Sequence[int] = (4,),
    fingertips: Sequence[str] | None = None, search_sigma_m: float | None = None,
) -> tuple[RobotVisual, RVSelection]:
    """Learn an a_RV action from one (proximity rule) or several (lowest-variance rule) demonstrations.

    Args:
      demos: one or D demonstrations of one task; step: the a_RV step (default the only one).
      n_palm / n_fingertip: features per palm / fingertip frame (paper: 5 conv5 features per hand frame,
        8 conv4 features per fingertip); palm_levels / fingertip_levels: the feature levels eligible.
      fingertips: controlled fingertip frame names (default `identify.fingertip_frames`).
      search_sigma_m: structural-search std per axis (default from the step).

    Returns:
      `RobotVisual` with frame_ids (F,), ref_ids (F, K, 3), K = max(n_palm, n_fingertip), offset_pos (F, 3)
      world frame, goal_quat (F, 4) the mean orientation after the action; and an `RVSelection`.
    """
    demos = check_demonstrations(demos)
    t = _resolve_step(demos, step, "RV")
    hand = demos[0].steps[t].hand
    names = (hand,) + tuple(fingertip_frames(demos[0].frame_names, hand) if fingertips is None else fingertips)
    f_idx = np.array([demos[0].frame_index(n) for n in names], np.int32)
    n_per = np.array([n_palm] + [n_fingertip] * (len(names) - 1))
    levels = [tuple(palm_levels)] + [tuple(fingertip_levels)] * (len(names) - 1)
    k_cap = int(n_per.max())
    per = []
    for d in demos:
        nodes = identify_step(d, t)
        b, a = d.keyframe(t), d.keyframe(t + 1)
        c = nodes.src
        per.append(dict(nodes=nodes, ids=_np(b.feature_ids[c]), xyz=_np(b.feature_xyz[c]),
                        present=_np(b.feature_valid[c]), level=_np(b.feature_level[c]), uv=_np(b.feature_uv[c]),
                        frames=_np(a.frame_pos)[f_idx], rots=_np(a.frame_rot)[f_idx]))
    union, xyz, present, ex = _gather_union(per, "ids", "xyz", "present", ("level", "uv"))
    level_u = ex["level"].max(0)  # the level of a tuple is the same in every demo where present
    frames = np.stack([p["frames"] for p in per])  # (D, F, 3)
    n_demos, n_frames = len(per), len(names)
    _, var, count = (_np(x) for x in select.pair_offset_stats(frames, np.ones(frames.shape[:2], bool), xyz, present))
    dist = np.linalg.norm(frames[:, :, None, :] - xyz[:, None, :, :], axis=-1)  # (D, F, U)
    both = present[:, None, :]
    mean_dist = np.where(both, dist, 0).sum(0) / np.maximum(both.sum(0), 1)
    ids_out = -np.ones((n_frames, k_cap, 3), np.int32)
    valid_out = np.zeros((n_frames, k_cap), bool)
    var_out = np.full((n_frames, k_cap), np.nan, np.float32)
    dist_out = np.full((n_frames, k_cap), np.nan, np.float32)
    offsets = np.zeros((n_frames, 3), np.float32)
    sel_idx = np.zeros((n_frames, k_cap), np.int32)
    for r in range(n_frames):
        allowed = np.isin(level_u, levels[r])
        n = int(n_per[r])
        if n_demos == 1:
            idx, ok = (_np(x) for x in select.top_n(-dist[0, r], present[0] & allowed, n))
        else:
            idx, ok = (_np(x) for x in select.top_n(-var[r], allowed & (count[r] >= n_demos), n))
        sel_idx[r, :n] = idx
        ids_out[r, :n] = np.where(ok[:, None], union[idx], -1)
        valid_out[r, :n] = ok
        var_out[r, :n] = np.where(ok, var[r, idx], np.nan)
        dist_out[r, :n] = np.where(ok, mean_dist[r, idx], np.nan)
        if ok.any():
            feat_mean = (xyz[:, idx[ok]]).mean(axis=1)  # (D, 3): every chosen feature is present in every demo
            offsets[r] = (frames[:, r] - feat_mean).mean(0)
    goal_quat = np.stack([_mean_quat(np.stack([p["rots"][r] for p in per])) for r in range(n_frames)])
    step_obj = demos[0].steps[t]
    sigma = step_obj.search_sigma_m if search_sigma_m is None else search_sigma_m
    cov = np.eye(3, dtype=np.float32) * sigma**2 if (step_obj.structural_search or search_sigma_m) else None
    action = RobotVisual.create(f_idx, ids_out, offsets, ref_valid=valid_out, goal_quat=goal_quat, search_cov=cov)
    selection = RVSelection(
        rule="proximity" if n_demos == 1 else "lowest_variance", step=t, frame_names=names, feature_ids=ids_out,
        valid=valid_out, variance_m2=var_out, distance_m=dist_out, offsets=offsets,
        feature_xyz=xyz[:, sel_idx].astype(np.float32), feature_uv=ex["uv"][:, sel_idx].astype(np.float32),
        nodes=tuple(p["nodes"] for p in per))
    return action, selection


# ----------------------------------------------------------------------------------------------- a_RP


@dataclasses.dataclass(frozen=True)
class RPSelection:
    """a_RP record: the controlled frame, its offset per demonstration and their variance (m²)."""

    step: int
    frame_names: tuple[str, ...]
    reference: str
    offsets_per_demo: np.ndarray  # (D, F, 3)
    variance_m2: np.ndarray  # (F,)
    nodes: tuple[StepNodes, ...]


def learn_robot_proprio(demos, *, step: int | None = None, body_frame: str | None = None):
    """Learn an a_RP action (offsets of the active palm frame from its reference), averaged over demonstrations.

    With reference "end_effector" the offset is the motion in the palm's own axes before the action,
    R_b^T (p_a − p_b), rotation q_b^{-1} q_a; with "body", in the body frame (world axes unless `body_frame`
    names a frame): p_a − p_b, rotation q_a q_b^{-1} (matching `atgjax.actions.goals_from_frames`).

    Returns:
      (`RobotProprio` with one frame, `RPSelection`).
    """
    demos = check_demonstrations(demos)
    t = _resolve_step(demos, step, "RP")
    st = demos[0].steps[t]
    h = demos[0].frame_index(st.hand)
    offs, quats, nodes = [], [], []
    for d in demos:
        nodes.append(identify_step(d, t))
        b, a = d.keyframe(t), d.keyframe(t + 1)
        pb, rb, pa, ra = _np(b.frame_pos[h]), _np(b.frame_rot[h]), _np(a.frame_pos[h]), _np(a.frame_rot[h])
        if st.reference == "end_effector":
            offs.append(rb.T @ (pa - pb))
            quats.append(rb.T @ ra)
        else:
            body = np.eye(3) if body_frame is None else _np(b.frame_rot[d.frame_index(body_frame)])
            offs.append(body.T @ (pa - pb))
            quats.append(ra @ rb.T)
    offs = np.stack(offs)[:, None, :]
    ref = REF_END_EFFECTOR if st.reference == "end_effector" else REF_BODY
    cov = np.eye(3, dtype=np.float32) * st.search_sigma_m**2 if st.structural_search else None
    action = RobotProprio.create([h], offs.mean(0), offset_quat=_mean_quat(np.stack(quats))[None],
                                 reference=ref, search_cov=cov)
    _, var, _ = select.vector_mean_var(offs, np.ones(offs.shape[:2], bool))
    return action, RPSelection(t, (st.hand,), st.reference, offs.astype(np.float32), _np(var), tuple(nodes))


def learn_step(demos, step: int, **kwargs):
    """Learn step `step` of the task with the rule its kind calls for; returns (action, selection)."""
    demos = check_demonstrations(demos)
    kind = demos[0].step_kinds[step]
    fn = {"RV": learn_robot_visual, "RP": learn_robot_proprio, "VV": learn_visual_visual}[kind]
    return fn(demos, step=step, **kwargs)


def tree_numpy(tree):
    """Host NumPy copy of a pytree (for reports and files)."""
    return jax.tree_util.tree_map(np.asarray, tree)
