"""`ATG`: the host-side Aspect Transition Graph builder (plain Python, for demonstrations, files and drawings).

An ATG is a directed multigraph G = (X, U) of aspect nodes and action edges (x1, x2, a); several edges may
join the same pair (Robotics-TR §1). A node belongs to one ATG (`atg_id`) and one feature cluster
(`cluster_id`) and carries its `Aspect`; an edge carries its action (`atgjax.actions`). Equivalence links
join nodes of different ATGs that show the same aspect, so that planning may pass between them
(ICRA'17 §III-D). A visual-visual action is two edges (tool → interaction, target → interaction) that
share one action and name each other as `pair`.

`ATG.freeze(...)` turns the builder into the padded `DeviceATG` used by the jitted planner.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

from atgjax.actions.types import KIND_VV, ActionArrays, RobotProprio, RobotVisual, VisualVisual, kind_name

ActionLike = RobotVisual | RobotProprio | VisualVisual | ActionArrays

DEFAULT_EPS_RADIUS = 0.01  # ε-region radius of an aspect (observation-space units, here metres), Robotics-TR §1
DEFAULT_ROA_RADIUS = 0.05  # region-of-attraction radius of the controller converging to it


@dataclasses.dataclass
class Node:
    """One aspect node.

    Attributes:
      aspect: the node's `atgjax.aspects.Aspect` (None for a structural node with no observation, e.g. the
        drill construction's intermediate node).
      atg_id: the ATG (demonstration / sub-task) the node belongs to.
      cluster_id: the feature cluster (object, or objects in contact) it was observed as.
      name: a label for drawings and exports.
      thumbnail: optional (H, W, 3) image (uint8 or float in [0, 1]) of the cluster crop, for drawings.
      eps_radius: ε-region radius (task configuration, Robotics-TR §1).
      roa_radius: region-of-attraction radius of the convergent controller referenced to this aspect.
      background: the node belongs to the background ATG (clusters that are not manipulation targets).
    """

    aspect: Any = None
    atg_id: int = 0
    cluster_id: int = 0
    name: str = ""
    thumbnail: np.ndarray | None = None
    eps_radius: float = DEFAULT_EPS_RADIUS
    roa_radius: float = DEFAULT_ROA_RADIUS
    background: bool = False


@dataclasses.dataclass
class Edge:
    """One action edge (src, dst, action). `pair` is the partner edge of a visual-visual action (-1 if none);
    `cost` is the planning cost (1 per action by default, so shortest = fewest actions)."""

    src: int
    dst: int
    action: ActionLike
    name: str = ""
    cost: float = 1.0
    pair: int = -1

    @property
    def kind(self) -> int:
        return int(self.action.kind)


class ATG:
    """A host-side ATG multigraph. Node and edge ids are their list indices.

    Example:
      >>> g = ATG()
      >>> a, b = g.add_node(aspect_a, name="pregrasp"), g.add_node(aspect_b, name="grasped")
      >>> e = g.add_edge(a, b, RobotProprio.create([0], [[0, 0, -0.05]]))
    """

    def __init__(self, name: str = "atg", metadata: dict | None = None):
        self.name = name
        self.nodes: list[Node] = []
        self.edges: list[Edge] = []
        self.equivalences: list[tuple[int, int]] = []  # unordered pairs (i < j), no duplicates
        # e.g. {"weights": identity dict of the CNN the aspects were computed with}
        self.metadata: dict = dict(metadata or {})

    # ---------------------------------------------------------------- building
    @property
    def num_nodes(self) -> int:
        return len(self.nodes)

    @property
    def num_edges(self) -> int:
        return len(self.edges)

    def add_node(self, aspect=None, *, atg_id: int = 0, cluster_id: int = 0, name: str = "", thumbnail=None,
                 eps_radius: float = DEFAULT_EPS_RADIUS, roa_radius: float = DEFAULT_ROA_RADIUS,
                 background: bool = False) -> int:
        """Add an aspect node; returns its id."""
        if eps_radius < 0 or roa_radius < 0:
            raise ValueError(f"eps_radius/roa_radius: expected >= 0, got {eps_radius}, {roa_radius}")
        if thumbnail is not None:
            thumbnail = np.asarray(thumbnail)
            if thumbnail.ndim != 3 or thumbnail.shape[-1] != 3:
                raise ValueError(f"thumbnail: expected shape (H, W, 3), got {thumbnail.shape}")
        self.nodes.append(Node(aspect, int(atg_id), int(cluster_id), str(name) or f"x{len(self.nodes)}",
                               thumbnail, float(eps_radius), float(roa_radius), bool(background)))
        return len(self.nodes) - 1

    def _check_node(self, name: str, i) -> int:
        if not isinstance(i, (int, np.integer)) or not 0 <= int(i) < len(self.nodes):
            raise ValueError(f"{name}: expected a node id in [0, {len(self.nodes)}), got {i!r}")
        return int(i)

    def add_edge(self, src: int, dst: int, action: ActionLike, *, name: str = "", cost: float = 1.0) -> int:
        """Add an action edge src → dst; returns its id. A `VisualVisual` action needs `add_visual_visual`."""
        src, dst = self._check_node("src", src), self._check_node("dst", dst)
        if not isinstance(action, (RobotVisual, RobotProprio, VisualVisual, ActionArrays)):
            raise TypeError(f"action: expected an atgjax.actions action, got {type(action).__name__}")
        if int(action.kind) == KIND_VV:
            raise ValueError("action: a visual-visual action is two paired edges; use add_visual_visual")
        if not cost > 0:
            raise ValueError(f"cost: expected > 0, got {cost}")
        self.edges.append(Edge(src, dst, action, name or kind_name(action.kind), float(cost)))
        return len(self.edges) - 1

    def add_visual_visual(self, tool: int, target: int, interaction: int, action, *, name: str = "",
                          cost: float = 1.0) -> tuple[int, int]:
        """Add an a_VV as its two edges tool → interaction and target → interaction (ICRA'17 §III-B2).

        The planner executes either edge only when both the tool and the target aspects are observed (and plans
        through them while their source is not observed yet: `atgjax.graph.planner.usable_edges`).
        Returns (tool_edge_id, target_edge_id).
        """
        tool, target = self._check_node("tool", tool), self._check_node("target", target)
        interaction = self._check_node("interaction", interaction)
        if int(action.kind) != KIND_VV:
            raise ValueError(f"action: expected a VisualVisual action, got kind {kind_name(action.kind)}")
        if tool == target:
            raise ValueError("target: must differ from tool")
        e1, e2 = len(self.edges), len(self.edges) + 1
        label = name or "a_VV"
        self.edges.append(Edge(tool, interaction, action, label, float(cost), pair=e2))
        self.edges.append(Edge(target, interaction, action, label, float(cost), pair=e1))
        return e1, e2

    def add_equivalence(self, a: int, b: int) -> None:
        """Declare nodes a and b equivalent (same aspect, usually in different ATGs)."""
        a, b = self._check_node("a", a), self._check_node("b", b)
        if a == b:
            raise ValueError("b: a node is trivially equivalent to itself")
        pair = (min(a, b), max(a, b))
        if pair not in self.equivalences:
            self.equivalences.append(pair)

    # ---------------------------------------------------------------- queries
    def out_edges(self, node: int) -> list[int]:
        return [i for i, e in enumerate(self.edges) if e.src == node]

    def in_edges(self, node: int) -> list[int]:
        return [i for i, e in enumerate(self.edges) if e.dst == node]

    def atg_ids(self) -> list[int]:
        return sorted({n.atg_id for n in self.nodes})

    def nodes_of(self, atg_id: int) -> list[int]:
        return [i for i, n in enumerate(self.nodes) if n.atg_id == atg_id]

    def start_nodes(self, atg_id: int) -> list[int]:
        """Nodes of ATG `atg_id` with no incoming edge from the same ATG."""
        mine = set(self.nodes_of(atg_id))
        has_in = {e.dst for e in self.edges if e.src in mine and e.dst in mine}
        return [i for i in sorted(mine) if i not in has_in]

    def end_nodes(self, atg_id: int) -> list[int]:
        """Nodes of ATG `atg_id` with no outgoing edge within the same ATG."""
        mine = set(self.nodes_of(atg_id))
        has_out = {e.src for e in self.edges if e.src in mine and e.dst in mine}
        return [i for i in sorted(mine) if i not in has_out]

    def equivalent_to(self, node: int) -> list[int]:
        return sorted({b if a == node else a for a, b in self.equivalences if node in (a, b)})

    def copy(self) -> "ATG":
        g = ATG(self.name, dict(self.metadata))
        g.nodes = [dataclasses.replace(n) for n in self.nodes]
        g.edges = [dataclasses.replace(e) for e in self.edges]
        g.equivalences = list(self.equivalences)
        return g

    def to_networkx(self, include_equivalences: bool = True):
        """A `networkx.MultiDiGraph`: node attrs atg_id, cluster_id, name; edge attrs key=edge id, kind, cost;
        equivalence links as two edges of kind 'equivalent' (key 'eq<i>-<j>')."""
        import networkx as nx

        g = nx.MultiDiGraph(name=self.name)
        for i, n in enumerate(self.nodes):
            g.add_node(i, atg_id=n.atg_id, cluster_id=n.cluster_id, name=n.name, background=n.background)
        for i, e in enumerate(self.edges):
            g.add_edge(e.src, e.dst, key=i, kind=kind_name(e.kind), cost=e.cost, name=e.name, pair=e.pair)
        if include_equivalences:
            for a, b in self.equivalences:
                g.add_edge(a, b, key=f"eq{a}-{b}", kind="equivalent", cost=0.0)
                g.add_edge(b, a, key=f"eq{b}-{a}", kind="equivalent", cost=0.0)
        return g

    def freeze(self, node_capacity: int | None = None, edge_capacity: int | None = None, *, n_slots: int | None = None,
               n_refs: int | None = None, equiv_capacity: int | None = None):
        """The padded device form; see `atgjax.graph.device.freeze`."""
        from atgjax.graph.device import freeze

        return freeze(self, node_capacity, edge_capacity, n_slots=n_slots, n_refs=n_refs, equiv_capacity=equiv_capacity)

    def bank(self, capacity: int | None = None, num_features: int | None = None):
        """An `atgjax.aspects.AspectBank` holding node i's aspect in slot i (nodes without an aspect leave
        their slot empty), tagged with atg_id and node_id. Capacity defaults to the number of nodes."""
        from atgjax.aspects import AspectBank

        capacity = capacity or max(1, self.num_nodes)
        with_aspect = [i for i, n in enumerate(self.nodes) if n.aspect is not None]
        if not with_aspect:
            raise ValueError("atg: no node carries an aspect")
        if len(with_aspect) == self.num_nodes:
            return AspectBank.from_aspects([n.aspect for n in self.nodes], capacity,
                                           atg_ids=[n.atg_id for n in self.nodes], node_ids=list(range(self.num_nodes)),
                                           num_features=num_features)
        # Keep slot == node id: fill placeholder slots with the first aspect, then clear them.
        filler = self.nodes[with_aspect[0]].aspect
        aspects = [n.aspect if n.aspect is not None else filler for n in self.nodes]
        bank = AspectBank.from_aspects(aspects, capacity, atg_ids=[n.atg_id for n in self.nodes],
                                       node_ids=list(range(self.num_nodes)), num_features=num_features)
        for i, n in enumerate(self.nodes):
            if n.aspect is None:
                bank = bank.remove(i)
        return bank

    def summary(self) -> dict:
        kinds = {}
        for e in self.edges:
            kinds[kind_name(e.kind)] = kinds.get(kind_name(e.kind), 0) + 1
        return {"name": self.name, "nodes": self.num_nodes, "edges": self.num_edges, "atgs": len(self.atg_ids()),
                "equivalences": len(self.equivalences), "edge_kinds": kinds}

    def __repr__(self) -> str:
        s = self.summary()
        return f"ATG({s['name']!r}, nodes={s['nodes']}, edges={s['edges']}, atgs={s['atgs']}, equivalences={s['equivalences']})"


def chain(actions: Iterable[ActionLike], aspects=None, *, atg_id: int = 0, cluster_id: int = 0, name: str = "demo",
          graph: ATG | None = None) -> tuple[ATG, list[int]]:
    """A demonstration ATG: nodes x0 → x1 → ... joined by the given actions (one node per intermediate step).

    Args:
      actions: the n actions (not a_VV; add those with `add_visual_visual`).
      aspects: n + 1 aspects (or None for aspect-less nodes).
      graph: add to this ATG instead of a new one.

    Returns:
      (atg, node ids).
    """
    actions = list(actions)
    aspects = [None] * (len(actions) + 1) if aspects is None else list(aspects)
    if len(aspects) != len(actions) + 1:
        raise ValueError(f"aspects: expected {len(actions) + 1} (one more than actions), got {len(aspects)}")
    g = graph if graph is not None else ATG(name)
    ids = [g.add_node(a, atg_id=atg_id, cluster_id=cluster_id, name=f"{name}.{i}") for i, a in enumerate(aspects)]
    for i, act in enumerate(actions):
        g.add_edge(ids[i], ids[i + 1], act)
    return g, ids
