"""Simulation: MuJoCo scenes of the papers' tasks, batched MJX worlds, jitted rollouts, a JAX ray-cast RGB-D
renderer, robot frames + wrist force, and ground truth. Controllers live in `atgjax.actions.controllers`.

    model = build_model("socket_placement"); mjx_model = mjx.put_model(model)
    worlds = make_worlds(model, paper_grid(), mjx_model=mjx_model)
    worlds, cstate, traj = rollout(mjx_model, worlds, n_steps, controller=c, controller_state=s, control_every=10)
    out = render_batch(mjx_model, worlds.data, HEAD_CAMERA, 227, 227, shading)

The ratchet task's bolt angle and subtask predicates (grasped, mated, tightened, removed, replaced) are in
`atgjax.sim.ratchet` (`subtask_status(model, data)`).
"""

from atgjax.sim import ratchet
from atgjax.sim.ratchet import bolt_angle, subtask_status
from atgjax.sim.render import RenderOutput, camera_intrinsics, camera_pose, render, render_batch, render_reference
from atgjax.sim.shading import Shading, shading_from_model
from atgjax.sim.rollout import Trajectory, rollout, step
from atgjax.sim.scenes import (
    DIMENSIONS,
    HEAD_CAMERA,
    OVERHEAD_CAMERA,
    SCENES,
    build_model,
    hand_joint_names,
    name_id,
)
from atgjax.sim.sensors import FRAME_INDEX, HAND_FRAMES, ROBOT_FRAMES, force_feature, robot_frames, wrist_force_body
from atgjax.sim.truth import (
    bolt_position,
    is_seated,
    seated_socket_target,
    socket_error,
    socket_head_geom_ids,
    socket_position,
)
from atgjax.sim.worlds import Perturbation, Worlds, make_worlds, paper_grid, to_mujoco_data

__all__ = [
    "DIMENSIONS",
    "FRAME_INDEX",
    "HAND_FRAMES",
    "HEAD_CAMERA",
    "OVERHEAD_CAMERA",
    "Perturbation",
    "ROBOT_FRAMES",
    "RenderOutput",
    "SCENES",
    "Shading",
    "Trajectory",
    "Worlds",
    "bolt_angle",
    "bolt_position",
    "build_model",
    "camera_intrinsics",
    "camera_pose",
    "force_feature",
    "hand_joint_names",
    "is_seated",
    "make_worlds",
    "name_id",
    "paper_grid",
    "ratchet",
    "render",
    "render_batch",
    "render_reference",
    "robot_frames",
    "rollout",
    "seated_socket_target",
    "shading_from_model",
    "socket_error",
    "socket_head_geom_ids",
    "socket_position",
    "step",
    "subtask_status",
    "to_mujoco_data",
    "wrist_force_body",
]
