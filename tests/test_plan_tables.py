"""Fused planner (per-node plan tables + a static provable sweep bound) vs networkx, vs the scatter planner,
the hand-worked Bayes filter, the bound's sufficiency under a_VV masks, convergence flag, no recompiles; the
reference sweep forms (`atgjax._reference.planner_variants`) bit-identical to production."""

import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from atgjax import graph as G
from atgjax._reference.planner_variants import distances_to_goal_tables_variant, plan_step_variant
from atgjax.actions import KIND_VV, RobotProprio, VisualVisual, as_arrays
from atgjax.graph.device import with_plan_tables
from atgjax.graph.filter import predict_tables
from atgjax.graph.planner import _plan_step_jit, distances_to_goal_tables, next_edge_tables

EQ = 1e-3


def rp(dx):
    return RobotProprio.create([0], [[dx, 0.0, 0.0]])


VV = VisualVisual.create(tool_ids=[[5, 1, -1]], target_ids=[[[7, -1, -1], [8, -1, -1]]], offset=[[0, 0, 0.05]])


def vv_multigraph(seed, n=26, m=60, n_equiv=3, n_vv=4):
    """Random multigraph: a_RP edges (parallel ones included), a_VV pairs, equivalences."""
    rng = np.random.default_rng(seed)
    g = G.ATG()
    for i in range(n):
        g.add_node(atg_id=i % 3, cluster_id=i % 2)
    for _ in range(m):
        s, d = rng.integers(0, n, 2)
        g.add_edge(int(s), int(d), rp(float(rng.uniform(0, 0.1))), cost=float(rng.uniform(0.5, 3.0)))
    for _ in range(n_vv):
        tool, target, inter = rng.choice(n, 3, replace=False)
        g.add_visual_visual(int(tool), int(target), int(inter), VV, cost=float(rng.uniform(0.2, 1.0)))
    for _ in range(n_equiv):
        a, b = rng.choice(n, 2, replace=False)
        g.add_equivalence(int(a), int(b))
    e0 = g.edges[0]
    g.add_edge(e0.src, e0.dst, rp(0.2), cost=0.25)
    return g


def usable_mask(g, observed):
    """Plain restatement of the a_VV rule: usable iff not a_VV, or paired and not (its source observed while its
    partner's source is not): the edge about to run needs both objects seen, a later one is planned through."""
    out = []
    for e in g.edges:
        if e.kind != KIND_VV:
            out.append(True)
        else:
            out.append(e.pair >= 0 and (e.src not in observed or g.edges[e.pair].src in observed))
    return out


def nx_graph(g, usable):
    h = nx.MultiDiGraph()
    h.add_nodes_from(range(g.num_nodes))
    for i, e in enumerate(g.edges):
        if usable[i]:
            h.add_edge(e.src, e.dst, cost=e.cost)
    for a, b in g.equivalences:
        h.add_edge(a, b, cost=EQ)
        h.add_edge(b, a, cost=EQ)
    return h


def sweeps_needed(g, usable, goal, n):
    """Plain Jacobi Bellman-Ford in float32 (links in any order): sweeps that change something."""
    links = [(e.src, e.dst, np.float32(e.cost)) for i, e in enumerate(g.edges) if usable[i]]
    links += [(a, b, np.float32(EQ)) for a, b in g.equivalences] + [(b, a, np.float32(EQ)) for a, b in g.equivalences]
    d = np.full(n, np.inf, np.float32)
    d[goal] = 0
    count = 0
    while True:
        new = d.copy()
        for s, t, c in links:
            new[s] = min(new[s], np.float32(c + d[t]))
        if np.array_equal(new, d):
            return count
        d, count = new, count + 1


