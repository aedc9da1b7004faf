"""Planning on an ATG (ICRA'17 §III-D): Bayes filter → MAP aspect per cluster → first edge of the shortest
path to the goal aspect → that action's goals.

Shortest paths on the device are a reverse Bellman-Ford: distances to the goal relaxed over all padded edges
(one scatter-min by source a sweep), FIRST_SWEEPS sweeps, then SWEEPS_PER_CHECK per `while_loop` iteration
until a sweep changes nothing (at most N − 1 sweeps; in practice the hop depth of the graph). Each loop test
is a device → host round trip on a GPU, hence the large first block. Equivalence links between ATGs are
extra links in both directions with a small cost `equiv_cost`; the next action walks through them to the first
action edge.
A visual-visual edge is usable only while both its tool and target aspects are MAP nodes of some cluster.

Fused planner (`atgjax.graph.fused`): when the `DeviceATG` carries planning tables (`with_plan_tables`), the
same plan runs as a few dense fused ops: the filter's segment sums become row sums over per-node tables, the
distances are exactly `datg.plan_sweeps` dense min-plus sweeps, all unrolled (a provable bound computed when
the tables are built: `atgjax.graph.tables.sweep_bound`) and one more sweep whose "nothing changed" is returned
as `PlanResult.converged` instead of being tested on the host (no device -> host round trip). Same results as
the scatter planner whenever `converged` (always, for the frozen costs and the equivalence cost of the bound).

One production path per backend (`atgjax bench plan`, docs/benchmarks.md, 2026-12-13): on the CPU the scatter
planner (plain `freeze`; in-jit 0.010 / 0.21 / 4.75 ms per step at 31 / 10^3 / 10^4 nodes vs 0.097 / 0.89 /
29.7 ms for the unrolled table sweeps), on a GPU the fused planner (`with_plan_tables`; H100 in-jit 0.047 /
0.063 / 0.087 ms vs 0.085 / 0.137 / 0.187 ms for the scatter planner). Which one runs follows from the
`DeviceATG` the caller builds. The other sweep forms bench_plan times are `atgjax._reference.planner_variants`,
which run through `plan_from_maps(..., distances=)`.

`plan_step` is jitted once per set of capacities: goal, belief, observations, bank contents, graph contents
and parameters are all array arguments, so changing them does not recompile.
`shortest_path` is the plain-Python (Dijkstra) host helper over an `ATG`.
"""

from __future__ import annotations

import heapq

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.actions.potentials import Goals, action_goals
from atgjax.actions.types import KIND_VV, ActionArrays
from atgjax.graph.device import DeviceATG
from atgjax.graph.filter import FilterParams, filter_step

from atgjax.graph.fused import (  # noqa: F401  (re-exported: the fused planner's public helpers)
    MAX_EQUIV_HOPS,
    _table_costs,
    _table_distances,
    _table_next_edge,
    _walk,
    distances_to_goal_tables,
    next_edge_tables,
)


@struct.dataclass
class PlannerParams:
    """Planner constants (arrays: no recompiles). filter: FilterParams; equiv_cost: () cost of one
    equivalence link (small, so real action counts dominate but equivalences never form free cycles)."""

    filter: FilterParams
    equiv_cost: jnp.ndarray

    @classmethod
    def default(cls, action_sigma=0.02, stay_weight=0.0, equiv_cost=1e-3) -> "PlannerParams":
        return cls(FilterParams.default(action_sigma, stay_weight), jnp.asarray(equiv_cost, jnp.float32))


@struct.dataclass
class PlanObservation:
    """What one time step observes (C clusters, S bank slots, M features, F robot frames).

    Attributes:
      loglik: (C, S) float32 log p(z_c | bank slot s) (e.g. `atgjax.aspects.log_likelihood`).
      cluster_valid: (C,) bool cluster observed.
      feature_ids: (M, 3) int32, feature_xyz: (M, 3) metres, feature_valid: (M,) bool: the observed features
        of all clusters, in the frame of the robot frames below (used for the action's goals).
      frame_pos: (F, 3) robot frame positions, metres; frame_quat: (F, 4) (w, x, y, z).
    """

    loglik: jnp.ndarray
    cluster_valid: jnp.ndarray
    feature_ids: jnp.ndarray
    feature_xyz: jnp.ndarray
    feature_valid: jnp.ndarray
    frame_pos: jnp.ndarray
    frame_quat: jnp.ndarray


