"""Which clusters and robot frames a demonstrated step involves (000 §III-B2), host side (NumPy).

- a_RV: the source node is the cluster at keyframe t nearest the active hand's position *after* the action
  (the object reached for); the destination the cluster at t + 1 nearest the hand.
- a_RP: the source is the cluster nearest the hand at t; the destination the cluster at t + 1 most similar
  to it (tuple overlap, see `most_similar_cluster`; the paper's rule, `rp_rule="similarity"`), or with
  `rp_rule="hand"` the cluster at t + 1 nearest the hand if it holds something after the action, else nearest
  where the hand was before it (what it let go of): the proximity rule the paper uses for a_RV and a_VV, for
  features whose tuples do not tell clusters apart (the untrained default weights: `rp_destination`).
- a_VV: the tool is the cluster at t nearest the hand (the hand must hold something before and after);
  the target the other cluster at t nearest the tool's features carried to after the action; the
  interaction node the cluster at t + 1 nearest the hand.

"Nearest" between a point and a cluster is the distance to the cluster's closest valid feature (a long tool
held at one end is still near the hand). All positions world frame, metres.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atgjax.learn.demonstration import Demonstration, Observation
from atgjax.learn.select import carry_with_hand


def fingertip_frames(frame_names: tuple[str, ...], hand: str) -> tuple[str, ...]:
    """Fingertip frames of the hand whose palm frame is `hand`: names with the same side prefix (text before
    the first "_") that contain "tip", e.g. "right_palm" -> ("right_index_tip", "right_thumb_tip", ...)."""
    side = hand.split("_")[0]
    return tuple(n for n in frame_names if n != hand and n.split("_")[0] == side and "tip" in n)


def cluster_distances(obs: Observation, point: np.ndarray) -> np.ndarray:
    """(C,) distance from `point` (3,) to each cluster's nearest valid feature (+inf for empty clusters)."""
    d = np.linalg.norm(np.asarray(obs.feature_xyz) - np.asarray(point)[None, None, :], axis=-1)
    d = np.where(np.asarray(obs.feature_valid) & np.asarray(obs.cluster_valid)[:, None], d, np.inf)
    return d.min(axis=-1)


def nearest_cluster(obs: Observation, point, exclude: tuple[int, ...] = (), where: str = "") -> int:
    """Index of the valid cluster nearest `point` (ValueError naming `where` if there is none)."""
    d = cluster_distances(obs, point)
    for c in exclude:
        d[c] = np.inf
    if not np.isfinite(d).any():
        raise ValueError(f"{where}: no feature cluster with valid features to choose from")
    return int(np.argmin(d))


def most_similar_cluster(obs: Observation, ids: np.ndarray, valid: np.ndarray) -> int:
    """Index of the cluster of `obs` sharing the most feature tuples with (ids (K, 3), valid (K,)); ties: first.

    A light stand-in for the aspect likelihood that needs no parameters; appearance overlap is what makes
    two views of one object similar (001 eq. 2 runs over the union of tuples)."""
    ref = {tuple(t) for t in np.asarray(ids)[np.asarray(valid)]}
    best, best_score = -1, -1
    for c in range(obs.num_clusters):
        if not bool(obs.cluster_valid[c]):
            continue
        tup = {tuple(t) for t in np.asarray(obs.feature_ids[c])[np.asarray(obs.feature_valid[c])]}
        score = len(ref & tup)
        if score > best_score:
            best, best_score = c, score
    if best < 0:
        raise ValueError("no valid cluster to connect to")
    return best


RP_RULES = ("similarity", "hand")


def rp_destination(before: Observation, after: Observation, src: int, hand_index: int,
                   rp_rule: str = "similarity") -> int:
    """The cluster of `after` an a_RP from cluster `src` of `before` leads to (rules in the module docstring)."""
    if rp_rule == "similarity":
        return most_similar_cluster(after, before.feature_ids[src], before.feature_valid[src])
    if rp_rule == "hand":
        held = bool(after.holding[hand_index])
        point = (after if held else before).frame_pos[hand_index]
        return nearest_cluster(after, np.asarray(point), where="a_RP destination")
    raise ValueError(f"rp_rule: expected one of {RP_RULES}, got {rp_rule!r}")


@dataclasses.dataclass(frozen=True)
class StepNodes:
    """Clusters a step connects: `src` (and `target` for a_VV) at keyframe t, `dst` at keyframe t + 1."""

    t: int
    kind: str
    hand_index: int
    src: int
    dst: int
    target: int = -1


def identify_step(demo: Demonstration, t: int, rp_rule: str = "similarity") -> StepNodes:
    """The clusters that step t of `demo` connects (rules in the module docstring; `rp_rule` one of `RP_RULES`).

    Raises:
      ValueError: a_VV while the active hand holds nothing (before or after), or fewer than two clusters
        before an a_VV (a tool and a target are needed).
    """
    step = demo.steps[t]
    h = demo.frame_index(step.hand)
    before, after = demo.keyframe(t), demo.keyframe(t + 1)
    hand_b, hand_a = np.asarray(before.frame_pos[h]), np.asarray(after.frame_pos[h])
    where = f"demonstration {demo.task!r} step {t} ({step.kind})"
    if step.kind == "RV":
        src = nearest_cluster(before, hand_a, where=where)
        dst = nearest_cluster(after, hand_a, where=where)
        return StepNodes(t, step.kind, h, src, dst)
    if step.kind == "RP":
        src = nearest_cluster(before, hand_b, where=where)
        return StepNodes(t, step.kind, h, src, rp_destination(before, after, src, h, rp_rule))
    # a_VV
    if not (bool(before.holding[h]) and bool(after.holding[h])):
        raise ValueError(
            f"{where}: a visual-visual action needs a tool held in {step.hand!r} before and after the action "
            f"(holding = {bool(before.holding[h])} before, {bool(after.holding[h])} after)")
    if int(np.sum(before.cluster_valid)) < 2:
        raise ValueError(f"{where}: a visual-visual action needs a tool cluster and a target cluster before the "
                         f"action, found {int(np.sum(before.cluster_valid))} cluster(s)")
    tool = nearest_cluster(before, hand_b, where=where)
    carried = carry_with_hand(np.asarray(before.feature_xyz[tool]), hand_b, np.asarray(before.frame_rot[h]),
                              hand_a, np.asarray(after.frame_rot[h]))
    carried = np.asarray(carried)[np.asarray(before.feature_valid[tool])]
    d = np.full((before.num_clusters,), np.inf)
    for c in range(before.num_clusters):
        if c != tool and bool(before.cluster_valid[c]):
            d[c] = min(np.min(cluster_distances(before, p)[c]) for p in carried)
    if not np.isfinite(d).any():
        raise ValueError(f"{where}: no target cluster with valid features besides the tool")
    target = int(np.argmin(d))
    dst = nearest_cluster(after, hand_a, where=where)
    return StepNodes(t, step.kind, h, tool, dst, target)
