"""Planner: device shortest paths vs networkx, Bayes filter by hand, a_VV gating, equivalence transitions,
jit == eager, no recompiles when contents change, the aspects-likelihood wrapper."""

import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from atgjax import graph as G
from atgjax.actions import RobotProprio, RobotVisual, VisualVisual, as_arrays
from atgjax.graph.planner import _plan_step_aspects_jit, _plan_step_jit


def rp(dx):
    return RobotProprio.create([0], [[dx, 0.0, 0.0]])


def _obs(loglik, cluster_valid=None, n_feat=4, n_frames=2):
    c = loglik.shape[0]
    return G.PlanObservation(
        loglik=jnp.asarray(loglik, jnp.float32),
        cluster_valid=jnp.ones((c,), bool) if cluster_valid is None else jnp.asarray(cluster_valid),
        feature_ids=-jnp.ones((n_feat, 3), jnp.int32), feature_xyz=jnp.zeros((n_feat, 3)),
        feature_valid=jnp.zeros((n_feat,), bool), frame_pos=jnp.zeros((n_frames, 3)),
        frame_quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (n_frames, 1)))


def _onehot_loglik(nodes, capacity, hi=0.0, lo=-20.0):
    ll = np.full((len(nodes), capacity), lo, np.float32)
    for c, n in enumerate(nodes):
        ll[c, n] = hi
    return jnp.asarray(ll)


def random_multigraph(seed, n=30, m=90, n_equiv=3):
    rng = np.random.default_rng(seed)
    g = G.ATG()
    for i in range(n):
        g.add_node(atg_id=i % 3)
    for _ in range(m):
        s, d = rng.integers(0, n, 2)
        g.add_edge(int(s), int(d), rp(0.1), cost=float(rng.uniform(0.5, 3.0)))
    for _ in range(n_equiv):
        a, b = rng.choice(n, 2, replace=False)
        g.add_equivalence(int(a), int(b))
    # Parallel edges on purpose: a second, cheaper edge between the first pair.
    e0 = g.edges[0]
    g.add_edge(e0.src, e0.dst, rp(0.2), cost=0.25)
    return g


def _equivalence_hops(g, src):
    """{node: fewest equivalence links from src} over the equivalence links alone (breadth-first), src: 0."""
    hops, frontier = {src: 0}, [src]
    while frontier:
        nxt = []
        for u in frontier:
            for v in g.equivalent_to(u):
                if v not in hops:
                    hops[v] = hops[u] + 1
                    nxt.append(v)
        frontier = nxt
    return hops


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shortest_paths_match_networkx(seed):
    g = random_multigraph(seed)
    eq = 1e-3
    nxg = nx.MultiDiGraph()
    nxg.add_nodes_from(range(g.num_nodes))
    for e in g.edges:
        nxg.add_edge(e.src, e.dst, cost=e.cost)
    for a, b in g.equivalences:
        nxg.add_edge(a, b, cost=eq)
        nxg.add_edge(b, a, cost=eq)
    datg = g.freeze(40, 128, equiv_capacity=8)  # padded beyond the graph: padding must not matter
    dist_fn = jax.jit(G.distances_to_goal)
    next_fn = jax.jit(G.next_edge)
    for goal in (0, 7, 19):
        ref = nx.shortest_path_length(nxg, target=goal, weight="cost")
        dist = np.asarray(dist_fn(datg, goal, datg.edge_valid, eq))
        for v in range(g.num_nodes):
            if v in ref:
                assert dist[v] == pytest.approx(ref[v], rel=1e-5, abs=1e-5)
            else:
                assert np.isinf(dist[v])
        assert np.all(np.isinf(dist[g.num_nodes:]))
        for src in range(g.num_nodes):
            path = G.shortest_path(g, src, goal, equiv_cost=eq)
            if src not in ref:
                assert path is None
                continue
            # The returned edges form a walk src -> goal (consecutive edges join equal or equivalent nodes).
            node, total = src, 0.0
            for eid in path:
                e = g.edges[eid]
                if e.src != node:
                    assert e.src in g.equivalent_to(node) or any(
                        e.src in g.equivalent_to(x) for x in g.equivalent_to(node)), (node, e.src)
                    total += eq * (1 if e.src in g.equivalent_to(node) else 2)
                total += e.cost
                node = e.dst
            assert node == goal or goal in g.equivalent_to(node) or any(goal in g.equivalent_to(x) for x in g.equivalent_to(node))
            if node != goal:
                total += eq * (1 if goal in g.equivalent_to(node) else 2)
            assert total == pytest.approx(ref[src], rel=1e-5, abs=1e-5)
            # The device's first edge lies on a shortest path. It is -1 exactly when the goal is src or reached
            # through equivalence links alone (<= n links of eq = 1e-3 each, cheaper than any edge, cost >= 0.25).
            first = int(next_fn(datg, jnp.asarray(dist), src, datg.edge_valid, eq))
            hops = _equivalence_hops(g, src)  # {node: fewest equivalence links from src}
            if goal in hops:
                assert first == -1
            else:
                assert first >= 0, (src, goal)
                e = g.edges[first]
                assert e.cost + dist[e.dst] == pytest.approx(ref[e.src], rel=1e-5, abs=1e-5)
                # The edge leaves src itself or a node reached from it through h equivalence links, so the path
                # costs exactly h * eq more than the edge's own shortest continuation (abs 1e-5 << eq: h is exact).
                assert e.src in hops, (src, e.src)
                assert ref[src] == pytest.approx(hops[e.src] * eq + e.cost + ref[e.dst], rel=1e-5, abs=1e-5)


