"""The ratchet task's ATGs (000 §III-B/C/D, §IV-A, Fig. 8): one per subtask, chained, planned across, drawn.

From the recorded demonstrations (`atgjax.studies.ratchet_demos`) each subtask's ATG is built by
`atgjax.learn.build_atg` (one demonstration: 000 §III-B2; several: distilled, §III-C), main nodes in one ATG and
the clusters no step used in its background ATG. Their disjoint union (`atgjax.graph.ops.union`) holds

    a) grasp         ratchet in holder -a_RV-> pregrasp -a_RP-> grasped in the holder -a_RP-> grasped, out of it
    b) mate          ratchet in hand + bolt -a_VV-> socket above the bolt -a_RP (body frame, search)-> mated
    c) tighten       mated -a_RP (hand frame)-> turned clockwise -a_RP (hand frame)-> turned back
    d) remove        turned back -a_RP (hand frame)-> removed
    e) put back      ratchet in hand + tool holder -a_VV-> ratchet in the holder -a_RP (hand frame)-> released

and the equivalences of 000 §III-D that let subtasks learned separately chain into the whole task: the end
aspect of each subtask is identified with the start aspect of the next (the demonstrator recorded subtask k + 1
from the state subtask k ends in). The end of (e) is *not* identified with the start of (a), although both show
the ratchet resting in the holder: then "ratchet back in the holder after tightening" would be reached from "ratchet
in the holder" by an equivalence, without any action. How similar the chained aspects are by the likelihood model
(`atgjax.graph.ops.node_similarity`) is recorded beside the links (`RatchetATGs.chain_similarity`).

    >>> recorded = record_ratchet_task(seed=0, width=67, height=67)
    >>> r = build_ratchet_atgs(recorded)
    >>> plan_host(r)                      # 10 action edges: a_RV a_RP a_RP | a_VV a_RP | a_RP a_RP | a_RP | a_VV a_RP
    >>> draw_ratchet_atgs(r, "fig8.png")
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.actions.types import kind_name
from atgjax.graph import ATG, distances_to_goal, next_edge, save_atg, shortest_path
from atgjax.graph.fused import distances_to_goal_tables, next_edge_tables
from atgjax.graph.ops import node_similarity, union
from atgjax.learn import build_atg
from atgjax.learn.build import BuildResult
from atgjax.learn.tasks import RATCHET_SUBTASKS, task_spec

SUBTASK_TITLES = {"grasp_ratchet": "a) grasp the ratchet", "mate_socket": "b) mate the socket to the bolt",
                  "tighten_bolt": "c) tighten the bolt", "remove_socket": "d) remove the socket from the bolt",
                  "return_ratchet": "e) put the ratchet back into the tool holder"}
ROW_TITLES = {"grasp_ratchet": "a) grasp", "mate_socket": "b) mate", "tighten_bolt": "c) tighten",
              "remove_socket": "d) remove", "return_ratchet": "e) put back"}
# Names of the main nodes per keyframe (the chain of the manipulated cluster) and of the a_VV targets.
KEYFRAME_NAMES = {
    "grasp_ratchet": ("ratchet in holder", "pregrasp", "grasped in the holder", "grasped, out of the holder"),
    "mate_socket": ("ratchet in hand", "socket above the bolt", "mated"),
    "tighten_bolt": ("mated", "turned clockwise", "turned back"),
    "remove_socket": ("mated, turned back", "removed"),
    "return_ratchet": ("ratchet in hand", "ratchet in the holder", "released: back in the holder"),
}
TARGET_NAMES = {"mate_socket": "bolt", "return_ratchet": "tool holder"}
THUMB_PAD_PX = 3
THUMB_DIM = 0.35  # brightness of the pixels around the cluster in its thumbnail


@dataclasses.dataclass
class RatchetATGs:
    """The five subtasks' ATGs in one graph, with the bookkeeping to plan and report on them.

    Attributes:
      atg: the union of the subtasks' ATGs (node ids below are its ids) with the chain equivalences.
      builds: {subtask: `BuildResult`} (its node ids are the subtask's own; `offsets` maps them).
      offsets: {subtask: first node id of the subtask in `atg`}; edge_offsets: {subtask: first edge id}.
      main_atg, background_atg: {subtask: atg id} of its main and background ATG (None: no background cluster).
      start_node, end_node: {subtask: node id} its first main node (the a_VV's tool node for b and e) and last.
      target_node: {subtask: node id} the a_VV's target node (b: bolt, e: tool holder).
      step_edges: {subtask: [[edge ids] per step]} (an a_VV step has two edges).
      chain: [(end node of subtask k, start node of subtask k + 1)] the equivalence links added, k = a..d.
      chain_similarity: per chain link {"log_similarity", "rank", "candidates"}: the aspect log-similarity of the
        two nodes and the rank (1 = best) of the start node among the next subtask's main nodes, seen from the end
        node (would a similarity search have found the link).
      holder_node, goal_node: "ratchet in holder" (start of a) and "ratchet back in holder after tightening" (end of e).
    """

    atg: ATG
    builds: dict[str, BuildResult]
    offsets: dict[str, int]
    edge_offsets: dict[str, int]
    main_atg: dict[str, int]
    background_atg: dict[str, int | None]
    start_node: dict[str, int]
    end_node: dict[str, int]
    target_node: dict[str, int]
    step_edges: dict[str, list[list[int]]]
    chain: list[tuple[int, int]]
    chain_similarity: list[dict]
    holder_node: int
    goal_node: int

    def subtask_of_node(self, node: int) -> str:
        """The subtask whose (main or background) ATG holds `node`."""
        aid = self.atg.nodes[int(node)].atg_id
        for t in self.builds:
            if aid in (self.main_atg[t], self.background_atg[t]):
                return t
        raise ValueError(f"node: {node} belongs to no subtask's ATG (atg id {aid})")

    def subtask_of_edge(self, edge: int) -> str:
        return self.subtask_of_node(self.atg.edges[int(edge)].src)


def demonstration_type(step) -> str:
    """The demonstration type the operator gave (000 §III-B1), for edge names: the reference of an a_RP and its
    structural search; what an a_RV / a_VV is relative to."""
    if step.kind == "RP":
        frame = "hand frame" if step.reference == "end_effector" else "body frame"
        return f"{frame}, structural search" if step.structural_search else frame
    return "to visual features" if step.kind == "RV" else "tool to target features"


def cluster_thumbnail(rgb, labels, cluster: int, uv=None, valid=None) -> np.ndarray:
    """(h, w, 3) float32 crop of a keyframe image around a cluster (its pixels; pixels of other clusters dimmed).

    Args:
      rgb: (H, W, 3) in [0, 1]; labels: (H, W) int32 cluster slot per pixel (-1 none).
      uv: (K, 2) pixel positions of the cluster's features and valid (K,): used for the crop instead when given
        (the oracle's clusters are bodies, not the segmentation's clusters).
    """
    rgb = np.clip(np.asarray(rgb, np.float32), 0.0, 1.0)
    h, w = rgb.shape[:2]
    if uv is not None:
        pts = np.asarray(uv)[np.asarray(valid, bool)]
        pts = pts[(pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)]
        cols, rows = pts[:, 0].astype(int), pts[:, 1].astype(int)
        keep = np.ones((h, w), bool)
    else:
        keep = np.asarray(labels) == int(cluster)
        rows, cols = np.nonzero(keep)
    if rows.size == 0:
        return rgb.copy()
    r0, r1 = max(int(rows.min()) - THUMB_PAD_PX, 0), min(int(rows.max()) + THUMB_PAD_PX + 1, h)
    c0, c1 = max(int(cols.min()) - THUMB_PAD_PX, 0), min(int(cols.max()) + THUMB_PAD_PX + 1, w)
    out = np.where(keep[..., None], rgb, THUMB_DIM * rgb)
    return out[r0:r1, c0:c1].copy()


def _thumbnail(demo, t: int, c: int) -> np.ndarray | None:
    kf = demo.keyframes
    if kf.rgb is None:
        return None
    oracle = (demo.meta.get("perception") or {}).get("features") == "oracle"
    if oracle or kf.cluster_labels is None:
        return cluster_thumbnail(kf.rgb[t], None, c, kf.feature_uv[t, c], kf.feature_valid[t, c])
    return cluster_thumbnail(kf.rgb[t], kf.cluster_labels[t], c)


# How an a_RP's destination cluster is found (`atgjax.learn.identify.RP_RULES`). With the untrained default weights
# the paper's visual similarity (tuple overlap) often connects another cluster than the manipulated one (seed 0, 99 px:
# the bolt platform in 4 to 6 of 13 a_RP steps, with two versions of the scene), so the ratchet ATGs use the hand's
# proximity, the paper's rule for a_RV / a_VV nodes; "similarity" is the paper's rule (for trained weights).
RP_RULE = "hand"


def build_subtask_atg(task: str, demos, *, n_pairs: int = 5, weights=None, rp_rule: str = RP_RULE) -> BuildResult:
    """The ATG of one subtask from its demonstrations (`build_atg`; a_VV steps keep `n_pairs` feature pairs)."""
    spec = task_spec(task)
    if any(d.task != task for d in demos):
        raise ValueError(f"demos: expected demonstrations of {task!r}, got tasks {sorted({d.task for d in demos})}")
    kwargs = {t: {"n_pairs": n_pairs} for t, s in enumerate(spec.steps) if s.kind == "VV"}
    return build_atg(demos, atg_id=0, background_atg_id=1, name=task, learn_kwargs=kwargs, weights=weights,
                     rp_rule=rp_rule)


def _name_subtask(g: ATG, task: str, build: BuildResult, off: int, e_off: int, thumbs_from) -> list[list[int]]:
    """Name the subtask's nodes and edges in the union, add thumbnails; returns its edge ids per step."""
    names = KEYFRAME_NAMES[task]
    by_key = {v: k for k, v in build.node_of.items()}  # node id -> (keyframe, cluster of demonstration 0)
    for i in range(build.atg.num_nodes):
        node = g.nodes[off + i]
        t, c = by_key[i]
        if thumbs_from is not None:
            node.thumbnail = _thumbnail(thumbs_from, t, c)
        if node.background:
            node.name = f"{SUBTASK_TITLES[task][0]}: background t{t}"
    g.nodes[off + build.step_nodes[0]["src"]].name = names[0]
    for t, roles in enumerate(build.step_nodes):
        g.nodes[off + roles["dst"]].name = names[t + 1]
        if "target" in roles:
            g.nodes[off + roles["target"]].name = TARGET_NAMES[task]
    steps, per_step, e = task_spec(task).steps, [], e_off
    for step in steps:
        ids = [e, e + 1] if step.kind == "VV" else [e]
        for i in ids:
            g.edges[i].name = f"{step.label}\n({demonstration_type(step)})"  # drawn as two lines
        per_step.append(ids)
        e += len(ids)
    return per_step


def build_ratchet_atgs(recorded: dict, *, n_pairs: int = 5, thumbnails: bool = True, weights=None,
                       rp_rule: str = RP_RULE) -> RatchetATGs:
    """Build every subtask's ATG, join them, and identify each subtask's end aspect with the next one's start.

    Args:
      recorded: {subtask: `RecordedSubtask` or list of `Demonstration`s}, all five of `RATCHET_SUBTASKS`.
      n_pairs: feature pairs an a_VV keeps (000 §III-C2).
      thumbnails: give every node the crop of its cluster in demonstration 0's keyframe image (for drawings).
      weights: the CNN weights identity (see `atgjax.learn.build_atg`).
      rp_rule: how a_RP destinations are identified (`RP_RULE`, `atgjax.learn.identify.RP_RULES`).

    Returns:
      `RatchetATGs`. Deterministic: the same demonstrations give the same graph.

    Raises:
      ValueError: a subtask missing, demonstrations of another task, or what `build_atg` raises.
    """
    missing = [t for t in RATCHET_SUBTASKS if t not in recorded]
    if missing:
        raise ValueError(f"recorded: subtasks {missing} missing (expected all of {RATCHET_SUBTASKS})")
    demos = {t: list(getattr(recorded[t], "demos", recorded[t])) for t in RATCHET_SUBTASKS}
    builds = {t: build_subtask_atg(t, demos[t], n_pairs=n_pairs, weights=weights, rp_rule=rp_rule)
              for t in RATCHET_SUBTASKS}
    g, node_offsets = union([builds[t].atg for t in RATCHET_SUBTASKS], name="ratchet_task")
    g.metadata["subtasks"] = list(RATCHET_SUBTASKS)
    offsets = dict(zip(RATCHET_SUBTASKS, node_offsets))
    edge_offsets, e = {}, 0
    main_atg, background_atg, start, end, target, step_edges = {}, {}, {}, {}, {}, {}
    for t in RATCHET_SUBTASKS:
        b, off = builds[t], offsets[t]
        edge_offsets[t] = e
        e += b.atg.num_edges
        step_edges[t] = _name_subtask(g, t, b, off, edge_offsets[t], demos[t][0] if thumbnails else None)
        start[t] = off + b.step_nodes[0]["src"]
        end[t] = off + b.step_nodes[-1]["dst"]
        if "target" in b.step_nodes[0]:
            target[t] = off + b.step_nodes[0]["target"]
        main_atg[t] = g.nodes[start[t]].atg_id
        bg = {g.nodes[off + i].atg_id for i in range(b.atg.num_nodes) if g.nodes[off + i].background}
        background_atg[t] = bg.pop() if bg else None
    chain = [(end[a], start[b]) for a, b in zip(RATCHET_SUBTASKS[:-1], RATCHET_SUBTASKS[1:])]
    for a, b in chain:
        g.add_equivalence(a, b)
    sim = node_similarity(g)
    chain_similarity = []
    for (a, b), nxt in zip(chain, RATCHET_SUBTASKS[1:]):
        cands = [i for i, n in enumerate(g.nodes) if n.atg_id == main_atg[nxt]]
        order = sorted(cands, key=lambda i: -sim[a, i])
        chain_similarity.append({"log_similarity": float(sim[a, b]), "rank": order.index(b) + 1,
                                 "candidates": len(cands)})
    return RatchetATGs(g, builds, offsets, edge_offsets, main_atg, background_atg, start, end, target, step_edges,
                       chain, chain_similarity, holder_node=start["grasp_ratchet"], goal_node=end["return_ratchet"])


# ----------------------------------------------------------------------------------------------- planning


def plan_host(r: RatchetATGs, start: int | None = None, goal: int | None = None) -> list[int] | None:
    """The action edges of a shortest path (host Dijkstra, `atgjax.graph.shortest_path`, equivalences walked),
    default from "ratchet in holder" to "ratchet back in holder after tightening"."""
    return shortest_path(r.atg, r.holder_node if start is None else start, r.goal_node if goal is None else goal)


def _walk_plan(datg, start, goal, equiv_cost, steps: int):
    """`plan_device`'s body: distances to the goal with every valid edge usable, then `steps` next-edge steps."""
    usable = datg.edge_valid
    if datg.has_plan_tables:
        dist, _ = distances_to_goal_tables(datg, goal, usable, equiv_cost)
        nxt = lambda node: next_edge_tables(datg, dist, node, usable, equiv_cost)  # noqa: E731
    else:
        dist = distances_to_goal(datg, goal, usable, equiv_cost)
        nxt = lambda node: next_edge(datg, dist, node, usable, equiv_cost)  # noqa: E731

    def step(node, _):
        edge = nxt(node)
        return jnp.where(edge >= 0, datg.edge_dst[jnp.maximum(edge, 0)], node), edge

    return jax.lax.scan(step, start, None, length=steps)[1]


_walk_plan_jit = jax.jit(_walk_plan, static_argnames=("steps",))


def plan_device(datg, start: int, goal: int, *, equiv_cost: float = 1e-3, max_edges: int | None = None) -> np.ndarray:
    """The action edges of a shortest path by the jitted planner: the distances to `goal` (reverse Bellman-Ford,
    `atgjax.graph.distances_to_goal`; the fused table sweeps when `datg` has plan tables), then the next-edge rule
    (`next_edge`) walked from `start` edge by edge, in one jitted program (compiled once per capacities). Every valid
    edge is usable: the plan of the whole task before any observation (the agent masks a_VV edges by what it sees).

    Returns:
      (max_edges,) int32 edge ids, -1 after the goal (default max_edges = the node capacity).
    """
    steps = int(datg.node_capacity if max_edges is None else max_edges)
    out = _walk_plan_jit(datg, jnp.asarray(start, jnp.int32), jnp.asarray(goal, jnp.int32),
                         jnp.asarray(equiv_cost, jnp.float32), steps=steps)
    return np.asarray(out)


# ----------------------------------------------------------------------------------------------- reports


def _rot_angle(q) -> float:
    """Rotation angle (rad) of a unit quaternion (w, x, y, z), signed by its axis' z (a yaw's sign)."""
    q = np.asarray(q, np.float64)
    q = -q if q[0] < 0 else q
    return float(2.0 * np.arctan2(np.linalg.norm(q[1:]), q[0]) * (1.0 if q[3] >= 0 else -1.0))


def summarize(r: RatchetATGs) -> dict:
    """What the ATGs measure, JSON-able: per subtask its demonstrations, nodes, edges by kind, and the learned
    (distilled) offsets; the chain and its similarity; the planned path.

    Offsets: a_RP position in its reference frame (mm) and its rotation angle about the axis's z sign (deg), with
    the across-demonstration std of the position (mm); a_VV the mean (target -> tool) offset of its valid pairs (mm)
    and their sqrt(var(v, v')) (mm); a_RV the palm offset from its reference features (mm).
    """
    out = {"subtasks": {}, "chain": [], "nodes": r.atg.num_nodes, "edges": r.atg.num_edges,
           "equivalences": len(r.atg.equivalences)}
    for t in RATCHET_SUBTASKS:
        b = r.builds[t]
        nodes = b.atg.nodes
        kinds: dict[str, int] = {}
        for e in b.atg.edges:
            kinds[kind_name(e.kind)] = kinds.get(kind_name(e.kind), 0) + 1
        steps = []
        for s, (act, sel) in enumerate(zip(b.actions, b.selections)):
            kind = kind_name(act.kind)
            rec = {"step": s, "kind": kind, "label": task_spec(t).steps[s].label}
            if kind == "a_RP":
                std_mm = 1e3 * float(np.sqrt(np.asarray(sel.variance_m2)[0]))
                rec.update(offset_mm=(1e3 * np.asarray(act.offset_pos[0])).round(2).tolist(),
                           rotation_deg=round(float(np.degrees(_rot_angle(act.offset_quat[0]))), 2),
                           reference=sel.reference, std_mm=round(std_mm, 3),
                           search=bool(np.any(np.asarray(act.search_cov) != 0)))
            elif kind == "a_VV":
                v = np.asarray(sel.valid)
                mean = (1e3 * np.asarray(sel.offsets)[v].mean(0)).round(2).tolist() if v.any() else None
                rec.update(rule=sel.rule, pairs=int(v.sum()), mean_offset_mm=mean,
                           pair_std_mm=(1e3 * np.sqrt(np.asarray(sel.variance_m2)[v])).round(3).tolist())
            else:
                rec.update(rule=sel.rule, palm_offset_mm=(1e3 * np.asarray(sel.offsets[0])).round(2).tolist(),
                           references=int(np.asarray(sel.valid[0]).sum()))
            steps.append(rec)
        out["subtasks"][t] = {"title": SUBTASK_TITLES[t], "demos": b.n_demos,
                              "main_nodes": sum(not n.background for n in nodes),
                              "background_nodes": sum(n.background for n in nodes), "edges": b.atg.num_edges,
                              "edge_kinds": kinds, "steps": steps}
    for (a, b), simrec in zip(r.chain, r.chain_similarity):
        out["chain"].append({"end": r.atg.nodes[a].name, "start": r.atg.nodes[b].name, "nodes": [a, b], **simrec})
    path = plan_host(r)
    out["plan"] = None if path is None else [{"edge": e, "subtask": r.subtask_of_edge(e),
                                               "kind": kind_name(r.atg.edges[e].kind),
                                               "name": r.atg.edges[e].name.replace("\n", " ")} for e in path]
    return out


def main_graph(r: RatchetATGs, include_background: bool = False) -> ATG:
    """A copy of the graph for drawing: the subtasks' main ATGs (and their background ATGs if asked), renumbered."""
    keep = [i for i, n in enumerate(r.atg.nodes) if include_background or not n.background]
    new = {old: k for k, old in enumerate(keep)}
    g = ATG(r.atg.name, dict(r.atg.metadata))
    for i in keep:
        n = r.atg.nodes[i]
        g.nodes.append(dataclasses.replace(n))
    edge_map = {}
    for i, e in enumerate(r.atg.edges):
        if e.src in new and e.dst in new:
            edge_map[i] = len(g.edges)
            g.edges.append(dataclasses.replace(e, src=new[e.src], dst=new[e.dst]))
    for e in g.edges:
        e.pair = edge_map.get(e.pair, -1)
    g.equivalences = [(new[a], new[b]) for a, b in r.atg.equivalences if a in new and b in new]
    return g


def draw_ratchet_atgs(r: RatchetATGs, path: str | os.PathLike, *, include_background: bool = False,
                      title: str | None = None) -> Path:
    """Draw the five ATGs like 000 Fig. 8 (one row per subtask, a to e; nodes as keyframe thumbnails, edges named
    by action type and demonstration type, the chain's equivalences dotted) to a .png / .svg, atomically."""
    import matplotlib.pyplot as plt

    from atgjax.graph.draw import draw_atg, layout, save_figure

    g = main_graph(r, include_background)
    pos = layout(g)
    xs, ys = [p[0] for p in pos.values()], [p[1] for p in pos.values()]
    size = (2.0 + 2.2 * (max(xs) - min(xs) + 1.8), 1.5 + 1.6 * (max(ys) - min(ys) + 1))
    fig = draw_atg(g, None, figsize=size, title=title or f"The ratchet task's ATGs (000 Fig. 8): "
                   f"{g.num_nodes} aspects, {g.num_edges} actions, {len(g.equivalences)} equivalences")
    ax = fig.axes[0]
    x_min = min(xs)
    ax.set_xlim(x_min - 1.4, ax.get_xlim()[1])
    first = {}
    for i, n in enumerate(g.nodes):  # each subtask's row title left of its first main node
        first.setdefault(n.atg_id, i)
    for t in RATCHET_SUBTASKS:
        i = first.get(r.main_atg[t])
        if i is not None:
            ax.text(x_min - 1.3, pos[i][1], ROW_TITLES[t], fontsize=9, ha="left", va="center", fontweight="bold")
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)


def write_outputs(r: RatchetATGs, out_dir: str | os.PathLike, recorded: dict | None = None) -> dict[str, Path]:
    """Write the drawings, the summary and the graph to `out_dir` (created), each file atomically:
    `ratchet_atgs.png` (Fig. 8: the five main ATGs), `ratchet_atgs_background.png` (with the background ATGs),
    `ratchet_atgs.json` (`summarize`, plus the recording times of `recorded`'s `RecordedSubtask`s when given) and
    `ratchet_atgs.npz` (`atgjax.graph.save_atg`: aspects, actions, thumbnails, equivalences)."""
    from atgjax.utils.io import atomic_write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(r)
    if recorded is not None:
        summary["recording"] = {t: {"demos": len(rec.demos), "seconds": round(rec.seconds, 3),
                                    "physics_s": round(rec.physics_s, 3), "perception_s": round(rec.perception_s, 3),
                                    "perception": rec.demos[0].meta.get("perception")}
                                for t, rec in recorded.items() if hasattr(rec, "seconds")}
    return {"figure": draw_ratchet_atgs(r, out / "ratchet_atgs.png"),
            "figure_background": draw_ratchet_atgs(r, out / "ratchet_atgs_background.png", include_background=True),
            "summary": atomic_write_json(out / "ratchet_atgs.json", summary),
            "atg": save_atg(r.atg, out / "ratchet_atgs.npz")}


__all__ = ["KEYFRAME_NAMES", "RP_RULE", "RatchetATGs", "SUBTASK_TITLES", "build_ratchet_atgs", "build_subtask_atg",
           "cluster_thumbnail", "demonstration_type", "draw_ratchet_atgs", "main_graph", "plan_device", "plan_host",
           "summarize", "write_outputs"]
