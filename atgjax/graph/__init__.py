"""Aspect Transition Graphs: the host multigraph builder, its frozen device form, the Bayes filter, jitted
planning to a goal aspect, combining ATGs, properties, files and drawings (Robotics-TR §1, ICRA'17 §III-D,
Humanoids'16 §IV-B2)."""

from atgjax.graph.atg import ATG, Edge, Node, chain
from atgjax.graph.device import DeviceATG, freeze
from atgjax.graph.filter import (
    FilterParams,
    filter_step,
    map_nodes,
    node_log_likelihood,
    predict,
    transition_log_weights,
    uniform_belief,
    update,
)
from atgjax.graph.planner import (
    Observation,
    PlannerParams,
    PlanResult,
    distances_to_goal,
    next_edge,
    plan_step,
    plan_step_aspects,
    shortest_path,
    usable_edges,
)

__all__ = [
    "ATG",
    "DeviceATG",
    "Edge",
    "FilterParams",
    "Node",
    "Observation",
    "PlanResult",
    "PlannerParams",
    "chain",
    "distances_to_goal",
    "filter_step",
    "freeze",
    "map_nodes",
    "next_edge",
    "node_log_likelihood",
    "plan_step",
    "plan_step_aspects",
    "predict",
    "shortest_path",
    "transition_log_weights",
    "uniform_belief",
    "update",
    "usable_edges",
]