@struct.dataclass
class PlanResult:
    """Output of `plan_step`.

    Attributes:
      belief: (C, N) posterior per cluster.  map_nodes: (C,) int32 MAP node (−1: cluster not observed).
      edge_id: () int32 the next action edge (−1: at the goal or no path).
      cluster: () int32 the cluster whose MAP node is nearest the goal (−1 if none reaches it).
      cost: () float32 path cost from that MAP node to the goal (inf: no path).
      at_goal: () bool a MAP node is the goal (or equivalent to it at zero action cost).
      goals: `Goals` of the next action (all invalid when edge_id = −1).
      search_cov: (3, 3) float32 the next action's structural-search covariance Σ (add the noise with
        `atgjax.actions.structural_search(key, goals, search_cov)` each control step).
      dist: (N,) float32 cost-to-goal of every node under the current usable-edge mask.
      converged: () bool the distances are the Bellman-Ford fixed point (always True for the scatter
        planner, which loops until it is; the fused planner checks its static sweep count).
    """

    belief: jnp.ndarray
    map_nodes: jnp.ndarray
    edge_id: jnp.ndarray
    cluster: jnp.ndarray
    cost: jnp.ndarray
    at_goal: jnp.ndarray
    goals: Goals
    search_cov: jnp.ndarray
    dist: jnp.ndarray
    converged: jnp.ndarray


def _links(datg: DeviceATG, edge_usable, equiv_cost):
    """All planning links: action edges (ids 0..E−1), then equivalences a→b, then b→a."""
    src = jnp.concatenate([datg.edge_src, datg.equiv_a, datg.equiv_b])
    dst = jnp.concatenate([datg.edge_dst, datg.equiv_b, datg.equiv_a])
    eq_cost = jnp.where(datg.equiv_valid, equiv_cost, jnp.inf)
    cost = jnp.concatenate([jnp.where(edge_usable, datg.edge_cost, jnp.inf), eq_cost, eq_cost])
    return src, dst, cost


# Sweeps before the first convergence test, and per test after it. Each test is a `while_loop` predicate,
# which on a GPU costs a device -> host round trip, so the first block covers the hop depth of typical
# ATGs (about 20 at 10^3 nodes, 27 at 10^4 for the benchmark graphs) in one go.
FIRST_SWEEPS = 16
SWEEPS_PER_CHECK = 8


def _sweep(dist, src, dst, cost):
    """One Jacobi Bellman-Ford sweep toward the goal: d(u) <- min(d(u), min_{links u->v} cost + d(v)), as one
    scatter-min over the links."""
    return dist.at[src].min(cost + dist[dst], mode="drop")


def distances_to_goal(datg: DeviceATG, goal, edge_usable=None, equiv_cost=1e-3, unroll: int | None = None,
                      first: int | None = None):
    """(N,) shortest-path cost from every node to `goal` (inf where unreachable), reverse Bellman-Ford.

    `first` sweeps (default FIRST_SWEEPS) run unconditionally, then blocks of `unroll` sweeps (default
    SWEEPS_PER_CHECK) while the last sweep still lowered a distance (a sweep that changes nothing is the
    fixed point, so the result is exact; at most N - 1 sweeps ever change anything). Costs are > 0.

    Args:
      datg: the graph; goal: () int32 goal node; edge_usable: (E,) bool (default: valid edges);
      equiv_cost: () cost of an equivalence link; unroll, first: static sweep counts (see above).
    """
    n = datg.node_capacity
    unroll = SWEEPS_PER_CHECK if unroll is None else max(1, int(unroll))
    first = FIRST_SWEEPS if first is None else max(1, int(first))
    first = min(first, n)  # more than N sweeps can change nothing
    usable = datg.edge_valid if edge_usable is None else edge_usable & datg.edge_valid
    src, dst, cost = _links(datg, usable, jnp.asarray(equiv_cost, jnp.float32))
    goal = jnp.asarray(goal, jnp.int32)
    dist0 = jnp.where((jnp.arange(n) == goal) & datg.node_valid, 0.0, jnp.inf).astype(jnp.float32)

    def sweeps(dist, k):
        """k sweeps; also returns whether the last one changed anything."""
        prev = dist
        for _ in range(k):
            prev, dist = dist, _sweep(dist, src, dst, cost)
        return dist, jnp.any(dist < prev)

    dist, changed = sweeps(dist0, first)

    def body(state):
        dist, _, it = state
        dist, changed = sweeps(dist, unroll)
        return dist, changed, it + unroll

    def cond(state):
        return state[1] & (state[2] < n)

    dist, _, _ = jax.lax.while_loop(cond, body, (dist, changed, jnp.asarray(first, jnp.int32)))
    return dist


