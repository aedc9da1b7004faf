"""Fused planner kernels over the per-node plan tables of `with_plan_tables` (see `atgjax.graph.tables`).

Each Bellman-Ford sweep toward the goal is one dense gather + row-min over the (N, D) out-link table, run a
static number of times (`DeviceATG.plan_sweeps`), every sweep unrolled, plus one check sweep whose "nothing
changed" is returned instead of being tested on the host. The next action is a row argmin over the same table.
Unrolled dense sweeps were the fastest measured form on an H100 (2026-12-13, `atgjax bench plan`: 0.30 / 0.37 /
0.37 ms per call and 0.047 / 0.063 / 0.087 ms per step inside a jitted loop at 31 / 10^3 / 10^4 nodes); the
other sweep forms bench_plan times (a rolled loop, scatter-min sweeps, fused 2- / 3-link relaxations) are
reference forms in `atgjax._reference.planner_variants`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from atgjax.graph.device import DeviceATG

MAX_EQUIV_HOPS = 8  # equivalence links followed before the first action edge


def _walk(start, n, n_edges, best_link, best_dst, best_score, dist):
    """From `start`, follow equivalence links (at most MAX_EQUIV_HOPS) to the first action edge."""
    start = jnp.asarray(start, jnp.int32)
    node, edge, done = jnp.clip(start, 0, n - 1), jnp.asarray(-1, jnp.int32), start < 0
    for _ in range(MAX_EQUIV_HOPS):
        best = best_link[node]
        reachable = jnp.isfinite(best_score[node]) & jnp.isfinite(dist[node]) & (dist[node] > 0)
        is_action = best < n_edges
        take = ~done & reachable
        edge = jnp.where(take & is_action, best, edge)
        node = jnp.where(take & ~is_action, best_dst[node], node)
        done = done | ~reachable | is_action
    return edge


def _table_costs(datg: DeviceATG, edge_usable, equiv_cost):
    """(N, D) cost of every table link under the usable-edge mask (inf: masked, invalid or padding)."""
    eq = jnp.where(datg.equiv_valid, jnp.asarray(equiv_cost, jnp.float32), jnp.inf)
    act = jnp.where(edge_usable & datg.edge_valid, datg.edge_cost, jnp.inf)
    return jnp.concatenate([act, eq, eq, jnp.full((1,), jnp.inf, jnp.float32)])[datg.out_links]


def _table_distances(datg: DeviceATG, goal, ctab, sweeps: int):
    """`sweeps` dense sweeps d(u) <- min(d(u), min_j ctab(u, j) + d(out_dst(u, j))) from the goal, every one
    unrolled (one straight-line program), then one more; returns (dist (N,), converged ()) where converged = the
    last sweep changed nothing."""
    n = datg.node_capacity
    goal = jnp.asarray(goal, jnp.int32)
    dist0 = jnp.where((jnp.arange(n) == goal) & datg.node_valid, 0.0, jnp.inf).astype(jnp.float32)

    def sweep(d):
        return jnp.minimum(d, jnp.min(ctab + d[datg.out_dst], axis=-1))

    sweeps = int(sweeps)
    dist = jax.lax.fori_loop(0, sweeps, lambda i, d: sweep(d), dist0, unroll=max(1, sweeps))
    nxt = sweep(dist)
    return nxt, jnp.all(nxt == dist)


def distances_to_goal_tables(datg: DeviceATG, goal, edge_usable=None, equiv_cost=1e-3, sweeps: int | None = None):
    """Fused `distances_to_goal` for a `DeviceATG` with planning tables.

    Args: as `distances_to_goal`; sweeps: static sweep count (default `datg.plan_sweeps`).
    Returns: (dist (N,) float32, converged () bool).
    """
    usable = datg.edge_valid if edge_usable is None else edge_usable
    ctab = _table_costs(datg, usable, equiv_cost)
    return _table_distances(datg, goal, ctab, datg.plan_sweeps if sweeps is None else int(sweeps))


def _table_next_edge(datg: DeviceATG, dist, start, ctab):
    score = ctab + dist[datg.out_dst]  # (N, D)
    slot = jnp.argmin(score, axis=-1)[:, None]  # first minimum: the lowest link id (rows are ascending)
    best_score = jnp.min(score, axis=-1)
    best_link = jnp.take_along_axis(datg.out_links, slot, axis=-1)[:, 0]
    best_dst = jnp.take_along_axis(datg.out_dst, slot, axis=-1)[:, 0]
    return _walk(start, datg.node_capacity, datg.edge_capacity, best_link, best_dst, best_score, dist)


def next_edge_tables(datg: DeviceATG, dist, start, edge_usable, equiv_cost):
    """Fused `next_edge` (same choice, ties to the lowest link id) for a `DeviceATG` with planning tables."""
    return _table_next_edge(datg, dist, start, _table_costs(datg, edge_usable, equiv_cost))
