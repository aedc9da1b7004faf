"""ATGs built from demonstrations: one demonstration (000 §III-B2) or several, distilled (§III-C).

`build_atg(demos)` makes an aspect node per feature cluster at each keyframe and connects the nodes of
consecutive keyframes with the demonstrated actions (`identify.identify_step` says which clusters a step
connects; a_RP's destination is the cluster most similar to the last connected node). Clusters no step
uses become the background ATG: nodes flagged `background=True` with `atg_id = background_atg_id`.

With D >= 2 demonstrations of one task, each connected node's aspect is *distilled*: the features matched
by tuple over the D demonstrations at that step are ranked by the consistency score S_c = w n_f / std(f)
(visual and proprioceptive weight 1, force 0.001; the value of a visual feature is its position relative
to the cluster centroid, camera frame) and the best N kept, always including the features the step's
action references. Actions are learned with the distilled rules (`atgjax.learn.distill`).

Aspects are in the camera frame of the keyframe (as `atgjax.aspects.Aspect` expects); action offsets in
the world frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atgjax.aspects import Aspect
from atgjax.graph import ATG
from atgjax.graph.identity import describe_weights, weights_conflicts, weights_record
from atgjax.learn import select
from atgjax.learn.demonstration import Demonstration, Observation
from atgjax.learn.distill import check_demonstrations, learn_step
from atgjax.learn.identify import RP_RULES, identify_step, rp_destination

CONSISTENCY_WEIGHTS = {"visual": 1.0, "proprio": 1.0, "force": 0.001}  # 000 §III-C1


def location_frames(frame_names: tuple[str, ...]) -> list[int]:
    """Robot frames the location descriptor measures against: shoulders and palms (all frames if none)."""
    idx = [i for i, n in enumerate(frame_names) if "shoulder" in n or "palm" in n]
    return idx or list(range(len(frame_names)))


def _to_cam(obs: Observation, xyz_world) -> np.ndarray:
    return ((np.asarray(xyz_world) - np.asarray(obs.cam_pos)) @ np.asarray(obs.cam_rot)).astype(np.float32)


def cluster_aspect(obs: Observation, cluster: int, frame_names, *, with_force: bool = True) -> Aspect:
    """The `Aspect` of cluster `cluster` of one keyframe (camera frame), with the location frames and force.

    proprio holds the location frames' world positions with proprio_valid False (shapes match distilled
    aspects, which may switch them on)."""
    f = location_frames(tuple(frame_names))
    pos = np.asarray(obs.frame_pos)[f]
    return Aspect.from_arrays(
        np.asarray(obs.feature_ids[cluster]), np.asarray(obs.feature_response[cluster]),
        _to_cam(obs, obs.feature_xyz[cluster]), np.asarray(obs.feature_valid[cluster]),
        level=np.asarray(obs.feature_level[cluster]), frames_xyz=_to_cam(obs, pos),
        force=np.asarray(obs.force) if (with_force and bool(obs.force_valid)) else None,
        proprio=pos.astype(np.float32), proprio_valid=np.zeros((len(f),), bool))


@dataclasses.dataclass(frozen=True)
class AspectChoice:
    """Why a distilled aspect kept what it kept: scores of every candidate (visual tuples, then proprio frames,
    then force) and the chosen ones."""

    ids: np.ndarray  # (U, 3) visual candidate tuples
    score: np.ndarray  # (U + P + 1,) S_c
    n_f: np.ndarray
    std: np.ndarray
    chosen: np.ndarray  # (U + P + 1,) bool
    forced: np.ndarray  # (U,) bool: referenced by the step's action


def distilled_aspect(observations, clusters, frame_names, *, n_features: int | None = None, must_include=None,
                     with_force: bool = True, std_floor: float = 1e-3) -> tuple[Aspect, AspectChoice]:
    """The aspect of one matched step: the N most consistent features over D observations (000 §III-C1).

    Args:
      observations: D keyframe `Observation`s (one per demonstration); clusters: D cluster indices.
      n_features: N (default: the observations' K feature slots); visual, proprio and force compete together.
      must_include: (M, 3) tuples always kept (the action's references).
      std_floor: floor of std(f), metres (newtons for force).

    Returns:
      (`Aspect` in demonstration 0's camera frame: mean centroid-relative positions + mean centroid, mean
      responses; `AspectChoice`).
    """
    observations, clusters = list(observations), list(clusters)
    k = observations[0].num_features
    n_features = k if n_features is None else int(n_features)
    fr = location_frames(tuple(frame_names))
    per = []
    for o, c in zip(observations, clusters):
        xyz = _to_cam(o, o.feature_xyz[c])
        v = np.asarray(o.feature_valid[c])
        cen = xyz[v].mean(0)
        per.append(dict(ids=np.asarray(o.feature_ids[c]), v=v, rel=xyz - cen, cen=cen,
                        resp=np.asarray(o.feature_response[c]), frames=_to_cam(o, np.asarray(o.frame_pos)[fr]),
                        prop=np.asarray(o.frame_pos)[fr], force=np.asarray(o.force), fv=bool(o.force_valid)))
    union = select.union_ids(np.stack([p["ids"] for p in per]), np.stack([p["v"] for p in per]))
    rel, pres, resp = [], [], []
    for p in per:
        idx, found = (np.asarray(x) for x in select.match_features(union, p["ids"], p["v"]))
        rel.append(np.where(found[:, None], p["rel"][idx], 0.0))
        resp.append(np.where(found, p["resp"][idx], 0.0))
        pres.append(found)
    rel, pres, resp = np.stack(rel), np.stack(pres), np.stack(resp)
    n_p = len(fr)
    values = np.concatenate([rel, np.stack([p["prop"] for p in per]), np.stack([p["force"] for p in per])[:, None]], 1)
    present = np.concatenate([pres, np.ones((len(per), n_p), bool),
                              np.array([[p["fv"] and with_force] for p in per])], 1)
    w = np.concatenate([np.full(union.shape[0], CONSISTENCY_WEIGHTS["visual"]),
                        np.full(n_p, CONSISTENCY_WEIGHTS["proprio"]), [CONSISTENCY_WEIGHTS["force"]]])
    score, n_f, std = (np.asarray(x) for x in select.consistency_scores(values, present, w, std_floor))
    forced = np.zeros(union.shape[0], bool)
    if must_include is not None and len(must_include):
        want = {tuple(t) for t in np.asarray(must_include) if t[0] >= 0}
        forced = np.array([tuple(t) in want for t in union], bool)
    key = np.where(np.concatenate([forced, np.zeros(n_p + 1, bool)]), np.inf, score)
    order = np.argsort(-key, kind="stable")
    eligible = (n_f > 0)[order]
    chosen = np.zeros_like(eligible)
    vis_slots = 0
    for rank, (j, ok) in enumerate(zip(order, eligible)):
        if not ok or chosen.sum() >= n_features:
            continue
        if j < union.shape[0]:
            if vis_slots >= k:
                continue
            vis_slots += 1
        chosen[rank] = True
    chosen_mask = np.zeros(score.shape[0], bool)
    chosen_mask[order[chosen]] = True
    vis = np.flatnonzero(chosen_mask[: union.shape[0]])
    cnt = np.maximum(pres[:, vis].sum(0), 1)
    mean_cen = np.mean([p["cen"] for p in per], 0)
    ids = -np.ones((k, 3), np.int32)
    xyz = np.zeros((k, 3), np.float32)
    r = np.zeros((k,), np.float32)
    valid = np.zeros((k,), bool)
    ids[: len(vis)] = union[vis]
    xyz[: len(vis)] = (rel[:, vis] * pres[:, vis, None]).sum(0) / cnt[:, None] + mean_cen
    r[: len(vis)] = (resp[:, vis] * pres[:, vis]).sum(0) / cnt
    valid[: len(vis)] = True
    force_on = bool(chosen_mask[-1])
    forces = [p["force"] for p in per if p["fv"]]
    aspect = Aspect.from_arrays(
        ids, r, xyz, valid, frames_xyz=np.mean([p["frames"] for p in per], 0).astype(np.float32),
        force=np.mean(forces, 0).astype(np.float32) if force_on else None,
        proprio=np.mean([p["prop"] for p in per], 0).astype(np.float32),
        proprio_valid=chosen_mask[union.shape[0]: union.shape[0] + n_p])
    return aspect, AspectChoice(union, score, n_f, std, chosen_mask, forced)


@dataclasses.dataclass
class BuildResult:
    """An ATG built from demonstrations and the record of how.

    Attributes:
      atg: the `atgjax.graph.ATG` (main nodes with `atg_id`, background nodes flagged `background`).
      actions / selections: per step, the learned action and its selection record (`atgjax.learn.distill`).
      step_nodes: per step, {"src", "dst"} (+ "target" for a_VV) node ids (a_VV: src = tool, dst = interaction).
      node_of: {(keyframe t, cluster index in demonstration 0): node id}.
      aspect_choices: {node id: `AspectChoice`} for distilled nodes.
      n_demos: D.
    """

    atg: ATG
    actions: list
    selections: list
    step_nodes: list[dict]
    node_of: dict
    aspect_choices: dict
    n_demos: int


def _step_clusters(demo: Demonstration, rp_rule: str = "similarity") -> list[dict]:
    """Per step, the clusters it connects in one demonstration, with a_RP chained to the last connected node."""
    out, last = [], None  # last = (keyframe, cluster) of the last connected destination
    for t, step in enumerate(demo.steps):
        nodes = identify_step(demo, t, rp_rule)
        roles = {"src": (t, nodes.src), "dst": (t + 1, nodes.dst)}
        if step.kind == "VV":
            roles["target"] = (t, nodes.target)
        if step.kind == "RP" and last is not None and last[0] == t:
            b = demo.keyframe(t)
            roles["src"] = last
            roles["dst"] = (t + 1, rp_destination(b, demo.keyframe(t + 1), last[1], nodes.hand_index, rp_rule))
        last = roles["dst"]
        out.append(roles)
    return out


def _weights_identity(demos, weights) -> dict | None:
    """The weights record of the ATG: `weights` (checked against what the demonstrations recorded), else the
    identity every demonstration's meta["weights"] names if it has a sha256, else None."""
    recorded = [(d, m.get("weights")) for d, m in enumerate((x.meta or {}) for x in demos)]
    recorded = [(d, w) for d, w in recorded if isinstance(w, (dict, str))]
    for d, w in recorded[1:]:
        if weights_conflicts(recorded[0][1], w):
            raise ValueError(f"demos: demonstration {recorded[0][0]} was recorded with weights "
                             f"{describe_weights(recorded[0][1])} but demonstration {d} with {describe_weights(w)}")
    if weights is not None:
        rec = weights_record(weights, "weights")
        for d, w in recorded:
            bad = weights_conflicts(rec, w)
            if bad:
                raise ValueError(f"weights: {describe_weights(rec)} differs from the weights demonstration {d} was "
                                 f"recorded with, {describe_weights(w)} (in {', '.join(bad)})")
        return rec
    full = [w for _, w in recorded if isinstance(w, str) or isinstance(w.get("sha256"), str)]
    return weights_record(full[0], "demos") if full else None


def build_atg(demos, *, atg_id: int = 0, background_atg_id: int | None = None, name: str | None = None,
              n_features: int | None = None, learn_kwargs: dict | None = None, weights=None,
              rp_rule: str = "similarity") -> BuildResult:
    """Build an ATG from one demonstration (000 §III-B2) or a distilled ATG from several (§III-C).

    Args:
      demos: a `Demonstration` or D demonstrations of one task (same steps).
      atg_id: id of the main ATG's nodes; background_atg_id: id of the background ATG (default atg_id + 1).
      n_features: features kept per distilled aspect (default K).
      learn_kwargs: {step index: kwargs} for the step learners (e.g. {0: {"n_pairs": 5}}).
      weights: the identity of the CNN weights the demonstrations' features were computed with (the identity
        dict of `atgjax.vision.resolve_weights`, or its sha256 string), recorded as metadata["weights"] so
        `atgjax.graph.save_atg` keeps it and `load_atg(..., expected_weights=...)` can check it. None: taken
        from the demonstrations' meta["weights"] when they record one with a sha256, else not recorded.
      rp_rule: how an a_RP's destination cluster is identified (`atgjax.learn.identify.RP_RULES`): "similarity"
        (the paper's: visual similarity to the last connected node) or "hand" (proximity to the active hand).

    Returns:
      `BuildResult`. Deterministic: the same demonstrations give the same ATG.

    Raises:
      ValueError: as `check_demonstrations` and the step learners (different step counts, a_VV without a
        held tool, ...); `weights` without a sha256 or contradicting (arch / sha256 / trained) what a
        demonstration recorded; demonstrations recorded with different weights.
    """
    demos = check_demonstrations(demos)
    if rp_rule not in RP_RULES:
        raise ValueError(f"rp_rule: expected one of {RP_RULES}, got {rp_rule!r}")
    identity = _weights_identity(demos, weights)
    learn_kwargs = learn_kwargs or {}
    bg_id = atg_id + 1 if background_atg_id is None else int(background_atg_id)
    ref = demos[0]
    per_demo = [_step_clusters(d, rp_rule) for d in demos]
    actions, selections = [], []
    for t in range(len(ref.steps)):
        a, s = learn_step(demos, t, **learn_kwargs.get(t, {}))
        actions.append(a)
        selections.append(s)
    # Main nodes: keyed by (keyframe, cluster of demonstration 0); each collects the matched cluster per demo.
    members: dict[tuple[int, int], list[int]] = {}
    must: dict[tuple[int, int], list] = {}
    for t, roles in enumerate(per_demo[0]):
        for role, key in roles.items():
            members.setdefault(key, [per_demo[d][t][role][1] for d in range(len(demos))])
            sel = selections[t]
            refs = []
            if hasattr(sel, "tool_ids"):
                refs = sel.tool_ids if role == "src" else sel.target_ids if role == "target" else []
            elif hasattr(sel, "feature_ids") and role == "src":
                refs = sel.feature_ids.reshape(-1, 3)
            must.setdefault(key, []).extend(list(refs))
    metadata = {"task": ref.task, "n_demos": len(demos)}
    if identity is not None:
        metadata["weights"] = identity
    g = ATG(name or f"{ref.task}-x{len(demos)}", metadata=metadata)
    node_of, choices = {}, {}
    for t in range(ref.num_keyframes):
        obs0 = ref.keyframe(t)
        for c in range(obs0.num_clusters):
            if not bool(obs0.cluster_valid[c]):
                continue
            key = (t, c)
            if key in members:
                if len(demos) == 1:
                    aspect = cluster_aspect(obs0, c, ref.frame_names)
                else:
                    aspect, choice = distilled_aspect([d.keyframe(t) for d in demos], members[key], ref.frame_names,
                                                      n_features=n_features, must_include=must.get(key))
                node_of[key] = g.add_node(aspect, atg_id=atg_id, cluster_id=c, name=f"t{t}c{c}")
                if len(demos) > 1:
                    choices[node_of[key]] = choice
            else:
                node_of[key] = g.add_node(cluster_aspect(obs0, c, ref.frame_names), atg_id=bg_id, cluster_id=c,
                                          name=f"bg t{t}c{c}", background=True)
    step_nodes = []
    for t, roles in enumerate(per_demo[0]):
        ids = {role: node_of[key] for role, key in roles.items()}
        label = ref.steps[t].label or f"step {t}"
        if ref.steps[t].kind == "VV":
            g.add_visual_visual(ids["src"], ids["target"], ids["dst"], actions[t], name=label)
        else:
            g.add_edge(ids["src"], ids["dst"], actions[t], name=label)
        step_nodes.append(ids)
    return BuildResult(g, actions, selections, step_nodes, node_of, choices, len(demos))