@pytest.mark.parametrize("seed", [0, 1])
def test_fused_distances_match_networkx_and_scatter_under_vv_masks(seed):
    g = vv_multigraph(seed)
    base = g.freeze(32, 96, equiv_capacity=6)  # padded beyond the graph: padding must not matter
    datg = with_plan_tables(base, equiv_cost=EQ)
    dist_fused = jax.jit(distances_to_goal_tables)
    dist_hops = jax.jit(distances_to_goal_tables_variant, static_argnames=("hops",))
    dist_old = jax.jit(G.distances_to_goal)
    next_fused, next_old = jax.jit(next_edge_tables), jax.jit(G.next_edge)
    rng = np.random.default_rng(100 + seed)
    for trial in range(6):
        observed = set(int(i) for i in rng.choice(g.num_nodes, int(rng.integers(0, g.num_nodes)), replace=False))
        if trial == 0:
            observed = set(range(g.num_nodes))  # every a_VV usable
        usable = usable_mask(g, observed)
        obs_mask = np.zeros(32, bool)
        obs_mask[list(observed)] = True
        usable_dev = G.usable_edges(datg, jnp.asarray(obs_mask))
        np.testing.assert_array_equal(np.asarray(usable_dev)[: g.num_edges], usable)
        h = nx_graph(g, usable)
        for goal in rng.choice(g.num_nodes, 4, replace=False):
            goal = int(goal)
            ref = nx.shortest_path_length(h, target=goal, weight="cost")
            dist, conv = dist_fused(datg, goal, usable_dev, EQ)
            dist = np.asarray(dist)
            assert bool(conv)
            for v in range(g.num_nodes):
                if v in ref:
                    assert dist[v] == pytest.approx(ref[v], rel=1e-5, abs=1e-5)
                else:
                    assert np.isinf(dist[v])
            assert np.all(np.isinf(dist[g.num_nodes:]))
            old = np.asarray(dist_old(base, goal, usable_dev, EQ))
            np.testing.assert_array_equal(dist, old)
            for hops in (2, 3):  # k-link fused relaxations: bit-identical to k sweeps
                d_k, conv_k = dist_hops(datg, goal, usable_dev, EQ, hops=hops)
                assert bool(conv_k)
                np.testing.assert_array_equal(np.asarray(d_k), old)
            # The static bound covers this goal and mask (plain float32 Bellman-Ford count).
            assert sweeps_needed(g, usable, goal, 32) <= datg.plan_sweeps
            for src in range(g.num_nodes):
                a = int(next_fused(datg, jnp.asarray(dist), src, usable_dev, EQ))
                b = int(next_old(base, jnp.asarray(dist), src, usable_dev, EQ))
                assert a == b, (goal, src)


def test_sweep_bound_formula_on_a_chain_with_vv():
    # Chain 0 -> 1 -> ... -> 5 (h0 = 5 sweeps for goal 5) and one a_VV pair (2, 4) -> 5: V = 1 destination,
    # bound = min(n_valid - 1, (V + 1) h0 + V) = min(5, 11) = 5.
    g = G.ATG()
    for _ in range(6):
        g.add_node()
    for i in range(5):
        g.add_edge(i, i + 1, rp(0.1))
    g.add_visual_visual(2, 4, 5, VV)
    datg = with_plan_tables(g.freeze())
    assert datg.plan_sweeps == 5
    assert datg.out_links.shape == (6, 2) and datg.in_edges.shape == (6, 3)
    # A longer chain without a_VV edges: bound = h0 = nodes - 1.
    g2 = G.ATG()
    for _ in range(9):
        g2.add_node()
    for i in range(8):
        g2.add_edge(i, i + 1, rp(0.1))
    d2 = with_plan_tables(g2.freeze(12, 10))
    assert d2.plan_sweeps == 8
    # Too few sweeps: not converged (and reported as such).
    short = with_plan_tables(g2.freeze(12, 10), sweeps=3)
    dist, conv = distances_to_goal_tables(short, 8)
    assert not bool(conv) and np.isinf(float(dist[0]))
    dist, conv = distances_to_goal_tables(d2, 8)
    assert bool(conv) and float(dist[0]) == pytest.approx(8.0)
    # ceil(3 / 2) = 2 relaxations of <= 2 links, then the 1-link check sweep: 5 hops reached.
    dist, conv = distances_to_goal_tables_variant(short, 8, hops=2)
    assert not bool(conv) and float(dist[3]) == pytest.approx(5.0) and np.isinf(float(dist[2]))
    dist, conv = distances_to_goal_tables_variant(d2, 8, hops=3)
    assert bool(conv) and float(dist[0]) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="degree_capacity"):
        with_plan_tables(g.freeze(), degree_capacity=1)
    with pytest.raises(ValueError, match="sweeps"):
        with_plan_tables(g.freeze(), sweeps=0)
    with pytest.raises(ValueError, match="mode"):
        distances_to_goal_tables_variant(d2, 8, mode="dense")


