"""The agent loop every task runs (000 §III-D): observe → Bayes filter → plan_step → controller → physics.

    task = make_task(freeze(atg, ...), goal, bank, search_edges=[...], fallback=fallback_nodes(atg, goal))
    body = HandBody.create(model, mjx_model, perception_params(model, cnn), key, search, pcfg=..., weld="grasp",
                           grip_site="ratchet_grip")     # the full right hand: rotation, fingers, grasp weld
    body = HandBody(mjx_model, perception_params(model, cnn), key, search, pcfg=..., slide_act=...)  # translates
    world, state, info = agent_step(world, init_state(task, C), task, body, AgentConfig())
    world, state, infos = run_episode(world, task, body, AgentConfig(), n_steps=6)
    worlds, states, infos = run_batch(worlds, tiled_tasks, body, AgentConfig(), n_steps=6)

Edges drive the hand through their actions (`atgjax.actions`): slot 0 of an a_RP / a_RV is the hand frame,
moved to its goal pose (an a_RP's offset_pos / offset_quat in the end-effector or body reference, an a_RV's
feature goal with goal_quat absolute), along a screw path when it rotates; slots holding fingertip frames
(`atgjax.sim.HAND_FRAMES`) set the grip (close / open) and with it the grasp weld (`atgjax.agent.body`). An a_VV
translates the hand.

Pure functions of pytrees with static shapes: jit them once per (body sizes, task capacities, config, steps);
new worlds, tasks of the same capacities and new goals never recompile. See `atgjax.agent.step` for the step.
"""

from atgjax.agent.body import HandBody
from atgjax.agent.hand import GraspSpec, HandKinematics, grasp_spec, hand_kinematics
from atgjax.agent.step import (
    AgentState,
    Decision,
    act,
    agent_step,
    assign_nodes,
    decide,
    edge_command,
    edge_frames,
    execute,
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
    "GraspSpec",
    "HandBody",
    "HandKinematics",
    "Task",
    "act",
    "agent_step",
    "assign_nodes",
    "decide",
    "edge_command",
    "edge_frames",
    "execute",
    "fallback_nodes",
    "grasp_spec",
    "hand_kinematics",
    "init_state",
    "make_task",
    "node_loglik",
    "run_batch",
    "run_episode",
    "stack_tasks",
    "vv_clusters",
]
