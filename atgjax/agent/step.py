"""The agent loop (000 §III-D): observe → Bayes filter → plan_step → controller → physics, one pure step.

    state = init_state(task, n_clusters)
    world, state, info = agent_step(world, state, task, body, cfg)          # one world, unbatched
    world, state, infos = run_episode(world, task, body, cfg, n_steps)      # lax.scan of agent_step
    worlds, states, infos = run_batch(worlds, tasks, body, cfg, n_steps)    # B worlds x their tasks, batched

One step:
  1. observe: `body.observe` (render → plane + clusters → hierarchical features), the clusters' aspects;
  2. the GGD log-likelihood of every cluster against the task's aspect memory (a node's value: its best slot),
     the filter's prediction with the last completed action and its update (`atgjax.graph.filter`), the MAP
     node per cluster (`assign_nodes`: distinct clusters get distinct nodes unless `AgentConfig.distinct_nodes`
     is off);
  3. `atgjax.graph.planner.plan_from_maps`: the first action edge of the shortest path from the MAP nodes to
     the goal, a_VV edges usable only while both their tool and target nodes are MAP nodes, through equivalence
     links between ATGs, with the merge fallback when no MAP node has a path;
  4. the edge's action in closed form (`atgjax.actions.translation`): an a_VV's hand translation from the
     features of the clusters mapped to its tool and target nodes; an a_RP / a_RV's full frame goals
     (`frame_command`: the hand frame's rigid motion, translation `move` and rotation `turn` about its current
     position, and the goal positions of its other frames, e.g. the fingertips of a grip change);
  5. physics: `body.execute(world, decision)` (one rollout of every world per step: `HandBody` follows the
     hand's motion as a screw path, maps fingertip goals to finger targets and updates the grasp weld; a body
     without `execute`, one that only translates, gets `body.move(world, decision.move)`); after an a_RP /
     a_RV also `body.settle`, and the structural search where the task marks the edge.

An a_VV is repeated with a fresh observation at every step (000 §III-A5) until its translation is shorter than
`converged_m`, longer than the last one it executed (the features no longer agree: the servo diverges), its
goals cannot be computed, or `max_repeats` executions. Then it is complete: the filter predicts its outcome
(belief moves along the executed edge) and the same step plans again from that prediction (no new observation
is counted twice) and executes the next edge, e.g. the mating a_RP. An a_RP / a_RV completes in its step; the
next step's filter predicts with it. The state carries what the filter and the repeat rule need.

Batching: `agent_step` and `run_episode` are unbatched (vmap them). Under vmap a `lax.cond` on per-world data
runs both branches, so `run_batch` runs the expensive optional stages (the settling after an a_RP, the
structural search) once per step for the whole batch, only when some world needs them, on a batched
predicate (`jnp.any`): same results as vmapping `run_episode`, less physics. Whatever each world's edge (a_VV
translation, a_RP / a_RV rotation, grip change, nothing), its motion is per-world actuator targets of one
rollout (`body.execute`), so the physics is traced once per step, not once per kind of motion.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from atgjax.actions.translation import IDENTITY_QUAT, FrameCommand, frame_command, vv_translation
from atgjax.actions.types import KIND_RP, KIND_RV, KIND_VV, ActionArrays
from atgjax.agent.hand import ROT_EPS_RAD
from atgjax.agent.task import AgentConfig, Task
from atgjax.aspects import log_likelihood
from atgjax.geometry import se3
from atgjax.graph.filter import map_nodes, predict, update
from atgjax.graph.planner import plan_from_maps
from atgjax.perception import observation_aspects


TIE_TOL = 1e-5  # log-posterior differences below this are ties in `assign_nodes`


@struct.dataclass
class AgentState:
    """What the agent carries from one step to the next (one world).

    Attributes:
      belief: (C, N) float32 posterior over aspect nodes per cluster.
      last_action: `ActionArrays` the last completed action (the filter's a_{t-1}).
      has_action: () bool `last_action` completed after the last filter step (predict with it next).
      edge: () int32 the a_VV edge being repeated (-1 none); repeats: () int32 its executions so far;
      last_size: () float32 its last executed translation, metres (inf: none).
      done: () bool the goal aspect was reached (nothing more is executed).
      step: () int32 steps taken (the observation index).
      track_xyz: (C, 3) float32 each cluster's feature centroid at the last step moved by what the agent
        commanded since (world frame); track_valid: (C,) bool. The next observation's clusters are matched to
        these (`match_clusters`), since segmentation numbers clusters by size and a move can change the order.
      informed: (C,) bool the cluster's belief rests on evidence: some memorised aspect had a finite likelihood
        for it now or at an earlier step of the same (tracked) cluster. Only informed clusters get a MAP node, so
        a cluster that matches nothing in memory (e.g. an empty memory) is never acted on from its flat prior.
    """

    belief: jnp.ndarray
    last_action: ActionArrays
    has_action: jnp.ndarray
    edge: jnp.ndarray
    repeats: jnp.ndarray
    last_size: jnp.ndarray
    done: jnp.ndarray
    step: jnp.ndarray
    track_xyz: jnp.ndarray
    track_valid: jnp.ndarray
    informed: jnp.ndarray


@struct.dataclass
class Decision:
    """What one step commands the body to do (one world).

    The hand (the action's slot 0 frame) moves rigidly by x ↦ R(turn) (x − pivot) + pivot + move (world frame);
    the other frames of an a_RP / a_RV (fingertips) have goal positions. Nothing executed: move 0, turn
    identity, no goal.

    Attributes:
      move: (3,) hand translation, world frame, metres (0: none).
      turn: (4,) hand rotation (w, x, y, z), world frame, about `pivot` (identity: none).
      pivot: (3,) the hand frame's position when observed, world, metres.
      frame_ids: (R,) int32 the executed action's frames (`atgjax.sim.ROBOT_FRAMES` indices);
      goal_pos: (R, 3) their goal positions, world, metres; goal_valid: (R,) bool executed goals.
      settle: () bool an a_RP / a_RV was executed (settle the hand after its move).
      search: () bool the executed edge incorporates the structural search.
      rest: (6,) wrist force / torque before the move (the search's free-hanging reference).
    """

    move: jnp.ndarray
    settle: jnp.ndarray
    search: jnp.ndarray
    rest: jnp.ndarray
    turn: jnp.ndarray
    pivot: jnp.ndarray
    frame_ids: jnp.ndarray
    goal_pos: jnp.ndarray
    goal_valid: jnp.ndarray


def init_state(task: Task, n_clusters: int) -> AgentState:
    """The state before the first step: a uniform belief over the task's valid nodes, no action yet."""
    datg = task.datg
    p = datg.node_valid.astype(jnp.float32) / jnp.maximum(jnp.sum(datg.node_valid), 1)
    act0 = jax.tree_util.tree_map(lambda x: x[0], datg.edge_action)
    f = jnp.asarray(False)
    c = int(n_clusters)
    return AgentState(belief=jnp.tile(p[None, :], (c, 1)), last_action=act0, has_action=f,
                      edge=jnp.asarray(-1, jnp.int32), repeats=jnp.asarray(0, jnp.int32),
                      last_size=jnp.asarray(jnp.inf, jnp.float32), done=f, step=jnp.asarray(0, jnp.int32),
                      track_xyz=jnp.zeros((c, 3), jnp.float32), track_valid=jnp.zeros((c,), bool),
                      informed=jnp.zeros((c,), bool))


def cluster_centroids(obs):
    """(C, 3) mean position of each cluster's valid features (world frame), (C,) bool any valid."""
    w = obs.feature_valid.astype(jnp.float32)
    n = jnp.sum(w, axis=1)
    pts = jnp.where(obs.feature_valid[..., None], obs.feature_xyz, 0.0)  # invalid slots may hold anything
    xyz = jnp.sum(pts, axis=1) / jnp.maximum(n, 1.0)[:, None]
    return xyz, (n > 0) & obs.cluster_valid


def _greedy_pairs(score):
    """(R,) int32 one-to-one assignment of rows to columns of `score` (R, Q), best finite score first (each
    row and column used once); -1 for rows left without a finite score."""
    r, q = score.shape

    def pick(carry, _):
        sc, rows = carry
        flat = jnp.argmax(sc.reshape(-1))
        i, j = flat // q, flat % q
        hit = jnp.isfinite(sc.reshape(-1)[flat])
        rows = jnp.where(hit, rows.at[i].set(j), rows)
        sc = jnp.where(hit, sc.at[i, :].set(-jnp.inf).at[:, j].set(-jnp.inf), sc)
        return (sc, rows), None

    (_, rows), _ = jax.lax.scan(pick, (score, jnp.full((r,), -1, jnp.int32)), None, length=r)
    return rows


def match_clusters(xyz, valid, track_xyz, track_valid):
    """(C,) int32 for each new cluster the tracked cluster it continues (its row of the carried belief), -1 new.

    Nearest tracked centroid, one-to-one: with C = 2 the better of the two assignments by summed distance, with
    C > 2 greedy (closest pair first). Before anything is tracked every cluster continues its own slot.
    """
    c = xyz.shape[0]
    d = jnp.linalg.norm(xyz[:, None, :] - track_xyz[None, :, :], axis=-1)
    ok = valid[:, None] & track_valid[None, :]
    d = jnp.where(ok, d, jnp.inf)
    if c == 2:
        keep = jnp.where(ok[0, 0], d[0, 0], 0.0) + jnp.where(ok[1, 1], d[1, 1], 0.0)
        swap = jnp.where(ok[0, 1], d[0, 1], 0.0) + jnp.where(ok[1, 0], d[1, 0], 0.0)
        use_swap = (swap < keep) & (ok[0, 1] | ok[1, 0])
        perm = jnp.where(use_swap, jnp.asarray([1, 0]), jnp.asarray([0, 1]))
    else:
        perm = _greedy_pairs(-d)
        taken = jnp.zeros((c + 1,), bool).at[jnp.where(perm >= 0, perm, c)].set(True)[:c]
        # clusters without a tracked partner keep their own slot when it is free (else start afresh)
        perm = jnp.where((perm < 0) & ~taken, jnp.arange(c), perm)
    return jnp.where(jnp.any(track_valid), perm, jnp.arange(c)).astype(jnp.int32)


def node_loglik(slot_loglik, bank_node, bank_valid, n_nodes: int):
    """(C, S) log-likelihood per bank slot → (C, N) per node: the best slot remembering that node (−inf: none)."""
    slot_loglik = jnp.where(bank_valid[None, :], slot_loglik, -jnp.inf)
    node = jnp.where(bank_valid & (bank_node >= 0), bank_node, n_nodes)  # unused slots go to a dropped segment
    out = jax.vmap(lambda r: jax.ops.segment_max(r, node, num_segments=n_nodes + 1))(slot_loglik)
    return out[:, :n_nodes]


def assign_nodes(belief, cluster_valid, distinct: bool = True):
    """(C,) int32 MAP node per cluster (−1: invalid cluster or no node with belief left).

    distinct=False: the filter's per-cluster argmax. distinct=True: clusters are distinct objects, so no two
    share a node: with C = 2 the exact joint MAP (the best pair of distinct nodes by summed log posterior, else
    the more probable single cluster), with C > 2 greedy (the most probable (cluster, node) pair first).
    """
    if not distinct:
        return map_nodes(belief, cluster_valid)
    logp = jnp.where(cluster_valid[:, None] & (belief > 0), jnp.log(jnp.where(belief > 0, belief, 1.0)), -jnp.inf)
    c, n = logp.shape
    if c == 2:
        pair = logp[0][:, None] + logp[1][None, :]
        pair = jnp.where(jnp.eye(n, dtype=bool), -jnp.inf, pair)
        flat = jnp.argmax(pair.reshape(-1))
        both = jnp.isfinite(pair.reshape(-1)[flat])
        best = jnp.argmax(logp, axis=1)
        top = jnp.max(logp, axis=1)
        single0 = top[0] >= top[1] - TIE_TOL  # near-ties go to the lower cluster (batching rounds differently)
        one = jnp.where(single0, jnp.stack([best[0], -1]), jnp.stack([-1, best[1]]))
        one = jnp.where(jnp.isfinite(jnp.max(top)), one, jnp.asarray([-1, -1]))
        return jnp.where(both, jnp.stack([flat // n, flat % n]), one).astype(jnp.int32)

    return _greedy_pairs(logp).astype(jnp.int32)


def _edge_action(datg, edge):
    return jax.tree_util.tree_map(lambda x: x[jnp.maximum(edge, 0)], datg.edge_action)


def vv_clusters(datg, edge, maps):
    """The clusters an a_VV edge acts on: (tool cluster, target cluster, both found).

    The two edges of an a_VV (`ATG.add_visual_visual`) are tool → interaction (the lower id of the pair) and
    target → interaction; the tool cluster is the one whose MAP node is the tool edge's source.
    """
    e = jnp.maximum(edge, 0)
    pair = jnp.maximum(datg.edge_pair[e], 0)
    tool_node = datg.edge_src[jnp.minimum(e, pair)]
    target_node = datg.edge_src[jnp.maximum(e, pair)]
    is_tool, is_target = maps == tool_node, maps == target_node
    return (jnp.argmax(is_tool).astype(jnp.int32), jnp.argmax(is_target).astype(jnp.int32),
            jnp.any(is_tool) & jnp.any(is_target) & (datg.edge_pair[e] >= 0))


def edge_frames(datg, edge, obs) -> FrameCommand:
    """The `FrameCommand` of executing a_RP / a_RV `edge` once from observation `obs` (all clusters' features
    and the robot frames, world frame); ok = False for an a_VV or no edge."""
    act = _edge_action(datg, edge)
    quat = jax.vmap(se3.mat_to_quat)(obs.frame_rot)
    fc = frame_command(act, obs.feature_ids.reshape(-1, 3), obs.feature_xyz.reshape(-1, 3),
                       obs.feature_valid.reshape(-1), obs.frame_pos, quat)
    return fc.replace(ok=fc.ok & (edge >= 0))


def edge_command(datg, edge, maps, obs, cfg: AgentConfig):
    """The hand translation (3,) of executing `edge` once from observation `obs`, whether its goal could be
    computed, its length, and the edge's `FrameCommand` (`edge_frames`: its rotation and other frames' goals).
    a_VV: from the clusters mapped to its tool and target nodes (`vv_clusters`)."""
    act = _edge_action(datg, edge)
    tc, gc, found = vv_clusters(datg, edge, maps)
    tool = (obs.feature_ids[tc], obs.feature_xyz[tc], obs.feature_valid[tc])
    target = (obs.feature_ids[gc], obs.feature_xyz[gc], obs.feature_valid[gc])
    vv_delta, vv_ok, _ = vv_translation(act, tool, target, cfg.combine, cfg.consensus_m)
    fc = edge_frames(datg, edge, obs)
    is_vv = act.kind == KIND_VV
    delta = jnp.where(is_vv, vv_delta, fc.move)
    ok = (edge >= 0) & jnp.where(is_vv, vv_ok & found, fc.ok)
    delta = jnp.where(ok, delta, 0.0)
    return delta, ok, jnp.linalg.norm(delta), fc


def decide(world, state: AgentState, task: Task, body, cfg: AgentConfig):
    """Steps 1–4 of one agent step (no physics): (Decision, new AgentState, info dict)."""
    datg, fp = task.datg, task.planner.filter
    n = datg.node_capacity
    obs = body.observe(world, state.step)
    slot_ll = log_likelihood(observation_aspects(obs), task.bank, task.likelihood)  # (C, S)
    node_ll = node_loglik(slot_ll, task.bank.node_id, task.bank.valid, n)
    xyz, cvalid = cluster_centroids(obs)
    perm = match_clusters(xyz, cvalid, state.track_xyz, state.track_valid)
    fresh = init_state(task, state.belief.shape[0]).belief
    carried = jnp.where((perm >= 0)[:, None], state.belief[jnp.maximum(perm, 0)], fresh)
    prior = jnp.where(state.has_action, predict(carried, datg, state.last_action, fp), carried)
    belief, _ = update(prior, node_ll, obs.cluster_valid)
    recognized = obs.cluster_valid & jnp.any(jnp.isfinite(node_ll), axis=1)
    informed = recognized | (obs.cluster_valid & (perm >= 0) & state.informed[jnp.maximum(perm, 0)])
    maps = assign_nodes(belief, informed, cfg.distinct_nodes)
    eq = task.planner.equiv_cost
    p1 = plan_from_maps(datg, maps, task.goal, eq, task.fallback)
    edge1 = p1["edge"]
    act1 = _edge_action(datg, edge1)
    d1, ok1, size1, fc1 = edge_command(datg, edge1, p1["maps"], obs, cfg)
    is_vv1 = (edge1 >= 0) & (act1.kind == KIND_VV)
    pair1 = datg.edge_pair[jnp.maximum(edge1, 0)]
    same = (state.edge >= 0) & ((edge1 == state.edge) | (pair1 == state.edge))
    repeats = jnp.where(same, state.repeats, 0)
    last = jnp.where(same, state.last_size, jnp.inf)
    max_rep = act1.max_repeats if cfg.max_repeats == 0 else jnp.asarray(cfg.max_repeats, jnp.int32)
    vv_stop = is_vv1 & (~ok1 | (size1 < cfg.converged_m) | (size1 > last) | (repeats >= max_rep))
    # A completed a_VV: predict its outcome, plan again from the prediction (the same observation).
    belief2 = jnp.where(vv_stop, predict(belief, datg, act1, fp), belief)
    maps2 = jnp.where(vv_stop, assign_nodes(belief2, informed, cfg.distinct_nodes), maps)
    p2 = plan_from_maps(datg, maps2, task.goal, eq, task.fallback)
    d2, ok2, _, fc2 = edge_command(datg, p2["edge"], p2["maps"], obs, cfg)
    edge = jnp.where(vv_stop, p2["edge"], edge1)
    act = _edge_action(datg, edge)
    kind = jnp.where(edge >= 0, act.kind, -1)
    delta, ok = jnp.where(vv_stop, d2, d1), jnp.where(vv_stop, ok2, ok1)
    is_vv = kind == KIND_VV
    # never start a second a_VV in the step that completed one (it is taken up, re-observed, next step)
    execute = ~state.done & ok & ~(vv_stop & is_vv)
    frame_act = execute & ((kind == KIND_RP) | (kind == KIND_RV))
    vv_exec = execute & is_vv
    move = jnp.where(vv_exec, cfg.gain * delta, jnp.where(frame_act, delta, 0.0))
    fc = jax.tree_util.tree_map(lambda a, b: jnp.where(vv_stop, a, b), fc2, fc1)
    turn = jnp.where(frame_act, fc.turn, jnp.asarray(IDENTITY_QUAT, jnp.float32))
    rotates = se3.quat_angle(turn) > ROT_EPS_RAD
    at_goal = jnp.where(vv_stop, p2["at_goal"], p1["at_goal"])
    new = AgentState(
        belief=belief2, last_action=jax.tree_util.tree_map(lambda a, b: jnp.where(frame_act, a, b), act,
                                                           state.last_action),
        has_action=frame_act, edge=jnp.where(vv_exec, edge, -1).astype(jnp.int32),
        repeats=jnp.where(vv_exec, repeats + 1, 0).astype(jnp.int32),
        last_size=jnp.where(vv_exec, jnp.linalg.norm(delta), jnp.inf).astype(jnp.float32),
        done=state.done | at_goal, step=state.step + 1, track_xyz=xyz, track_valid=cvalid, informed=informed)
    # the acting cluster moves with the hand: the a_VV's tool cluster, else the cluster the plan acted from
    tc, _, _ = vv_clusters(datg, edge, jnp.where(vv_stop, p2["maps"], p1["maps"]))
    mover = jnp.where(is_vv, tc, jnp.where(vv_stop, p2["cluster"], p1["cluster"]))
    moved = (jnp.arange(xyz.shape[0]) == mover)[:, None] & execute
    turned = (xyz - fc.pivot[None, :]) @ se3.quat_to_mat(turn).T + (fc.pivot + move)[None, :]
    carried = jnp.where(rotates, turned, xyz + move[None, :])  # a translation exactly as commanded
    new = new.replace(track_xyz=jnp.where(moved, carried, xyz).astype(jnp.float32))
    search = frame_act & task.edge_search[jnp.maximum(edge, 0)]
    dec = Decision(move=move, settle=frame_act, search=search, rest=body.wrist(world), turn=turn, pivot=fc.pivot,
                   frame_ids=fc.frame_ids, goal_pos=fc.goal_pos, goal_valid=fc.goal_valid & frame_act)
    info = {"map_nodes": maps2, "edge": jnp.where(execute, edge, -1).astype(jnp.int32),
            "kind": jnp.where(execute, kind, -1),
            "planned_edge": edge1, "vv_ok": jnp.where(is_vv1, ok1, False), "vv_completed": vv_stop,
            "move": move, "at_goal": at_goal, "merged": jnp.where(vv_stop, p2["merged"], p1["merged"]),
            "cost": jnp.where(vv_stop, p2["cost"], p1["cost"]), "n_valid_clusters": jnp.sum(obs.cluster_valid),
            "command_m": size1, "repeats": repeats, "last_m": last,
            "turn_rad": jnp.where(rotates, se3.quat_angle(turn), 0.0)}
    return dec, new, info


def execute(body, world, dec: Decision):
    """The body's physics of one decision: `body.execute(world, dec) -> (world, extra info dict)` where the
    body has it (full frame motion), else `body.move(world, dec.move)` (a body that only translates)."""
    if hasattr(body, "execute"):
        return body.execute(world, dec)
    return body.move(world, dec.move), {}


def act(world, dec: Decision, body):
    """Step 5 for one world: execute, then (real branches when unbatched) settle and search.
    Returns (world, the search's state or None, the body's extra info)."""
    world, extra = execute(body, world, dec)
    world = jax.lax.cond(dec.settle, body.settle, lambda w: w, world)
    if body.has_search:
        world, sstate = jax.lax.cond(dec.search, lambda w: body.run_search(w, dec.rest, True),
                                     lambda w: (w, body.search_idle(w)), world)
        return world, sstate, extra
    return world, None, extra


def agent_step(world, state: AgentState, task: Task, body, cfg: AgentConfig):
    """One step for one world: observe → filter → plan → controller → physics. Returns (world, state, info);
    info also holds the structural search's state ("search", when the body has a search) of this step and the
    body's own record of its execution (`HandBody.execute`: "hand_path", "rotated", "grasped")."""
    dec, state, info = decide(world, state, task, body, cfg)
    world, sstate, extra = act(world, dec, body)
    info = {**info, **extra}
    if sstate is not None:
        info = {**info, "search": sstate}
    return world, state, info


def run_episode(world, task: Task, body, cfg: AgentConfig, n_steps: int, probe: Callable | None = None,
                state: AgentState | None = None):
    """`n_steps` agent steps as one `lax.scan` for one world (vmap it over worlds / tasks).

    Args:
      probe: optional `probe(world) -> pytree`, evaluated before every step's action (e.g. an evaluation
        metric from the simulator's ground truth, which the agent never reads); returned per step in info.
      state: the start state (default `init_state(task, body.pcfg.max_clusters)`).

    Returns:
      (world, final AgentState, info with a leading (n_steps,) axis).
    """
    state = init_state(task, body.pcfg.max_clusters) if state is None else state

    def body_fn(carry, _):
        w, s = carry
        extra = {} if probe is None else {"probe": probe(w)}
        w, s, info = agent_step(w, s, task, body, cfg)
        return (w, s), {**info, **extra}

    (world, state), infos = jax.lax.scan(body_fn, (world, state), None, length=int(n_steps))
    return world, state, infos


def _select(mask, a, b):
    """Per world: a where mask (B,), else b (pytrees with a leading batch axis)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


def run_batch(worlds, tasks: Task, body, cfg: AgentConfig, n_steps: int, probe: Callable | None = None):
    """`run_episode` for B worlds, world b under task b (tasks stacked (B, ...), e.g. `stack_tasks` tiled), with
    the settling and the search run for the whole batch only in steps where some world needs them.

    Returns: (worlds, states, info with leading (n_steps, B) axes) — equal to vmapping `run_episode`.
    """
    states = jax.vmap(lambda t: init_state(t, body.pcfg.max_clusters))(tasks)
    has_search = body.has_search

    def body_fn(carry, _):
        ws, ss = carry
        extra = {} if probe is None else {"probe": jax.vmap(probe)(ws)}
        decs, ss, infos = jax.vmap(lambda w, s, t: decide(w, s, t, body, cfg))(ws, ss, tasks)
        ws, executed = jax.vmap(lambda w, d: execute(body, w, d))(ws, decs)  # one rollout, per-world targets
        infos = {**infos, **executed}
        ws = jax.lax.cond(jnp.any(decs.settle), lambda x: _select(decs.settle, jax.vmap(body.settle)(x), x),
                          lambda x: x, ws)
        if has_search:
            idle = jax.vmap(body.search_idle)(ws)

            def searched(x):
                y, st = jax.vmap(lambda w, r: body.run_search(w, r, True))(x, decs.rest)
                return _select(decs.search, y, x), _select(decs.search, st, idle)

            ws, sstate = jax.lax.cond(jnp.any(decs.search), searched, lambda x: (x, idle), ws)
            infos = {**infos, "search": sstate}
        return (ws, ss), {**infos, **extra}

    (worlds, states), infos = jax.lax.scan(body_fn, (worlds, states), None, length=int(n_steps))
    return worlds, states, infos