def test_bayes_filter_three_nodes_by_hand():
    # Nodes 0, 1, 2; edges e0: 0->1 (a_RP offset x = 0.10), e1: 0->2 (x = 0.30), e2: 1->2 (x = 0.10).
    # Executed action: x = 0.10; σ = 0.1; w_stay = 0.
    #   row 0: log w(e0) = 0, log w(e1) = -0.5 (0.2 / 0.1)² = -2  ->  Z0 = 1 + e^-2 = 1.1353353
    #   row 1: w(e2) = 1, Z1 = 1 (all of node 1 moves to 2); row 2: no edge, keeps its mass.
    # Prior (0.5, 0.3, 0.2) -> predicted
    #   p0 = 0, p1 = 0.5 / 1.1353353 = 0.4403985, p2 = 0.5 e^-2 / 1.1353353 + 0.3 + 0.2 = 0.5596015
    # Likelihood p(z|x) = (0.2, 0.6, 0.3): joint (0, 0.2642391, 0.1678804), sum 0.4321196
    #   posterior (0, 0.6114954, 0.3885046), MAP = node 1.
    g = G.ATG()
    for _ in range(3):
        g.add_node()
    g.add_edge(0, 1, rp(0.10))
    g.add_edge(0, 2, rp(0.30))
    g.add_edge(1, 2, rp(0.10))
    datg = g.freeze()
    params = G.FilterParams.default(action_sigma=0.1, stay_weight=0.0)
    prior = jnp.array([[0.5, 0.3, 0.2]])
    pred = G.predict(prior, datg, as_arrays(rp(0.10)), params)
    np.testing.assert_allclose(np.asarray(pred[0]), [0.0, 0.4403985, 0.5596015], atol=1e-6)
    loglik = jnp.log(jnp.array([[0.2, 0.6, 0.3]]))
    belief, maps = G.filter_step(prior, datg, loglik, jnp.array([True]), as_arrays(rp(0.10)), True, params)
    np.testing.assert_allclose(np.asarray(belief[0]), [0.0, 0.6114954, 0.3885046], atol=1e-6)
    assert float(belief.sum()) == pytest.approx(1.0, abs=1e-6)
    assert int(maps[0]) == 1
    # A different kind of action matches no edge: every node keeps its mass.
    rv = RobotVisual.create([0], [[[1, -1, -1]]], [[0.1, 0, 0]])
    np.testing.assert_allclose(np.asarray(G.predict(prior, datg, as_arrays(rv), params)), np.asarray(prior), atol=1e-7)
    # With w_stay = 1: node 1 keeps 0.3 / 2 and receives 0.5 / (1 + 1 + e^-2) from node 0 via e0.
    stay = G.predict(prior, datg, as_arrays(rp(0.10)), G.FilterParams.default(0.1, 1.0))
    assert float(stay[0, 1]) == pytest.approx(0.15 + 0.5 / (2 + math.exp(-2)), rel=1e-5)


def test_filter_belief_normalised_on_random_graph():
    g = random_multigraph(3)
    datg = g.freeze(40, 128, equiv_capacity=8)
    b = G.uniform_belief(datg, 2)
    assert np.all(np.asarray(b[:, g.num_nodes:]) == 0)
    ll = jax.random.normal(jax.random.key(0), (2, 40))
    for _ in range(3):
        b, _ = G.filter_step(b, datg, ll, jnp.array([True, True]), as_arrays(rp(0.1)), True, G.FilterParams.default())
        np.testing.assert_allclose(np.asarray(b.sum(-1)), 1.0, atol=1e-5)
        assert np.all(np.asarray(b[:, g.num_nodes:]) == 0)