def usable_edges(datg: DeviceATG, observed) -> jnp.ndarray:
    """(E,) bool: valid edges, an a_VV edge blocked while its source node is observed and its partner's is not.

    An a_VV is two paired edges, tool → interaction and target → interaction (`ATG.add_visual_visual`). The edge
    about to be executed starts at an observed node and needs the other object's aspect observed too (both
    feature sets are what the action servoes on, 000 §III-A5). An a_VV whose source is not observed lies further
    along a path (e.g. the put-back a_VV of the ratchet task, planned from the ratchet still in its holder): it
    is planned through, and checked when the agent gets there. (`vv_edge_usable` is the host form.)

    Args: observed: (N,) bool nodes that are currently the MAP aspect of some cluster.
    """
    pair = jnp.clip(datg.edge_pair, 0, datg.edge_capacity - 1)
    partner_src = datg.edge_src[pair]
    vv_ok = (~observed[datg.edge_src] | observed[partner_src]) & (datg.edge_pair >= 0)
    return datg.edge_valid & ((datg.edge_kind != KIND_VV) | vv_ok)


def vv_edge_usable(atg, edge_id: int, observed) -> bool:
    """Host form of `usable_edges` for one edge of an `ATG`: True for a non-a_VV edge or `observed` None; an
    a_VV edge is blocked while its source is in `observed` and its partner's source is not."""
    e = atg.edges[int(edge_id)]
    if e.kind != KIND_VV or observed is None:
        return True
    if e.pair < 0:
        return False
    return e.src not in observed or atg.edges[e.pair].src in observed


def next_edge(datg: DeviceATG, dist, start, edge_usable, equiv_cost):
    """First action edge on a shortest path from `start` to the goal (walking through equivalence links).

    Every node's best outgoing link (least cost + dist, ties to the lowest link id: action edges first)
    is found at once by two segment minima; the walk through at most MAX_EQUIV_HOPS equivalence links is
    then a short chain of scalar gathers (one fused kernel, no loop).

    Returns () int32 edge id, −1 when `start` is the goal (dist 0 through equivalences only) or unreachable.
    """
    src, dst, cost = _links(datg, edge_usable & datg.edge_valid, jnp.asarray(equiv_cost, jnp.float32))
    score = cost + dist[dst]
    n, n_edges, n_links = datg.node_capacity, datg.edge_capacity, src.shape[0]
    best_score = jax.ops.segment_min(score, src, num_segments=n)  # (N,) inf: no usable link
    link_id = jnp.arange(n_links, dtype=jnp.int32)
    best_link = jax.ops.segment_min(jnp.where(score == best_score[src], link_id, n_links), src, num_segments=n)
    best_link = jnp.clip(best_link, 0, n_links - 1).astype(jnp.int32)

    return _walk(start, n, n_edges, best_link, dst[best_link], best_score, dist)


def _distances(datg: DeviceATG, goal, usable, equiv_cost, ctab):
    """The production distances to `goal` under the usable-edge mask: (dist (N,), converged ()). With plan tables
    the fused unrolled table sweeps (`ctab` (N, D) their link costs), else the scatter planner."""
    if datg.has_plan_tables:
        return _table_distances(datg, goal, ctab, datg.plan_sweeps)
    return distances_to_goal(datg, goal, usable, equiv_cost), jnp.asarray(True)


