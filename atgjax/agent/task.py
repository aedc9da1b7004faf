"""A task for the agent loop: its ATG set (device form), aspect memory, goal aspect and static knobs.

    task = make_task(atg, goal=seated_node, bank=bank, search_edges=[mating_edge])    # host side, once
    tasks = stack_tasks([task_1, ..., task_A])                                       # equal capacities

A `Task` is a pytree of arrays (changing its contents never recompiles; stacked tasks are vmapped over, e.g.
the socket study's ATGs learned from n = 1..5 demonstrations). `AgentConfig` holds the static knobs.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.actions.translation import COMBINE_MODES
from atgjax.aspects import AspectBank, LikelihoodParams
from atgjax.graph.device import DeviceATG
from atgjax.graph.planner import PlannerParams


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Static knobs of the agent loop (hashable: part of the compiled program's key).

    Attributes:
      max_repeats: a_VV executions at most per edge (0 = each action's own `max_repeats`).
      converged_m: an a_VV has converged when its commanded hand translation is shorter than this, metres.
      gain: fraction of an a_VV's translation executed per repeat.
      combine, consensus_m: how an a_VV combines its pairs' translations (`atgjax.actions.combine_pair_moves`).
      distinct_nodes: the MAP assignment gives distinct clusters distinct aspect nodes (each cluster is one
        object; `assign_nodes`), else the filter's per-cluster MAP.
    """

    max_repeats: int = 0
    converged_m: float = 0.001
    gain: float = 1.0
    combine: str = "mean"
    consensus_m: float = 0.005
    distinct_nodes: bool = True

    def __post_init__(self):
        if self.combine not in COMBINE_MODES:
            raise ValueError(f"combine: expected one of {COMBINE_MODES}, got {self.combine!r}")
        if self.max_repeats < 0:
            raise ValueError(f"max_repeats: expected >= 0, got {self.max_repeats}")
        if not self.converged_m >= 0 or not self.gain > 0:
            raise ValueError(f"converged_m >= 0 and gain > 0 expected, got {self.converged_m}, {self.gain}")


@struct.dataclass
class Task:
    """What the agent is asked to do, as arrays.

    Attributes:
      datg: `DeviceATG` of the task's ATG set (N nodes, E edges).
      bank: `AspectBank` (S slots) of memorised aspects; `bank.node_id[s]` is the node slot s remembers (several
        slots may remember one node, e.g. one per demonstration: a node's likelihood is its best slot's).
      goal: () int32 goal aspect node.
      edge_search: (E,) bool the edge's action incorporates the structural search (the mating a_RP).
      fallback: (N,) int32 the node to plan from when no MAP node has a path to the goal (the most similar node
        that has one: the paper's merge of similar nodes), -1 none.
      planner: `PlannerParams` (filter constants, equivalence cost); likelihood: `LikelihoodParams`.
    """

    datg: DeviceATG
    bank: AspectBank
    goal: jnp.ndarray
    edge_search: jnp.ndarray
    fallback: jnp.ndarray
    planner: PlannerParams
    likelihood: LikelihoodParams

    @property
    def node_capacity(self) -> int:
        return self.datg.node_capacity


def _reaches(atg, goal: int) -> np.ndarray:
    """(N,) bool: the node has a path to `goal` over action edges and equivalences (host BFS, every edge usable)."""
    n = atg.num_nodes
    back: list[list[int]] = [[] for _ in range(n)]
    for e in atg.edges:
        back[e.dst].append(e.src)
    for a, b in atg.equivalences:
        back[a].append(b)
        back[b].append(a)
    seen = np.zeros(n, bool)
    seen[goal] = True
    todo = deque([goal])
    while todo:
        v = todo.popleft()
        for u in back[v]:
            if not seen[u]:
                seen[u] = True
                todo.append(u)
    return seen