def _two_atgs():
    # ATG 0: a0 -> a1 ; ATG 1: b0 -> b1 ; a1 ≡ b0.
    g = G.ATG()
    a0, a1 = g.add_node(atg_id=0), g.add_node(atg_id=0)
    b0, b1 = g.add_node(atg_id=1), g.add_node(atg_id=1)
    g.add_edge(a0, a1, rp(0.1))
    g.add_edge(b0, b1, rp(0.2))
    g.add_equivalence(a1, b0)
    return g


def test_plan_step_through_equivalent_nodes():
    g = _two_atgs()
    datg = g.freeze(6, 4, equiv_capacity=2)
    belief = G.uniform_belief(datg, 1)
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([0], 6)), as_arrays(rp(0.0)), False, 3)
    assert int(r.map_nodes[0]) == 0 and int(r.edge_id) == 0 and not bool(r.at_goal)
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([1], 6)), as_arrays(rp(0.0)), False, 3)
    assert int(r.edge_id) == 1  # b0 -> b1, reached through a1 ≡ b0
    assert float(r.cost) == pytest.approx(1.001, abs=1e-6)
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([3], 6)), as_arrays(rp(0.0)), False, 3)
    assert int(r.edge_id) == -1 and bool(r.at_goal)
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([3], 6)), as_arrays(rp(0.0)), False, 0)
    assert int(r.edge_id) == -1 and not bool(r.at_goal) and int(r.cluster) == -1  # no way back
    assert not bool(jnp.any(r.goals.valid))
    with pytest.raises(ValueError, match="goal"):
        G.plan_step(datg, belief, _obs(_onehot_loglik([3], 6)), as_arrays(rp(0.0)), False, 6)
    with pytest.raises(ValueError, match="belief"):
        G.plan_step(datg, belief[:, :4], _obs(_onehot_loglik([3], 6)), as_arrays(rp(0.0)), False, 3)


def test_visual_visual_needs_tool_and_target_observed():
    g = G.ATG()
    tool, target = g.add_node(cluster_id=0), g.add_node(cluster_id=1)
    inter, other = g.add_node(cluster_id=0), g.add_node(cluster_id=2)
    vv = VisualVisual.create(tool_ids=[[5, 1, -1]], target_ids=[[[7, -1, -1], [8, -1, -1]]], offset=[[0, 0, 0.05]])
    e_tool, e_target = g.add_visual_visual(tool, target, inter, vv)
    datg = g.freeze()
    belief = G.uniform_belief(datg, 2)
    obs = _obs(_onehot_loglik([tool, other], 4))
    obs = obs.replace(feature_ids=jnp.array([[7, -1, -1], [8, -1, -1], [5, 1, -1], [0, 0, 0]], jnp.int32),
                      feature_xyz=jnp.array([[0.0, 0, 0], [0.2, 0, 0], [1, 1, 1], [0, 0, 0]]),
                      feature_valid=jnp.array([True, True, True, False]))
    r = G.plan_step(datg, belief, obs, as_arrays(rp(0.0)), False, inter)
    assert int(r.edge_id) == -1 and np.isinf(float(r.cost))  # target aspect not observed
    r = G.plan_step(datg, belief, obs.replace(loglik=_onehot_loglik([tool, target], 4)), as_arrays(rp(0.0)), False, inter)
    assert int(r.edge_id) in (e_tool, e_target)
    # Goal of the tool feature: mean of the target features (0.1, 0, 0) + offset (0, 0, 0.05).
    np.testing.assert_allclose(np.asarray(r.goals.pos[0]), [0.1, 0, 0.05], atol=1e-6)
    assert bool(r.goals.valid[0]) and not bool(r.goals.valid[1])
    np.testing.assert_array_equal(np.asarray(r.search_cov), 0.0)  # no structural search on this action
    assert G.shortest_path(g, tool, inter, observed=[tool]) is None
    assert G.shortest_path(g, tool, inter, observed=[tool, target]) == [e_tool]


