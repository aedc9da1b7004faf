"""`DeviceATG`: the frozen, padded form of an ATG for jitted planning (static shapes + `valid` masks).

Capacities (N nodes, E edges, Q equivalence links, R action slots, K references) fix the shapes; changing
the graph's *contents* within them (another goal, more edges, new equivalences, a re-frozen graph of the
same capacities) never recompiles the planner.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.actions.types import DEFAULT_FRAMES, DEFAULT_REFS, ActionArrays, as_arrays, null_action


@struct.dataclass
class DeviceATG:
    """Padded ATG arrays.

    Attributes:
      node_slot: (N,) int32 bank slot holding each node's aspect (node i → slot i; -1 for padding).
      node_atg: (N,) int32 ATG id; node_cluster: (N,) int32 feature cluster id.
      node_valid: (N,) bool node exists.
      eps_radius: (N,) float32 ε-region radii; roa_radius: (N,) float32 region-of-attraction radii.
      edge_src, edge_dst: (E,) int32 node ids (0 in padding).
      edge_kind: (E,) int32 KIND_RV / KIND_RP / KIND_VV.
      edge_pair: (E,) int32 the partner edge of an a_VV edge (-1 otherwise).
      edge_cost: (E,) float32 planning cost (> 0).
      edge_valid: (E,) bool.
      edge_action: `ActionArrays` with a leading (E,) axis.
      edge_params: (E, P) float32 each edge's `ActionArrays.param_vector()` (Bayes-filter transition model).
      equiv_a, equiv_b: (Q,) int32 equivalent node pairs (undirected); equiv_valid: (Q,) bool.

    Optional planning tables (`with_plan_tables`; None otherwise). When present, `plan_step` uses the fused
    planner (dense per-node relaxation, `plan_sweeps` static sweeps unrolled, no host round trips):
      out_links: (N, D) int32 link ids leaving each node (see `atgjax.graph.tables`), sentinel E + 2Q.
      out_dst: (N, D) int32 their destination nodes (0 for the sentinel).
      in_edges: (N, Din) int32 action edges entering each node, sentinel E.
      plan_sweeps: static int Bellman-Ford sweeps (`atgjax.graph.tables.sweep_bound`); part of the
        compiled program's key like the capacities (D and Din are capacities too).
    """

    node_slot: jnp.ndarray
    node_atg: jnp.ndarray
    node_cluster: jnp.ndarray
    node_valid: jnp.ndarray
    eps_radius: jnp.ndarray
    roa_radius: jnp.ndarray
    edge_src: jnp.ndarray
    edge_dst: jnp.ndarray
    edge_kind: jnp.ndarray
    edge_pair: jnp.ndarray
    edge_cost: jnp.ndarray
    edge_valid: jnp.ndarray
    edge_action: ActionArrays
    edge_params: jnp.ndarray
    equiv_a: jnp.ndarray
    equiv_b: jnp.ndarray
    equiv_valid: jnp.ndarray
    out_links: jnp.ndarray | None = None
    out_dst: jnp.ndarray | None = None
    in_edges: jnp.ndarray | None = None
    plan_sweeps: int = struct.field(pytree_node=False, default=0)

    @property
    def has_plan_tables(self) -> bool:
        return self.out_links is not None

    @property
    def node_capacity(self) -> int:
        return self.node_valid.shape[-1]

    @property
    def edge_capacity(self) -> int:
        return self.edge_valid.shape[-1]

    @property
    def equiv_capacity(self) -> int:
        return self.equiv_valid.shape[-1]

    @property
    def action_capacity(self) -> tuple[int, int]:
        return self.edge_action.capacity


def _action_capacity(atg) -> tuple[int, int]:
    r, k = DEFAULT_FRAMES, DEFAULT_REFS
    for e in atg.edges:
        a = e.action
        if isinstance(a, ActionArrays):
            r, k = max(r, a.capacity[0]), max(k, a.capacity[1])
        elif hasattr(a, "ref_ids"):
            r, k = max(r, a.ref_ids.shape[0]), max(k, a.ref_ids.shape[1])
        elif hasattr(a, "target_ids"):
            r, k = max(r, a.target_ids.shape[0]), max(k, a.target_ids.shape[1])
        else:
            r = max(r, a.frame_ids.shape[0])
    return r, k


def with_plan_tables(datg: DeviceATG, sweeps: int | None = None, degree_capacity: int | None = None,
                     in_degree_capacity: int | None = None, equiv_cost: float = 1e-3) -> DeviceATG:
    """`datg` plus the fused planner's tables (host-side, explicit; see `atgjax.graph.tables`).

    Args:
      sweeps: static Bellman-Ford sweeps (default: the provable `sweep_bound(datg, equiv_cost)`; an
        explicit value is trusted and `PlanResult.converged` tells whether it sufficed).
      degree_capacity, in_degree_capacity: table widths D, Din (default: the largest out-link / in-edge
        count). Graphs frozen with the same capacities, D, Din and sweeps share one compiled planner.
      equiv_cost: the equivalence-link cost the bound is computed for (`PlannerParams.equiv_cost`).

    Raises:
      ValueError: a node has more links than a table capacity, or sweeps < 1.
    """
    from atgjax.graph.tables import build_tables, sweep_bound

    out_links, out_dst, in_edges = build_tables(datg, degree_capacity, in_degree_capacity)
    h = sweep_bound(datg, equiv_cost) if sweeps is None else int(sweeps)
    if h < 1:
        raise ValueError(f"sweeps: expected >= 1, got {sweeps}")
    return datg.replace(out_links=jnp.asarray(out_links), out_dst=jnp.asarray(out_dst),
                        in_edges=jnp.asarray(in_edges), plan_sweeps=h)


def freeze(atg, node_capacity: int | None = None, edge_capacity: int | None = None, *, n_slots: int | None = None,
           n_refs: int | None = None, equiv_capacity: int | None = None) -> DeviceATG:
    """Host ATG → `DeviceATG` (explicit conversion; node i keeps id i and bank slot i).

    Args:
      atg: `atgjax.graph.ATG`.
      node_capacity, edge_capacity, equiv_capacity: padded sizes (default: the current counts, at least 1).
      n_slots, n_refs: action capacity (R, K) (default: the largest action's, at least 4 x 8).

    Raises:
      ValueError: the graph does not fit a capacity.
    """
    n, e, q = atg.num_nodes, atg.num_edges, len(atg.equivalences)
    N = max(1, n) if node_capacity is None else int(node_capacity)
    E = max(1, e) if edge_capacity is None else int(edge_capacity)
    Q = max(1, q) if equiv_capacity is None else int(equiv_capacity)
    for name, have, cap in (("node_capacity", n, N), ("edge_capacity", e, E), ("equiv_capacity", q, Q)):
        if have > cap:
            raise ValueError(f"{name}: the ATG has {have}, more than the capacity {cap}")
    R, K = _action_capacity(atg)
    R, K = (R if n_slots is None else int(n_slots)), (K if n_refs is None else int(n_refs))

    node_slot = -np.ones(N, np.int32)
    node_atg = -np.ones(N, np.int32)
    node_cluster = -np.ones(N, np.int32)
    node_valid = np.zeros(N, bool)
    eps = np.zeros(N, np.float32)
    roa = np.zeros(N, np.float32)
    for i, nd in enumerate(atg.nodes):
        node_slot[i] = i  # ATG.bank() puts node i in slot i (an empty slot if it has no aspect)
        node_atg[i], node_cluster[i], node_valid[i] = nd.atg_id, nd.cluster_id, True
        eps[i], roa[i] = nd.eps_radius, nd.roa_radius

    src = np.zeros(E, np.int32)
    dst = np.zeros(E, np.int32)
    kind = np.zeros(E, np.int32)
    pair = -np.ones(E, np.int32)
    cost = np.full(E, np.inf, np.float32)
    evalid = np.zeros(E, bool)
    # Each distinct action object is converted once (edges often share one, e.g. both edges of an a_VV) and
    # the per-edge rows are stacked on the host: one transfer per field, not one per edge.
    converted: dict[int, tuple] = {}
    rows = []
    for i, ed in enumerate(atg.edges):
        src[i], dst[i], kind[i], pair[i], cost[i], evalid[i] = ed.src, ed.dst, ed.kind, ed.pair, ed.cost, True
        key = id(ed.action)
        if key not in converted:
            converted[key] = (ed.action, jax.tree.map(np.asarray, as_arrays(ed.action, R, K)))
        rows.append(converted[key][1])
    pad_act = jax.tree.map(np.asarray, null_action(R, K))
    rows += [pad_act] * (E - e)
    stacked = jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *rows)
    params = jax.vmap(ActionArrays.param_vector)(stacked)

    ea = np.zeros(Q, np.int32)
    eb = np.zeros(Q, np.int32)
    qv = np.zeros(Q, bool)
    for i, (a, b) in enumerate(atg.equivalences):
        ea[i], eb[i], qv[i] = a, b, True

    j = jnp.asarray
    return DeviceATG(node_slot=j(node_slot), node_atg=j(node_atg), node_cluster=j(node_cluster),
                     node_valid=j(node_valid), eps_radius=j(eps), roa_radius=j(roa), edge_src=j(src),
                     edge_dst=j(dst), edge_kind=j(kind), edge_pair=j(pair), edge_cost=j(cost), edge_valid=j(evalid),
                     edge_action=stacked, edge_params=params, equiv_a=j(ea), equiv_b=j(eb), equiv_valid=j(qv))