def plan_from_maps(datg: DeviceATG, maps, goal, equiv_cost, fallback=None, *, distances=None):
    """The planner's decision for given MAP nodes: the first action edge of the shortest path to `goal`.

    An a_VV edge starting at a MAP node is usable only while its partner's source is a MAP node too
    (`usable_edges`). The
    cluster whose MAP node is nearest the goal acts. When no MAP node reaches the goal and `fallback` is given,
    each MAP node is replaced by its fallback node (the merge of similar nodes, 000 §III-D: plan from the most
    similar node that has a path; `atgjax.agent.task.fallback_nodes` builds the table on the host).

    Args:
      datg: the graph; maps: (C,) int32 MAP node per cluster (-1: cluster not observed); goal: () int32;
      equiv_cost: () cost of an equivalence link; fallback: (N,) int32 or None (-1: no fallback).
      distances: None (production: `_distances`) or a function (datg, goal, usable (E,), equiv_cost, ctab) ->
        (dist (N,), converged ()), ctab the (N, D) table link costs or None without tables: another sweep form
        (`atgjax._reference.planner_variants`, for tests and benchmarks). Static.

    Returns:
      dict: edge () int32 (-1: at the goal or no path), cluster () int32 (-1: none reaches the goal), start
      () int32 the node planned from, cost () float32, at_goal () bool, merged () bool (the fallback was used),
      dist (N,) float32, converged () bool, usable (E,) bool, maps (C,) int32 the MAP nodes planned with (the
      fallback nodes when merged: an action's clusters are looked up in these).
    """
    n = datg.node_capacity
    observed = jnp.any(jnp.arange(n, dtype=jnp.int32)[None, :] == maps[:, None], axis=0)  # maps = -1: none
    usable = usable_edges(datg, observed)
    ctab = _table_costs(datg, usable, equiv_cost) if datg.has_plan_tables else None
    dist, converged = (_distances if distances is None else distances)(datg, goal, usable, equiv_cost, ctab)

    def nearest(nodes):
        d = jnp.where(nodes >= 0, dist[jnp.clip(nodes, 0, n - 1)], jnp.inf)
        c = jnp.argmin(d).astype(jnp.int32)
        return c, d[c]

    cluster, cost = nearest(maps)
    reachable = jnp.isfinite(cost)
    start = jnp.where(reachable, maps[cluster], -1)
    if datg.has_plan_tables:
        edge = _table_next_edge(datg, dist, start, ctab)
    else:
        edge = next_edge(datg, dist, start, usable, equiv_cost)
    out = {"edge": edge, "cluster": jnp.where(reachable, cluster, -1), "start": start, "cost": cost,
           "at_goal": reachable & (edge < 0), "merged": jnp.asarray(False), "dist": dist, "converged": converged,
           "usable": usable, "maps": maps}
    if fallback is None:
        return out
    # The merge: each MAP node stands for its fallback node (which then counts as observed, so an a_VV between
    # merged nodes is usable); taken only when no MAP node reaches the goal itself.
    alt = jnp.where(maps >= 0, fallback[jnp.clip(maps, 0, n - 1)], -1).astype(jnp.int32)
    alt_out = plan_from_maps(datg, alt, goal, equiv_cost, None, distances=distances)
    merged = ~reachable & jnp.isfinite(alt_out["cost"])
    out = jax.tree_util.tree_map(lambda a, b: jnp.where(merged, a, b), alt_out, out)
    return {**out, "merged": merged}


def _plan_step(datg: DeviceATG, belief, obs: PlanObservation, last_action: ActionArrays, has_action, goal,
               params: PlannerParams, distances=None) -> PlanResult:
    """`plan_step`'s body (unjitted; `distances` as in `plan_from_maps`)."""
    belief, maps = filter_step(belief, datg, obs.loglik, obs.cluster_valid, last_action, has_action, params.filter)
    p = plan_from_maps(datg, maps, goal, params.equiv_cost, None, distances=distances)
    edge = p["edge"]
    act = jax.tree.map(lambda x: x[jnp.maximum(edge, 0)], datg.edge_action)
    goals = action_goals(act, obs.feature_ids, obs.feature_xyz, obs.feature_valid, obs.frame_pos, obs.frame_quat)
    goals = goals.replace(valid=goals.valid & (edge >= 0), orient_valid=goals.orient_valid & (edge >= 0))
    return PlanResult(belief=belief, map_nodes=maps, edge_id=edge, cluster=p["cluster"], cost=p["cost"],
                      at_goal=p["at_goal"], goals=goals, search_cov=jnp.where(edge >= 0, act.search_cov, 0.0),
                      dist=p["dist"], converged=p["converged"])


_plan_step_jit = jax.jit(_plan_step)
_DEFAULTS: list = []


def _default_params() -> PlannerParams:
    """`PlannerParams.default()`, built once (three host -> device transfers saved per call)."""
    if not _DEFAULTS:
        _DEFAULTS.append(PlannerParams.default())
    return _DEFAULTS[0]


def _check_inputs(datg, belief, obs, goal, check_loglik=True):
    """Host-boundary shape checks (skipped for traced values)."""
    if not isinstance(datg, DeviceATG):
        raise TypeError(f"datg: expected a DeviceATG (ATG.freeze()), got {type(datg).__name__}")
    n = datg.node_capacity
    if belief.ndim != 2 or belief.shape[1] != n:
        raise ValueError(f"belief: expected shape (C, {n}), got {tuple(belief.shape)}")
    c = belief.shape[0]
    if obs.cluster_valid.shape != (c,):
        raise ValueError(f"obs.cluster_valid: expected shape ({c},), got {tuple(obs.cluster_valid.shape)}")
    if check_loglik and (obs.loglik.ndim != 2 or obs.loglik.shape[0] != c):
        raise ValueError(f"obs.loglik: expected shape ({c}, S), got {tuple(obs.loglik.shape)}")
    if isinstance(goal, (int, np.integer)) and not 0 <= int(goal) < n:
        raise ValueError(f"goal: expected a node id in [0, {n}), got {goal}")


