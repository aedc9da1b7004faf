"""The agent loop every task runs (000 §III-D): observe → Bayes filter → plan_step → controller → physics.

    task = make_task(freeze(atg, ...), goal, bank, search_edges=[...], fallback=fallback_nodes(atg, goal))
    body = HandBody(mjx_model, perception_params(model, cnn), key, search, pcfg=..., slide_act=...)
    world, state, info = agent_step(world, init_state(task, C), task, body, AgentConfig())
    world, state, infos = run_episode(world, task, body, AgentConfig(), n_steps=6)
    worlds, states, infos = run_batch(worlds, tiled_tasks, body, AgentConfig(), n_steps=6)

Pure functions of pytrees with static shapes: jit them once per (body sizes, task capacities, config, steps);
new worlds, tasks of the same capacities and new goals never recompile. See `atgjax.agent.step` for the step.
"""

from atgjax.agent.body import HandBody
from atgjax.agent.step import (
    AgentState,
    Decision,
    act,
    agent_step,
    assign_nodes,
    decide,
    edge_command,
    init_state,
    node_loglik,
    run_batch,
    run_episode,
    vv_clusters,
)
from atgjax.agent.task import AgentConfig, Task, fallback_nodes, make_task, stack_tasks

__all__ = [
    "AgentConfig",
    "AgentState",
    "Decision",
    "HandBody",
    "Task",
    "act",
    "agent_step",
    "assign_nodes",
    "decide",
    "edge_command",
    "fallback_nodes",
    "init_state",
    "make_task",
    "node_loglik",
    "run_batch",
    "run_episode",
    "stack_tasks",
    "vv_clusters",
]
