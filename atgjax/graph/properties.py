"""ATG properties (Robotics-TR §1): reachability, strong connectivity, sufficiency, ε-regions and regions of
attraction.

- complete: the regions of attraction cover the observation space AND a path joins every pair of aspects
  (only the graph half is checkable here: `reachability_report(...)["strongly_connected"]`).
- sufficient: every task's required start aspects reach its required goal aspects (`is_sufficient`).
- ε-region / region of attraction: radii stored per node (`Node.eps_radius`, `Node.roa_radius`);
  `estimate_region_of_attraction` measures the latter with a batched rollout, e.g. the MJX one of
  `atgjax.sim.frame_attraction_rollout` (a robot-frame goal, the φ_R controller, C MuJoCo final errors).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.graph.atg import ATG
from atgjax.graph.planner import vv_edge_usable


def reachable_from(atg: ATG, src: int, *, use_equivalences: bool = True, observed=None) -> set[int]:
    """Nodes reachable from `src` along action edges (and equivalence links). a_VV edges follow the planner's
    rule (`atgjax.graph.planner.vv_edge_usable`; `observed` None: every edge)."""
    adj: list[list[int]] = [[] for _ in range(atg.num_nodes)]
    obs = None if observed is None else set(observed)
    for i, e in enumerate(atg.edges):
        if not vv_edge_usable(atg, i, obs):
            continue
        adj[e.src].append(e.dst)
    if use_equivalences:
        for a, b in atg.equivalences:
            adj[a].append(b)
            adj[b].append(a)
    seen, stack = {int(src)}, [int(src)]
    while stack:
        u = stack.pop()
        for v in adj[u]:
            if v not in seen:
                seen.add(v)
                stack.append(v)
    return seen


def _as_tasks(tasks) -> list[tuple[list[int], list[int]]]:
    out = []
    for t in tasks:
        if len(t) != 2:
            raise ValueError(f"tasks: each task is (starts, goals), got {t!r}")
        s, g = t
        out.append(([int(s)] if np.isscalar(s) else [int(x) for x in s], [int(g)] if np.isscalar(g) else [int(x) for x in g]))
    return out


def sufficiency_report(atg: ATG, tasks: Iterable) -> dict:
    """{"sufficient": bool, "missing": [(start, goal), ...]} for tasks given as (starts, goals) pairs
    (each a node id or a list of node ids): every start must reach every goal."""
    missing = []
    for starts, goals in _as_tasks(tasks):
        for s in starts:
            reach = reachable_from(atg, s)
            missing += [(s, g) for g in goals if g not in reach]
    return {"sufficient": not missing, "missing": missing}


def is_sufficient(atg: ATG, tasks: Iterable) -> bool:
    """True if every required start reaches every required goal (Robotics-TR §1 'sufficient ATG')."""
    return sufficiency_report(atg, tasks)["sufficient"]


def reachability_report(atg: ATG) -> dict:
    """Connectivity summary: strongly / weakly connected components, whether a path joins every ordered pair,
    the number of unreachable ordered pairs, and per-ATG start/end nodes."""
    import networkx as nx

    g = atg.to_networkx(include_equivalences=True)
    scc = [sorted(c) for c in nx.strongly_connected_components(g)]
    wcc = [sorted(c) for c in nx.weakly_connected_components(g)]
    n = atg.num_nodes
    reach_counts = [len(reachable_from(atg, i)) for i in range(n)]
    return {
        "nodes": n,
        "edges": atg.num_edges,
        "strongly_connected": len(scc) == 1 and n > 0,
        "strong_components": sorted(scc, key=len, reverse=True),
        "weak_components": sorted(wcc, key=len, reverse=True),
        "unreachable_pairs": int(sum(n - c for c in reach_counts)),
        "atgs": {aid: {"start": atg.start_nodes(aid), "end": atg.end_nodes(aid)} for aid in atg.atg_ids()},
    }


def in_eps_region(error, eps_radius):
    """True where an observation error (distance to the aspect) lies inside the ε-region (converged)."""
    return jnp.asarray(error) <= jnp.asarray(eps_radius)


def estimate_region_of_attraction(rollout: Callable, key, radii: Sequence[float], dim: int, eps_radius: float, *,
                                  n_samples: int = 64, min_success: float = 0.95) -> dict:
    """Estimate the region-of-attraction radius of a convergent controller by batched rollouts.

    For each radius r, samples `n_samples` initial offsets uniformly on the sphere of radius r in `dim`
    dimensions and calls `rollout(offsets (n_samples, dim)) -> final errors (n_samples,)` (a batched controller
    run from the aspect perturbed by each offset, e.g. `atgjax.sim.frame_attraction_rollout(model, goal_xyz,
    n_steps)` with dim = 3). Errors that are NaN (a blown-up simulation) count as not converged. A rollout converges if its final
    error is within `eps_radius`. The RoA radius is the largest r such that every radius ≤ r converges in at
    least `min_success` of the samples (Robotics-TR §1).

    Returns:
      {"radius": float (0 if the smallest radius fails), "radii": list, "success": list of rates}.
    """
    radii = sorted(float(r) for r in radii)
    if not radii or radii[0] < 0:
        raise ValueError(f"radii: expected non-negative radii, got {radii}")
    rates = []
    for r, k in zip(radii, jax.random.split(key, len(radii))):
        d = jax.random.normal(k, (n_samples, dim))
        d = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-12) * r
        err = jnp.asarray(rollout(d))
        if err.shape != (n_samples,):
            raise ValueError(f"rollout: expected errors of shape ({n_samples},), got {err.shape}")
        rates.append(float(jnp.mean(in_eps_region(err, eps_radius))))
    radius = 0.0
    for r, s in zip(radii, rates):
        if s < min_success:
            break
        radius = r
    return {"radius": radius, "radii": radii, "success": rates}