def plan_step(datg: DeviceATG, belief, obs: PlanObservation, last_action: ActionArrays, has_action, goal,
              params: PlannerParams | None = None) -> PlanResult:
    """One jitted planning step (ICRA'17 §III-D).

    Args:
      datg: `DeviceATG` (N nodes, E edges).
      belief: (C, N) p(x_{t−1}) per cluster (`uniform_belief` at t = 0).
      obs: `PlanObservation` (per-cluster log-likelihoods over bank slots, observed features, robot frames).
      last_action: `ActionArrays` of the executed action a_{t−1} (the graph's action capacity).
      has_action: () bool; False skips the prediction step (t = 0).
      goal: () int32 goal node.
      params: `PlannerParams` (default constants).

    Returns:
      `PlanResult` (belief, map_nodes, edge_id, goals, ...). Never recompiles for new contents.
    """
    params = _default_params() if params is None else params
    _check_inputs(datg, belief, obs, goal)
    return _plan_step_jit(datg, belief, obs, last_action, jnp.asarray(has_action, bool),
                          jnp.asarray(goal, jnp.int32), params)


@jax.jit
def _plan_step_aspects_jit(datg, bank, belief, aspects, obs, last_action, has_action, goal, params, lik_params):
    from atgjax.aspects.likelihood import _log_likelihood_jit

    loglik = _log_likelihood_jit(aspects, bank.slots, bank.valid, lik_params)
    return _plan_step(datg, belief, obs.replace(loglik=loglik), last_action, has_action, goal, params)


def plan_step_aspects(datg: DeviceATG, bank, belief, aspects, obs: PlanObservation, last_action: ActionArrays,
                      has_action, goal, params: PlannerParams | None = None, lik_params=None) -> PlanResult:
    """`plan_step` that first computes obs.loglik = `atgjax.aspects.log_likelihood(aspects, bank, lik_params)`.

    Args:
      bank: `AspectBank` holding node i's aspect in slot `datg.node_slot[i]` (`ATG.bank()`).
      aspects: stacked `Aspect` (C, K, ...), one per observed cluster.
      obs: `PlanObservation` whose `loglik` field is ignored (any (C, S) array).
    """
    from atgjax.aspects import LikelihoodParams

    params = _default_params() if params is None else params
    _check_inputs(datg, belief, obs, goal, check_loglik=False)
    lik_params = LikelihoodParams.default() if lik_params is None else lik_params
    return _plan_step_aspects_jit(datg, bank, belief, aspects, obs, last_action, jnp.asarray(has_action, bool),
                                  jnp.asarray(goal, jnp.int32), params, lik_params)


def shortest_path(atg, src: int, dst: int, *, equiv_cost: float = 1e-3, observed=None) -> list[int] | None:
    """Host helper: the action edge ids of a shortest path src → dst on an `ATG` (Dijkstra, plain Python).

    Equivalence links are traversed at `equiv_cost` and do not appear in the list (consecutive edges then
    join equivalent nodes). a_VV edges follow `vv_edge_usable` (`observed` None: every edge usable).

    Returns:
      [] when src == dst, None when dst is unreachable.
    """
    n = atg.num_nodes
    for name, v in (("src", src), ("dst", dst)):
        if not 0 <= int(v) < n:
            raise ValueError(f"{name}: expected a node id in [0, {n}), got {v!r}")
    observed = None if observed is None else set(int(i) for i in observed)
    adj: list[list[tuple[float, int, int]]] = [[] for _ in range(n)]
    for i, e in enumerate(atg.edges):
        if not vv_edge_usable(atg, i, observed):
            continue
        adj[e.src].append((e.cost, e.dst, i))
    for a, b in atg.equivalences:
        adj[a].append((equiv_cost, b, -1))
        adj[b].append((equiv_cost, a, -1))
    best = {int(src): 0.0}
    back: dict[int, tuple[int, int]] = {}
    heap = [(0.0, int(src))]
    while heap:
        d, u = heapq.heappop(heap)
        if u == dst:
            break
        if d > best.get(u, float("inf")):
            continue
        for c, v, eid in adj[u]:
            nd = d + c
            if nd < best.get(v, float("inf")):
                best[v], back[v] = nd, (u, eid)
                heapq.heappush(heap, (nd, v))
    if int(dst) not in best:
        return None
    path, node = [], int(dst)
    while node != int(src):
        node, eid = back[node]
        if eid >= 0:
            path.append(eid)
    return path[::-1]
