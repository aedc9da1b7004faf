"""Alternative Bellman-Ford sweep forms of the fused planner (ICRA'17 §III-D), kept for tests and benchmarks.

Production (`atgjax.graph.planner`) plans with the scatter planner on a plain `DeviceATG` (the CPU's path) and with
the fused planner's dense table sweeps, every one unrolled, on a `DeviceATG` with plan tables (the GPU's path).
The forms here run the same `datg.plan_sweeps` static sweeps over the same tables another way, through
`plan_from_maps(..., distances=)`, so `bench_plan` times them beside production and the tests check them against
it (same distances, bit for bit, whenever converged):

- unroll u: the sweeps in a `fori_loop` unrolled u at a time ("fused": u = 1; production unrolls all);
- mode "scatter": the static sweeps as scatter-mins over the link list (fewer operations than the padded table
  where degrees are uneven);
- hops k > 1 (mode "table"): ceil(sweeps / k) relaxations over all walks of <= k links, each summed as
  c1 + (c2 + (... + d)), bit-identical to k Jacobi sweeps (float + is monotone, so it commutes with min), in one
  fused reduction instead of k kernels; the final check is a 1-link sweep.

Measured (`atgjax bench plan`, docs/benchmarks.md, 2026-12-13), none was the fastest on either backend: on an
H100 the unrolled table sweeps won at 31 / 10^3 / 10^4 nodes (in-jit 0.047 / 0.063 / 0.087 ms; rolled 0.094 /
0.28 / 0.41, scatter sweeps 0.089 / 0.29 / 0.39, 2-link 0.059 / 0.15 / 0.21, 3-link 0.061 / 0.11 / -), on the
CPU the scatter planner (0.010 / 0.21 / 4.75 ms in-jit; scatter sweeps 0.017 / 0.34 / 4.10, within the load's
noise at 10^4; 2- and 3-link up to 200x slower).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from atgjax.graph.device import DeviceATG
from atgjax.graph.fused import _table_costs
from atgjax.graph.planner import PlannerParams, PlanResult, _links, _plan_step

MODES = ("table", "scatter")
# bench_plan's reference variants: name -> (unroll, mode, hops)
VARIANTS = {"fused": (1, "table", 1), "fused-scatter-sweeps": (1, "scatter", 1), "fused-2hop": (1, "table", 2),
            "fused-3hop": (1, "table", 3)}


def multi_hop(datg: DeviceATG, ctab, hops: int):
    """Cost / destination tensors of all walks of 1..hops links from each node, (N, D, D+1, ..., D+1): level
    i > 1 has a "stay" slot 0 (cost 0, same node) so shorter walks are included."""
    n = datg.node_capacity
    c_ext = jnp.concatenate([jnp.zeros((n, 1), jnp.float32), ctab], axis=1)  # (N, D + 1)
    v_ext = jnp.concatenate([jnp.arange(n, dtype=jnp.int32)[:, None], datg.out_dst], axis=1)
    costs, dsts = [ctab], datg.out_dst
    for _ in range(hops - 1):
        costs.append(c_ext[dsts])  # (N, D, D+1, ...)
        dsts = v_ext[dsts]
    return costs, dsts


def table_distances(datg: DeviceATG, goal, ctab, sweeps: int, unroll: int = 1, mode: str = "table", links=None,
                    hops: int = 1):
    """`sweeps` static sweeps from the goal in the given form (module docstring), then one 1-link check sweep;
    returns (dist (N,), converged ()) as `atgjax.graph.fused._table_distances`. links: (src, dst, cost) of the
    planner's links (`planner._links`), needed by mode "scatter"."""
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    if int(hops) < 1:
        raise ValueError(f"hops: expected >= 1, got {hops}")
    n = datg.node_capacity
    goal = jnp.asarray(goal, jnp.int32)
    dist0 = jnp.where((jnp.arange(n) == goal) & datg.node_valid, 0.0, jnp.inf).astype(jnp.float32)

    def sweep(d):
        if mode == "scatter":
            src, dst, cost = links
            return d.at[src].min(cost + d[dst], mode="drop")
        return jnp.minimum(d, jnp.min(ctab + d[datg.out_dst], axis=-1))

    body, count = sweep, int(sweeps)
    if mode != "scatter" and hops > 1:
        costs, dsts = multi_hop(datg, ctab, hops)
        count = -(-count // hops)

        def body(d):
            acc = d[dsts]
            for c in reversed(costs):  # c_k + d first, then c_{k-1} + (...), ..., c_1 + (...)
                acc = c.reshape(c.shape + (1,) * (acc.ndim - c.ndim)) + acc
            return jnp.minimum(d, jnp.min(acc, axis=tuple(range(1, acc.ndim))))

    dist = jax.lax.fori_loop(0, count, lambda i, d: body(d), dist0, unroll=max(1, min(int(unroll), max(count, 1))))
    nxt = sweep(dist)
    return nxt, jnp.all(nxt == dist)


def distances_fn(unroll: int = 1, mode: str = "table", hops: int = 1):
    """A `plan_from_maps(..., distances=)` function running the table sweeps in the given form (needs plan tables;
    unroll -1 = every sweep)."""

    def distances(datg, goal, usable, equiv_cost, ctab):
        if ctab is None:
            raise ValueError("datg: the reference sweep forms need plan tables (graph.device.with_plan_tables)")
        links = _links(datg, usable, equiv_cost) if mode == "scatter" else None
        u = datg.plan_sweeps if unroll < 0 else unroll
        return table_distances(datg, goal, ctab, datg.plan_sweeps, u, mode, links, hops)

    return distances


def distances_to_goal_tables_variant(datg: DeviceATG, goal, edge_usable=None, equiv_cost=1e-3,
                                     sweeps: int | None = None, unroll: int = 1, mode: str = "table", hops: int = 1):
    """`atgjax.graph.fused.distances_to_goal_tables` in another sweep form: (dist (N,), converged ())."""
    usable = datg.edge_valid if edge_usable is None else edge_usable
    ctab = _table_costs(datg, usable, equiv_cost)
    links = _links(datg, usable & datg.edge_valid, jnp.asarray(equiv_cost, jnp.float32)) if mode == "scatter" else None
    return table_distances(datg, goal, ctab, datg.plan_sweeps if sweeps is None else int(sweeps), unroll, mode,
                           links, hops)


def plan_step_variant(datg: DeviceATG, belief, obs, last_action, has_action, goal, params: PlannerParams, *,
                      unroll: int = 1, mode: str = "table", hops: int = 1) -> PlanResult:
    """`atgjax.graph.plan_step`'s body (unjitted: jit it with the static form) with the table sweeps in another
    form (`datg` needs plan tables)."""
    return _plan_step(datg, belief, obs, last_action, has_action, goal, params,
                      distances=distances_fn(unroll, mode, hops))