def test_a_later_visual_visual_is_planned_through():
    """The ratchet task's shape: start --a_RP--> tool --a_VV(tool, target)--> goal. From `start` (the tool aspect not
    observed yet) the path runs through the a_VV; once the tool aspect is observed the a_VV needs its target too."""
    g = G.ATG()
    start, tool, target, goal, other = (g.add_node(cluster_id=c) for c in (0, 0, 1, 0, 2))
    e_rp = g.add_edge(start, tool, rp(0.1))
    vv = VisualVisual.create(tool_ids=[[5, 1, -1]], target_ids=[[[7, -1, -1]]], offset=[[0, 0, 0.05]])
    e_tool, _ = g.add_visual_visual(tool, target, goal, vv)
    assert G.shortest_path(g, start, goal, observed=[start]) == [e_rp, e_tool]
    assert G.shortest_path(g, start, goal, observed=[start, target]) == [e_rp, e_tool]
    assert G.shortest_path(g, tool, goal, observed=[tool]) is None  # about to run: the target is not seen
    assert G.shortest_path(g, tool, goal, observed=[tool, target]) == [e_tool]
    datg = g.freeze()
    belief = G.uniform_belief(datg, 2)
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([start, other], 5)), as_arrays(rp(0.0)), False, goal)
    assert int(r.edge_id) == e_rp and np.isfinite(float(r.cost))
    r = G.plan_step(datg, belief, _obs(_onehot_loglik([tool, other], 5)), as_arrays(rp(0.0)), False, goal)
    assert int(r.edge_id) == -1 and np.isinf(float(r.cost))


def test_jit_equals_eager_and_no_recompiles():
    g = random_multigraph(4, n=8, m=16, n_equiv=1)
    datg = g.freeze(24, 64, equiv_capacity=4)
    belief = G.uniform_belief(datg, 2)
    obs = _obs(_onehot_loglik([3, 5], 24), [True, True])
    act = as_arrays(rp(0.1))
    r_jit = G.plan_step(datg, belief, obs, act, True, 6)
    with jax.disable_jit():
        r_eager = G.plan_step(datg, belief, obs, act, True, 6)
    for a, b in zip(jax.tree.leaves(r_jit), jax.tree.leaves(r_eager)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    before = _plan_step_jit._cache_size()
    # New goals, beliefs, observations, parameters and graph contents (same capacities): no new compile.
    g2 = random_multigraph(5, n=22, m=60)
    datg2 = g2.freeze(24, 64, equiv_capacity=4)
    for i, d in enumerate([datg, datg2, datg, datg2]):
        r = G.plan_step(d, r_jit.belief, _obs(_onehot_loglik([i, 2 * i], 24)), as_arrays(rp(0.05 * i)), i % 2 == 0, i + 1,
                        G.PlannerParams.default(action_sigma=0.01 * (i + 1), equiv_cost=1e-2))
        jax.block_until_ready(r.edge_id)
    assert _plan_step_jit._cache_size() == before


def test_plan_step_with_aspect_bank():
    from atgjax.aspects import Aspect, log_likelihood

    def aspect(seed):
        r = np.random.default_rng(seed)
        ids = np.stack([np.arange(6), -np.ones(6, int), -np.ones(6, int)], 1).astype(np.int32)
        return Aspect.from_arrays(ids, r.uniform(1, 5, 6).astype(np.float32), r.normal(size=(6, 3)).astype(np.float32),
                                  frames_xyz=np.zeros((2, 3), np.float32))

    g = G.ATG()
    nodes = [g.add_node(aspect(i)) for i in range(3)]
    g.add_node(None, name="structural")  # no aspect: its bank slot stays empty
    g.add_edge(nodes[0], nodes[1], rp(0.1))
    g.add_edge(nodes[1], nodes[2], rp(0.1))
    g.add_edge(nodes[2], 3, rp(0.1))
    bank = g.bank(8)
    datg = g.freeze(8, 4)
    observed = jax.tree.map(lambda a, b: jnp.stack([a, b]), g.nodes[1].aspect, g.nodes[2].aspect)
    obs = _obs(jnp.zeros((2, 8)))
    r = G.plan_step_aspects(datg, bank, G.uniform_belief(datg, 2), observed, obs, as_arrays(rp(0.0)), False, 3)
    np.testing.assert_array_equal(np.asarray(r.map_nodes), [1, 2])
    assert int(r.edge_id) == 2 and int(r.cluster) == 1
    ll = log_likelihood(observed, bank)
    r2 = G.plan_step(datg, G.uniform_belief(datg, 2), obs.replace(loglik=ll), as_arrays(rp(0.0)), False, 3)
    np.testing.assert_allclose(np.asarray(r.belief), np.asarray(r2.belief), atol=1e-6)
    before = _plan_step_aspects_jit._cache_size()
    bank2 = bank.replace(0, aspect(7))  # new bank contents: no recompile
    G.plan_step_aspects(datg, bank2, r.belief, observed, obs, as_arrays(rp(0.1)), True, 2)
    assert _plan_step_aspects_jit._cache_size() == before
