"""`atgjax bench plan`: latency of the jitted `plan_step` (Bayes filter + MAP + shortest path to the goal + the
next action's goals) beside a plain NumPy/networkx planner doing the same update, at 31, 10³ and 10⁴ nodes.

Graphs: the drill construction (31 nodes, 32 edges) and synthetic ATG sets of 10³ / 10⁴ nodes (demonstration
chains of 5 aspects, one equivalence link per chain, one random cross edge per node). C = 3 clusters.
Every timed call gets a different goal, belief and observation (cycled from 16 precomputed inputs); a
1,000-call loop counts compiles of `plan_step` (goal: zero after the first). Variants side by side: production
`plan_step` on the scatter planner (plain `freeze`: the CPU's path) and on the fused planner ("fused-unrolled":
`with_plan_tables`, per-node tables, a static provable sweep bound, every dense sweep unrolled: the GPU's path),
and the reference sweep forms of `atgjax._reference.planner_variants` over the same tables (fori_loop unroll 1,
scatter-min sweeps, fused 2- / 3-link relaxations), each timed per call from Python and per step inside a jitted
`lax.scan` (what a user's own jitted control loop pays).
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchmarks._common import block, case, report, time_fn

N_CLUSTERS = 3
N_INPUTS = 16


def _rp(dx):
    from atgjax.actions import RobotProprio

    return RobotProprio.create([0], [[dx, 0.0, 0.0]])


def drill_graph():
    from atgjax.graph import chain, drill_construction

    grasp = [chain([_rp(0.01), _rp(0.02)], name=f"grasp{i}")[0] for i in range(3)]
    reset = [chain([_rp(0.01), _rp(0.02), _rp(0.03)], name=f"reset{i}")[0] for i in range(5)]
    return drill_construction(grasp, reset)[0]


N_ACTIONS = 101  # distinct a_RP offsets dx in [0, 0.1] m shared by the synthetic edges (fast to build)


def synthetic_graph(n_nodes: int, seed: int = 0):
    from atgjax.graph import ATG

    rng = np.random.default_rng(seed)
    pool = [_rp(float(dx)) for dx in np.linspace(0.0, 0.1, N_ACTIONS)]
    g = ATG(f"synthetic{n_nodes}")
    chain_len = 5
    n_chains = n_nodes // chain_len
    for c in range(n_chains):
        ids = [g.add_node(atg_id=c, cluster_id=c % N_CLUSTERS) for _ in range(chain_len)]
        for a, b in zip(ids[:-1], ids[1:]):
            g.add_edge(a, b, pool[int(rng.integers(0, N_ACTIONS))])
    for c in range(n_chains):
        other = int(rng.integers(0, n_chains))
        if other != c:
            g.add_equivalence(c * chain_len + chain_len - 1, other * chain_len)
    for _ in range(n_nodes):
        s, d = rng.integers(0, g.num_nodes, 2)
        g.add_edge(int(s), int(d), pool[int(rng.integers(0, N_ACTIONS))], cost=float(rng.uniform(1.0, 3.0)))
    return g


def _inputs(g, n_slots, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(N_INPUTS):
        ll = rng.normal(size=(N_CLUSTERS, n_slots)).astype(np.float32) * 3.0
        belief = rng.uniform(size=(N_CLUSTERS, n_slots)).astype(np.float32)
        belief[:, g.num_nodes:] = 0
        belief /= belief.sum(-1, keepdims=True)
        out.append({"loglik": ll, "belief": belief, "goal": int(rng.integers(0, g.num_nodes)),
                    "dx": float(rng.uniform(0.0, 0.1))})
    return out


class ReferencePlanner:
    """The same update written plainly: NumPy Bayes filter over an edge list, networkx Dijkstra to the goal."""

    def __init__(self, g, sigma=0.02, equiv_cost=1e-3):
        import networkx as nx

        from atgjax.actions import as_arrays

        self.n = g.num_nodes
        self.src = np.array([e.src for e in g.edges])
        self.dst = np.array([e.dst for e in g.edges])
        self.kind = np.array([e.kind for e in g.edges])
        theta = {}  # one parameter vector per distinct action object (edges share them)
        for e in g.edges:
            if id(e.action) not in theta:
                theta[id(e.action)] = np.asarray(as_arrays(e.action).param_vector())
        self.params = np.stack([theta[id(e.action)] for e in g.edges])
        self.sigma = sigma
        self.graph = nx.MultiDiGraph()
        self.graph.add_nodes_from(range(self.n))
        for i, e in enumerate(g.edges):
            self.graph.add_edge(e.src, e.dst, key=i, cost=e.cost)
        for a, b in g.equivalences:
            self.graph.add_edge(a, b, key=f"eq{a}-{b}", cost=equiv_cost)
            self.graph.add_edge(b, a, key=f"eq{b}-{a}", cost=equiv_cost)

    def step(self, belief, loglik, theta, kind, goal):
        import networkx as nx

        belief = belief[:, : self.n]
        d = (self.params - theta[None, :]) / self.sigma
        logw = np.where(self.kind == kind, -0.5 * np.sum(d * d, axis=1), -np.inf)
        row_max = np.full(self.n, -np.inf)
        np.maximum.at(row_max, self.src, logw)
        dead = ~np.isfinite(row_max)
        w = np.exp(logw - np.where(dead, 0.0, row_max)[self.src])
        z = np.zeros(self.n)
        np.add.at(z, self.src, w)
        z = z + dead
        pred = belief * (dead / z)[None, :]
        for c in range(belief.shape[0]):
            np.add.at(pred[c], self.dst, belief[c, self.src] * w / z[self.src])
        log_post = loglik[:, : self.n] + np.log(np.maximum(pred, 1e-300))
        log_post -= log_post.max(axis=1, keepdims=True)
        post = np.exp(log_post)
        post /= post.sum(axis=1, keepdims=True)
        maps = post.argmax(axis=1)
        dist = nx.shortest_path_length(self.graph, target=goal, weight="cost")
        reach = [(dist[m], c) for c, m in enumerate(maps) if m in dist]
        if not reach:
            return post, maps, -1, math.inf
        cost, c = min(reach)
        u = int(maps[c])
        if u == goal:
            return post, maps, -1, cost
        best = None
        for node in [u]:
            for _, v, key, data in self.graph.out_edges(node, keys=True, data=True):
                if v in dist:
                    score = data["cost"] + dist[v]
                    if best is None or score < best[0]:
                        best = (score, key, v)
        edge = best[1] if isinstance(best[1], int) else -2  # -2: first hop is an equivalence link
        return post, maps, edge, cost


# (name, fori_loop unroll of the static sweeps (None: the while-loop scatter planner; -1: all), sweep mode,
# links per fused relaxation): "scatter" and "fused-unrolled" are production `plan_step` (without / with plan
# tables), the others the reference forms of `atgjax._reference.planner_variants.VARIANTS`.
PRODUCTION = (("scatter", None, None, 1), ("fused-unrolled", -1, "table", 1))


def _variants():
    from atgjax._reference.planner_variants import VARIANTS as REFERENCE

    return PRODUCTION + tuple((name, *form) for name, form in REFERENCE.items())


SCAN_STEPS = 64  # plan_steps per lax.scan in the in-jit measurement
EXACT_BOUND_MAX_NODES_CPU = 2000  # above this, on a CPU, the sweep bound is estimated from sampled goals


def _tables(datg, device):
    """(datg with plan tables, how the sweep bound was obtained, seconds)."""
    from atgjax.graph.device import with_plan_tables
    from atgjax.graph.tables import sweep_bound

    t0 = time.perf_counter()
    n = int(np.asarray(datg.node_valid).sum())
    if device != "cpu" or n <= EXACT_BOUND_MAX_NODES_CPU:
        out, how = with_plan_tables(datg), "exact (all goals)"
    else:
        goals = np.random.default_rng(0).choice(n, 256, replace=False)
        out, how = with_plan_tables(datg, sweeps=sweep_bound(datg, goals=goals)), "sampled (256 goals; not proven)"
    return out, how, time.perf_counter() - t0


def _run_case(name, g, n_calls, repeats, ref_repeats, scan_repeats, device, scan_steps=SCAN_STEPS):
    import functools

    import jax
    import jax.numpy as jnp

    from atgjax.actions import as_arrays
    from atgjax.graph import PlanObservation, PlannerParams, plan_step
    from atgjax._reference.planner_variants import plan_step_variant
    from atgjax.graph.planner import _plan_step, _plan_step_jit

    cap = g.num_nodes
    datg_old = g.freeze(cap, g.num_edges, equiv_capacity=max(1, len(g.equivalences)))
    datg_new, bound_how, tables_s = _tables(datg_old, device)
    params = PlannerParams.default()
    inputs = _inputs(g, cap, seed=len(name))
    n_feat, n_frames = 39, 6
    base_obs = dict(cluster_valid=jnp.ones((N_CLUSTERS,), bool), feature_ids=-jnp.ones((n_feat, 3), jnp.int32),
                    feature_xyz=jnp.zeros((n_feat, 3)), feature_valid=jnp.zeros((n_feat,), bool),
                    frame_pos=jnp.zeros((n_frames, 3)), frame_quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (n_frames, 1)))
    dev_inputs = [(jnp.asarray(x["belief"]), PlanObservation(loglik=jnp.asarray(x["loglik"]), **base_obs),
                   as_arrays(_rp(x["dx"])), jnp.asarray(True), jnp.asarray(x["goal"], jnp.int32)) for x in inputs]
    dev_inputs = jax.device_put(dev_inputs)
    reps = max(1, scan_steps // N_INPUTS)
    scan_steps = reps * N_INPUTS
    per_step = [(o, a, goal) for _, o, a, _, goal in dev_inputs]
    scan_xs = jax.device_put(jax.tree.map(lambda *xs: jnp.stack(list(xs) * reps), *per_step))

    ref = ReferencePlanner(g)
    thetas = [np.asarray(as_arrays(_rp(x["dx"])).param_vector()) for x in inputs]
    rcount = {"i": 0}

    def reference():
        k = rcount["i"] % N_INPUTS
        rcount["i"] += 1
        x = inputs[k]
        return ref.step(x["belief"], x["loglik"], thetas[k], 1, x["goal"])

    t_ref = time_fn(reference, repeats=ref_repeats, warmup=1)
    ref_out = [ref.step(x["belief"], x["loglik"], thetas[k], 1, x["goal"]) for k, x in enumerate(inputs)]
    rows, first_edges = [], None
    common = dict(edges=g.num_edges, equivalences=len(g.equivalences), clusters=N_CLUSTERS)

    # Dispatch floor: a jitted function of the same arguments with a trivial body (per-call overhead).
    floor_fn = jax.jit(lambda d, b, o, a, h, goal, p: b[0, 0] + goal)
    t_floor = time_fn(lambda: block(floor_fn(datg_new, *dev_inputs[0], params)), repeats=repeats, warmup=3)
    rows.append(case(f"{name} dispatch floor (same args, trivial body)", g.num_nodes, t_floor, "numpy+networkx",
                     t_ref, **common))
    for variant, unroll, mode, hops in _variants():
        if hops >= 3 and g.num_nodes >= 10000:
            continue  # (N, D, D+1, D+1) = 9e6-element relaxations: minutes on a CPU, compile time on a GPU
        datg = datg_old if unroll is None else datg_new
        u = 1 if unroll is None else (datg.plan_sweeps if unroll < 0 else unroll)
        mode = mode or "table"
        public = variant in {name for name, *_ in PRODUCTION}
        step_fn = _plan_step if public else functools.partial(plan_step_variant, unroll=u, mode=mode, hops=hops)
        fn = (lambda d, b, o, a, h, goal, p: plan_step(d, b, o, a, h, goal, p)) if public else jax.jit(step_fn)
        counter = {"i": 0}

        def ours(fn=fn, datg=datg):
            b, o, a, h, goal = dev_inputs[counter["i"] % N_INPUTS]
            counter["i"] += 1
            return block(fn(datg, b, o, a, h, goal, params).edge_id)

        t_ours = time_fn(ours, repeats=repeats, warmup=3)
        recompiles, loop_s = None, None
        if public:
            cache_size = getattr(_plan_step_jit, "_cache_size", lambda: -1)  # private JAX API: guard
            before = cache_size()
            t0 = time.perf_counter()
            for i in range(n_calls):
                b, o, a, h, goal = dev_inputs[i % N_INPUTS]
                r = plan_step(datg, b, o, a, h, goal, params)
            block(r.edge_id)
            loop_s = time.perf_counter() - t0
            recompiles = cache_size() - before if before >= 0 else None

        @jax.jit
        def scan_plan(datg, b0, xs, params, step_fn=step_fn):
            def body(b, x):
                o, a, goal = x
                r = step_fn(datg, b, o, a, jnp.asarray(True), goal, params)
                return r.belief, (r.edge_id, r.cost, r.converged)

            return jax.lax.scan(body, b0, xs)

        b0 = dev_inputs[0][0]
        t_scan = time_fn(lambda: block(scan_plan(datg, b0, scan_xs, params)), repeats=scan_repeats, warmup=2)
        step = {k: (v / scan_steps if k.endswith("_s") else v) for k, v in t_scan.items()}
        step["first_s"] = t_scan["first_s"]  # compile + one scan

        agree, conv, edges = 0, 0, []
        for k in range(N_INPUTS):
            b, o, a, h, goal = dev_inputs[k]
            r = fn(datg, b, o, a, h, goal, params)
            _, maps, _, cost = ref_out[k]
            c_ours = float(r.cost)
            same_cost = (math.isinf(c_ours) and math.isinf(cost)) or abs(c_ours - cost) < 1e-4
            agree += int(np.array_equal(np.asarray(r.map_nodes), maps) and same_cost)
            conv += int(bool(r.converged))
            edges.append(int(r.edge_id))
        first_edges = edges if first_edges is None else first_edges
        extra = dict(common, variant=variant, agree=f"{agree}/{N_INPUTS}", converged=f"{conv}/{N_INPUTS}",
                     same_edges_as_scatter=edges == first_edges, reference_p99_s=t_ref["p99_s"],
                     call="plan_step" if public else
                     f"jit(_reference.planner_variants.plan_step_variant, unroll={u}, mode={mode!r}, hops={hops})")
        if unroll is not None:
            extra.update(sweeps=datg.plan_sweeps, sweep_bound=bound_how, tables_s=tables_s,
                         degree=int(datg.out_links.shape[1]), in_degree=int(datg.in_edges.shape[1]))
        if public:
            extra.update(loop_calls=n_calls, loop_s=loop_s, loop_recompiles=recompiles)
        rows.append(case(f"{name} [{variant}] per call", g.num_nodes, t_ours, "numpy+networkx", t_ref, **extra))
        rows.append(case(f"{name} [{variant}] in-jit step", g.num_nodes, step, "numpy+networkx", t_ref,
                         scan_steps=scan_steps, **extra))
    return rows


def main(quick: bool = False, json_out: str | None = None) -> dict:
    from benchmarks._common import device_name

    device = device_name()
    t_start = time.perf_counter()
    sizes = [("drill", None), ("synthetic", 1000), ("synthetic", 10000)]
    cases = []
    for kind, n in sizes:
        g = drill_graph() if kind == "drill" else synthetic_graph(n)
        big = g.num_nodes >= 10000
        n_calls = 200 if (quick and big) else 1000
        repeats = 50 if quick else 200
        scan_repeats = 5 if quick else 10
        scan_steps = N_INPUTS if (quick and big and device == "cpu") else SCAN_STEPS
        cases += _run_case(f"plan_step {kind} {g.num_nodes}", g, n_calls, repeats,
                           5 if big else (10 if quick else 30), scan_repeats, device, scan_steps)
        print(f"[plan] {kind} {g.num_nodes}: done at {time.perf_counter() - t_start:.1f} s", flush=True)
        if json_out:  # partial result, in case a time limit cuts the run short
            from atgjax.utils.io import atomic_write_json

            atomic_write_json(json_out, {"name": "plan", "device": device, "partial": True, "cases": cases})
    return report("plan", cases, json_out,
                  note="ours: jitted plan_step incl. Bayes filter; 'per call' = from Python, one call at a time; "
                       f"'in-jit step' = a jitted lax.scan of {SCAN_STEPS} plan_steps (16 at 10^4 in a CPU --quick "
                       "run; changing goals, beliefs, observations) / its length; variants: scatter = the while-loop "
                       "scatter planner (production without plan tables), fused-unrolled = plan tables + static sweep "
                       "bound, every dense sweep unrolled (production with plan tables); references (atgjax._reference"
                       ".planner_variants): fused = fori_loop unroll 1, fused-scatter-sweeps = scatter-min sweeps, "
                       "fused-2hop / -3hop = fused 2- / 3-link relaxations (3-link skipped at 10^4); seconds")


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