def test_predict_tables_three_nodes_by_hand():
    # The hand-worked example of test_planner: prior (0.5, 0.3, 0.2), executed x = 0.10, σ = 0.1 ->
    # predicted (0, 0.4403985, 0.5596015).
    g = G.ATG()
    for _ in range(3):
        g.add_node()
    g.add_edge(0, 1, rp(0.10))
    g.add_edge(0, 2, rp(0.30))
    g.add_edge(1, 2, rp(0.10))
    datg = with_plan_tables(g.freeze(4, 5))
    params = G.FilterParams.default(action_sigma=0.1, stay_weight=0.0)
    prior = jnp.array([[0.5, 0.3, 0.2, 0.0]])
    pred = predict_tables(prior, datg, as_arrays(rp(0.10)), params)
    np.testing.assert_allclose(np.asarray(pred[0]), [0.0, 0.4403985, 0.5596015, 0.0], atol=1e-6)
    stay = predict_tables(prior, datg, as_arrays(rp(0.10)), G.FilterParams.default(0.1, 1.0))
    assert float(stay[0, 1]) == pytest.approx(0.15 + 0.5 / (2 + math.exp(-2)), rel=1e-5)
    belief, maps = G.filter_step(prior, datg, jnp.log(jnp.array([[0.2, 0.6, 0.3, 1.0]])), jnp.array([True]),
                                 as_arrays(rp(0.10)), True, params)
    np.testing.assert_allclose(np.asarray(belief[0]), [0.0, 0.6114954, 0.3885046, 0.0], atol=1e-6)
    assert int(maps[0]) == 1


def _obs(loglik, n_feat=4, n_frames=2):
    c = loglik.shape[0]
    return G.PlanObservation(loglik=jnp.asarray(loglik, jnp.float32), cluster_valid=jnp.ones((c,), bool),
                         feature_ids=-jnp.ones((n_feat, 3), jnp.int32), feature_xyz=jnp.zeros((n_feat, 3)),
                         feature_valid=jnp.zeros((n_feat,), bool), frame_pos=jnp.zeros((n_frames, 3)),
                         frame_quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (n_frames, 1)))


@pytest.mark.slow
def test_fused_plan_step_equals_scatter_planner_and_does_not_recompile():
    g = vv_multigraph(3, n=20, m=40)
    base = g.freeze(24, 64, equiv_capacity=4)
    datg = with_plan_tables(base, degree_capacity=12, in_degree_capacity=12, sweeps=19)
    rng = np.random.default_rng(7)
    belief = G.uniform_belief(base, 2)
    # the reference sweep forms: scatter-min sweeps (unrolled 4 at a time), 2- and 3-link relaxations
    forms = [jax.jit(lambda *a, kw=kw: plan_step_variant(*a, **kw))
             for kw in (dict(unroll=4, mode="scatter"), dict(hops=2), dict(hops=3))]
    for i in range(6):
        ll = jnp.asarray(rng.normal(size=(2, 24)).astype(np.float32) * 3)
        act = as_arrays(rp(float(rng.uniform(0, 0.1))))
        goal = int(rng.integers(0, g.num_nodes))
        r_old = G.plan_step(base, belief, _obs(ll), act, i > 0, goal)
        r_new = G.plan_step(datg, belief, _obs(ll), act, i > 0, goal)
        assert bool(r_new.converged) and bool(r_old.converged)
        np.testing.assert_allclose(np.asarray(r_new.belief), np.asarray(r_old.belief), rtol=1e-5, atol=1e-7)
        for name in ("map_nodes", "edge_id", "cluster", "at_goal", "dist", "cost"):
            np.testing.assert_array_equal(np.asarray(getattr(r_new, name)), np.asarray(getattr(r_old, name)), name)
        for a, b in zip(jax.tree.leaves(r_new.goals), jax.tree.leaves(r_old.goals)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
        runs = [fn(datg, belief, _obs(ll), act, jnp.asarray(i > 0), jnp.asarray(goal), G.PlannerParams.default())
                for fn in forms]
        for r_sc in runs:
            assert bool(r_sc.converged)
            for name in ("edge_id", "dist", "cost"):
                np.testing.assert_array_equal(np.asarray(getattr(r_sc, name)), np.asarray(getattr(r_old, name)), name)
        belief = r_old.belief
    with jax.disable_jit():
        r_eager = G.plan_step(datg, belief, _obs(ll), act, True, 3)
    r_jit = G.plan_step(datg, belief, _obs(ll), act, True, 3)
    for a, b in zip(jax.tree.leaves(r_jit), jax.tree.leaves(r_eager)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # New goals, beliefs, observations, parameters and graph contents (same capacities, table widths and
    # sweeps): no new compile.
    before = _plan_step_jit._cache_size()
    other = with_plan_tables(vv_multigraph(4, n=22, m=44).freeze(24, 64, equiv_capacity=4), degree_capacity=12,
                             in_degree_capacity=12, sweeps=19)
    for i, d in enumerate([datg, other, datg, other]):
        r = G.plan_step(d, r_jit.belief, _obs(jnp.full((2, 24), -float(i))), as_arrays(rp(0.05 * i)), i % 2 == 0,
                        i + 1, G.PlannerParams.default(action_sigma=0.01 * (i + 1), equiv_cost=1e-2))
        jax.block_until_ready(r.edge_id)
    assert _plan_step_jit._cache_size() == before