def fallback_nodes(atg, goal: int, similarity=None) -> np.ndarray:
    """(N,) int32 per node the most similar other node with a path to `goal` (itself if it has one; -1 none).

    Args:
      atg: `atgjax.graph.ATG`; goal: goal node id.
      similarity: (N, N) aspect log-similarity (default `atgjax.graph.ops.node_similarity`; -inf = none).
    """
    from atgjax.graph.ops import node_similarity

    n = atg.num_nodes
    ok = _reaches(atg, goal)
    sim = np.asarray(node_similarity(atg) if similarity is None else similarity, np.float64)
    if sim.shape != (n, n):
        raise ValueError(f"similarity: expected shape ({n}, {n}), got {sim.shape}")
    out = np.where(ok, np.arange(n), -1).astype(np.int32)
    for i in np.flatnonzero(~ok):
        s = np.where(ok, sim[i], -np.inf)
        s[i] = -np.inf
        j = int(np.argmax(s))
        if np.isfinite(s[j]):
            out[i] = j
    return out


def make_task(datg: DeviceATG, goal: int, bank: AspectBank, *, search_edges=(), fallback=None,
              planner: PlannerParams | None = None, likelihood: LikelihoodParams | None = None) -> Task:
    """A `Task` (host side, explicit checks).

    Args:
      datg: `DeviceATG` (`atgjax.graph.freeze`, optionally `with_plan_tables`).
      goal: goal node id; bank: aspect memory with `node_id` tags in [0, N) (-1 = unused slot).
      search_edges: edge ids whose action incorporates the structural search.
      fallback: (N,) int32 (`fallback_nodes`) or None (no merge fallback).

    Raises:
      TypeError / ValueError naming the argument.
    """
    if not isinstance(datg, DeviceATG):
        raise TypeError(f"datg: expected a DeviceATG, got {type(datg).__name__}")
    if not isinstance(bank, AspectBank):
        raise TypeError(f"bank: expected an AspectBank, got {type(bank).__name__}")
    n, e = datg.node_capacity, datg.edge_capacity
    if not 0 <= int(goal) < n or not bool(np.asarray(datg.node_valid)[int(goal)]):
        raise ValueError(f"goal: expected a valid node id in [0, {n}), got {goal}")
    node_id = np.asarray(bank.node_id)[np.asarray(bank.valid)]
    if np.any((node_id < 0) | (node_id >= n)):
        raise ValueError(f"bank.node_id: every used slot must name a node in [0, {n}), got {sorted(set(node_id.tolist()))}")
    search = np.zeros(e, bool)
    for i in search_edges:
        if not 0 <= int(i) < e:
            raise ValueError(f"search_edges: edge id {i} not in [0, {e})")
        search[int(i)] = True
    fb = -np.ones(n, np.int32)
    if fallback is not None:
        f = np.asarray(fallback, np.int32).reshape(-1)
        if f.shape[0] > n or np.any(f >= n):
            raise ValueError(f"fallback: expected at most {n} node ids < {n}, got shape {f.shape}")
        fb[: f.shape[0]] = f
    return Task(datg=datg, bank=bank, goal=jnp.asarray(int(goal), jnp.int32), edge_search=jnp.asarray(search),
                fallback=jnp.asarray(fb), planner=PlannerParams.default() if planner is None else planner,
                likelihood=LikelihoodParams.default() if likelihood is None else likelihood)


def stack_tasks(tasks) -> Task:
    """Stack tasks of equal capacities (nodes, edges, bank slots, action capacity) along a new leading axis."""
    tasks = list(tasks)
    if not tasks:
        raise ValueError("tasks: expected at least one task")
    shapes = [jax.tree_util.tree_map(np.shape, t) for t in tasks]
    for i, s in enumerate(shapes[1:], 1):
        if s != shapes[0]:
            raise ValueError(f"tasks: task {i} has other capacities than task 0 (freeze both with the same "
                             "node / edge / action capacities and banks of one capacity)")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *tasks)
