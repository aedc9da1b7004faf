"""How a floating hand realises a commanded frame motion: joint targets along a screw path, grip and grasp weld.

The scenes' hands (`atgjax.sim.scenes`) are a body `<side>_hand` on 3 world slides and 3 palm hinges (R = Rx·Ry·Rz,
about the body origin) plus three finger hinges, all position actuators. `HandKinematics` holds what the body
needs of them (read once from the model at its reference configuration, host side); the functions below are
pure, for one world (vmap them):

  arm_plan(kin, ctrl, move, turn, pivot, substeps, n_steps)
      the hand's rigid motion x ↦ ΔR (x − pivot) + pivot + move (world) applied to its commanded pose (the
      actuator targets, not the sagging measured pose), as a screw: T(s) = exp(s · log T_Δ), knots s = k / n,
      k = 1..n (n = `substeps`), joint targets linear between knots, each segment `n_steps // (n + 1)` physics
      steps with a velocity lead (targets + (kv / kp) q̇, so the slides (kv / kp = 0.02 s) and the slower palm
      hinges (0.04 s) stay on the path together), then the last segment holds the goal. A motion without a
      rotation is a jump to the final targets (slides += move exactly, hinges kept): a position-servoed
      translation from rest already follows the straight line, and translation-only tasks keep their outcomes.
      Measured (C MuJoCo, free right hand, 30° about a point 0.13 m ahead, 60 steps, 5 knots): the palm stays
      within 0.18 mm of the circle and the point ahead within 0.66 mm of its place; a jump of the targets: 4.8
      and 21 mm; knots held without interpolation: 0.19 and 6.2 mm; linear without the lead: 0.18 and 5.4 mm.
  finger_targets(kin, ctrl_fingers, tips_palm, tips_valid)
      fingertip goals (in the palm body's goal frame) → finger hinge angle by inverse kinematics about the
      hinge axis, then the grip rule: past half-closed → closed (the joint's upper limit, 1.4 rad), else open
      (0 rad); fingers without a goal keep their targets. The object stops the fingers where they touch it.
  weld_update(grasp, world, palm_site, release, close)
      the grasp weld (000 §IV-A: "grasped" is a weld at the pose reached): released when the fingers open,
      activated at the relative pose reached when they close with the palm frame within `grasp.radius_m`
      of the object's grip site. The order of arm and fingers within the rollout is `HandBody.execute`'s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry import se3
from atgjax.sim.scenes import hand_joint_names, name_id
from atgjax.sim.sensors import FRAME_INDEX, HAND_FRAMES

ROT_EPS_RAD = 1e-6  # a commanded rotation smaller than this is not executed (the hinges keep their targets)


@struct.dataclass
class HandKinematics:
    """One floating hand's actuators and geometry (a pytree; ids are static).

    Attributes:
      act: (9,) actuator ids x, y, z, rx, ry, rz, index, middle, thumb; qadr: (9,) their joints' qpos addresses.
      palm_site: site of the hand's palm frame; palm_body: the fingers' parent body (the weld's hand body).
      tip_frames: (3,) indices into `atgjax.sim.ROBOT_FRAMES` of the index, middle and thumb tips.
      home: (3,) world position of the hand body at zero slides; slide_axes: (3, 3) world axes (columns) of
        the x, y, z slides; rot_home: (3, 3) the hand body's world rotation at zero hinges.
      finger_anchor, finger_axis: (3, 3) each finger hinge's point and unit axis in the palm body frame;
      finger_tip0: (3, 3) each fingertip site at zero angle, palm body frame.
      finger_open, finger_closed: (3,) finger targets of the open / closed grip, radians (0 and the joint's
        upper limit).
      lead_s: (6,) kv / kp of the slide and palm hinge actuators, seconds (the velocity lead).
      dt: () physics timestep, seconds.
    """

    home: jnp.ndarray
    slide_axes: jnp.ndarray
    rot_home: jnp.ndarray
    finger_anchor: jnp.ndarray
    finger_axis: jnp.ndarray
    finger_tip0: jnp.ndarray
    finger_open: jnp.ndarray
    finger_closed: jnp.ndarray
    lead_s: jnp.ndarray
    dt: jnp.ndarray
    act: tuple = struct.field(pytree_node=False, default=())
    qadr: tuple = struct.field(pytree_node=False, default=())
    palm_site: int = struct.field(pytree_node=False, default=-1)
    palm_body: int = struct.field(pytree_node=False, default=-1)
    tip_frames: tuple = struct.field(pytree_node=False, default=())


@struct.dataclass
class GraspSpec:
    """The grasp weld a hand activates when it closes on an object (static ids, one radius).

    Attributes:
      eq: the weld equality's id (body1 = the hand's palm body, body2 = the object); hand_body, object_body:
        its bodies; grip_site: the object's grip site (-1: the object body's origin).
      radius_m: () the palm frame must be within this distance of the grip site when the fingers close.
    """

    radius_m: jnp.ndarray
    eq: int = struct.field(pytree_node=False, default=-1)
    hand_body: int = struct.field(pytree_node=False, default=-1)
    object_body: int = struct.field(pytree_node=False, default=-1)
    grip_site: int = struct.field(pytree_node=False, default=-1)


def hand_kinematics(model, side: str = "right") -> HandKinematics:
    """`HandKinematics` of a hand of an atgjax scene (`mujoco.MjModel`), from MuJoCo's kinematics at qpos0.

    Raises:
      ValueError: the hand is not the scenes' floating hand (slides then hinges about body x, y, z at the
        body origin, fingers on hinges in one palm body), or a name is missing.
    """
    import mujoco

    joints = hand_joint_names(side)
    act = tuple(name_id(model, "actuator", j) for j in joints)
    jid = [name_id(model, "joint", j) for j in joints]
    if any(int(model.actuator_trnid[a, 0]) != j for a, j in zip(act, jid)):
        raise ValueError(f"side {side!r}: actuators must drive the joints of the same name")
    types = [int(model.jnt_type[j]) for j in jid]
    slide, hinge = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)
    if types != [slide] * 3 + [hinge] * 6:
        raise ValueError(f"side {side!r}: expected 3 slides then 6 hinges, got joint types {types}")
    hand = name_id(model, "body", f"{side}_hand")
    if len({int(model.jnt_bodyid[j]) for j in jid[:6]} | {hand}) != 1:
        raise ValueError(f"side {side!r}: the slides and palm hinges must all be joints of body {side}_hand")
    for k, j in enumerate(jid[3:6]):
        if not np.allclose(model.jnt_axis[j], np.eye(3)[k]) or not np.allclose(model.jnt_pos[j], 0.0):
            raise ValueError(f"joint {joints[3 + k]}: expected the hand body's {'xyz'[k]} axis through its origin")
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    r_hand, p_hand = data.xmat[hand].reshape(3, 3), data.xpos[hand].copy()
    palm_site = name_id(model, "site", HAND_FRAMES[side][0])
    palm_body = int(model.site_bodyid[palm_site])
    finger_bodies = {int(model.jnt_bodyid[j]) for j in jid[6:]}
    if any(int(model.body_parentid[b]) != palm_body for b in finger_bodies):
        raise ValueError(f"side {side!r}: the fingers must be children of the palm frame's body")
    r_palm, p_palm = data.xmat[palm_body].reshape(3, 3), data.xpos[palm_body]
    to_palm = lambda x: r_palm.T @ (np.asarray(x) - p_palm)  # noqa: E731
    tips = [name_id(model, "site", n) for n in HAND_FRAMES[side][1:]]
    lead = -model.actuator_biasprm[list(act[:6]), 2] / model.actuator_gainprm[list(act[:6]), 0]
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float64), jnp.float32)  # noqa: E731
    return HandKinematics(
        home=f32(p_hand), slide_axes=f32(np.stack([data.xaxis[j] for j in jid[:3]], axis=1)), rot_home=f32(r_hand),
        finger_anchor=f32([to_palm(data.xanchor[j]) for j in jid[6:]]),
        finger_axis=f32([r_palm.T @ data.xaxis[j] for j in jid[6:]]),
        finger_tip0=f32([to_palm(data.site_xpos[s]) for s in tips]),
        finger_open=f32(np.zeros(3)), finger_closed=f32(model.jnt_range[jid[6:], 1]), lead_s=f32(lead),
        dt=f32(model.opt.timestep), act=act, qadr=tuple(int(model.jnt_qposadr[j]) for j in jid), palm_site=palm_site,
        palm_body=palm_body, tip_frames=tuple(FRAME_INDEX[n] for n in HAND_FRAMES[side][1:]))


def grasp_spec(model, kin: HandKinematics, weld: str = "grasp", grip_site: str | None = None,
               radius_m: float = 0.03) -> GraspSpec:
    """The `GraspSpec` of weld `weld` (body1 must be the hand's palm body) and the object's grip site.

    Raises:
      ValueError: no such weld, it is not body-body or not held by this hand, or the site is missing.
    """
    import mujoco

    eq = name_id(model, "equality", weld)
    weld_type, body_type = int(mujoco.mjtEq.mjEQ_WELD), int(mujoco.mjtObj.mjOBJ_BODY)
    if int(model.eq_type[eq]) != weld_type or int(model.eq_objtype[eq]) != body_type:
        raise ValueError(f"weld: equality {weld!r} is not a body-body weld")
    if int(model.eq_obj1id[eq]) != kin.palm_body:
        raise ValueError(f"weld: equality {weld!r}'s body1 is not the hand's palm body")
    if not radius_m > 0:
        raise ValueError(f"radius_m: expected > 0, got {radius_m}")
    site = -1 if grip_site is None else name_id(model, "site", grip_site)
    return GraspSpec(radius_m=jnp.asarray(radius_m, jnp.float32), eq=eq, hand_body=kin.palm_body,
                     object_body=int(model.eq_obj2id[eq]), grip_site=site)


def _arm_pose(kin: HandKinematics, q):
    """Commanded hand-body pose (pos (3,), rot (3, 3)), world, of arm targets q (6,): slides, hinges."""
    return kin.home + kin.slide_axes @ q[:3], kin.rot_home @ se3.euler_xyz_to_mat(q[3:6])


def _arm_q(kin: HandKinematics, pos, rot, q_ref):
    """Arm targets (6,) of a hand-body pose; hinge angles unwrapped to within π of q_ref's."""
    slides = jnp.linalg.solve(kin.slide_axes, pos - kin.home)
    hinges = se3.wrap_near(se3.mat_to_euler_xyz(kin.rot_home.T @ rot, q_ref[3:6]), q_ref[3:6])
    return jnp.concatenate([slides, hinges])


def rigid_motion(move, turn, pivot):
    """The world pose (rot (3, 3), pos (3,)) of x ↦ ΔR (x − pivot) + pivot + move, ΔR = quat `turn` (4,)."""
    rot = se3.quat_to_mat(turn)
    return rot, pivot + move - rot @ pivot


def arm_plan(kin: HandKinematics, ctrl, move, turn, pivot, substeps: int, n_steps: int):
    """Per-physics-step arm targets (n_steps, 6) and whether the motion rotates (see the module docstring).

    Args:
      ctrl: (nu,) current actuator targets; move: (3,) metres, turn: (4,) quaternion, pivot: (3,) metres (the
        motion, world frame); substeps: knots n of the screw path; n_steps: physics steps, a multiple of n + 1.
    """
    q0 = ctrl[jnp.asarray(kin.act[:6])]
    jump = q0.at[:3].add(move)  # no rotation: the translation alone, as the slides' targets
    rotates = se3.quat_angle(turn) > ROT_EPS_RAD
    rot_d, pos_d = rigid_motion(move, turn, pivot)
    twist = se3.se3_log(rot_d, pos_d)
    p0, r0 = _arm_pose(kin, q0)

    def knot(q_prev, s):
        rot_s, pos_s = se3.se3_exp(s * twist)
        q = _arm_q(kin, rot_s @ p0 + pos_s, rot_s @ r0, q_prev)
        return q, q

    s = jnp.arange(1, substeps + 1, dtype=jnp.float32) / substeps
    _, knots = jax.lax.scan(knot, q0, s)
    knots = jnp.concatenate([q0[None], knots, knots[-1:]])  # q_0 .. q_n, and q_n again for the hold
    seg_len = n_steps // (substeps + 1)
    t = jnp.arange(n_steps)
    seg = jnp.minimum(t // seg_len, substeps)
    ramp = t < substeps * seg_len
    frac = jnp.where(ramp, (t - seg * seg_len + 1) / seg_len, 1.0)[:, None]
    step = knots[seg + 1] - knots[seg]
    lead = jnp.where(ramp[:, None], step * (kin.lead_s / (seg_len * kin.dt))[None, :], 0.0)
    path = knots[seg] + frac * step + lead
    return jnp.where(rotates, path, jump[None, :]), rotates


def finger_targets(kin: HandKinematics, ctrl_fingers, tips_palm, tips_valid):
    """Finger targets (3,): each fingertip goal (3, 3), palm body frame, where tips_valid (3,), to its hinge
    angle (the angle about the hinge axis between the tip at zero and the goal, both seen from the axis), then
    past half of `finger_closed` → closed, else open; fingers without a goal keep ctrl_fingers (3,)."""
    a = kin.finger_axis

    def perp(x):  # component of x (3, 3) orthogonal to each finger's axis
        return x - jnp.sum(x * a, axis=-1, keepdims=True) * a

    u0 = perp(kin.finger_tip0 - kin.finger_anchor)
    ug = perp(tips_palm - kin.finger_anchor)
    angle = jnp.arctan2(jnp.sum(a * jnp.cross(u0, ug), axis=-1), jnp.sum(u0 * ug, axis=-1))
    closed = angle >= 0.5 * kin.finger_closed
    return jnp.where(tips_valid, jnp.where(closed, kin.finger_closed, kin.finger_open), ctrl_fingers)


def is_closed(kin: HandKinematics, fingers):
    """() bool the grip (3,) finger targets is closed: their mean past half of the closed angles' mean."""
    return jnp.mean(fingers) >= 0.5 * jnp.mean(kin.finger_closed)


def weld_relpose(data, hand_body: int, object_body: int):
    """The object's pose in the hand body's frame now: (pos (3,), quat (4,)) from `data.xpos / xquat`."""
    r1 = data.xmat[hand_body].reshape(3, 3)
    pos = r1.T @ (data.xpos[object_body] - data.xpos[hand_body])
    quat = se3.quat_mul(se3.quat_conj(data.xquat[hand_body]), data.xquat[object_body])
    return pos, se3.quat_normalize(quat)


def weld_update(grasp: GraspSpec, world, palm_site: int, release, close, kin_data=None):
    """The world with its grasp weld released (`release` () bool) or, where `close` () bool and the palm frame
    is within `grasp.radius_m` of the grip site, activated at the relative pose reached (eq_data row of the
    weld: anchor 0, relpos, relquat; per world). `kin_data`: the world's data with kinematics of its current
    qpos (`mjx.kinematics`; after `mjx.step` the data's poses are those before the step's integration);
    None = world.data. Returns (world, () bool weld active)."""
    d, eq = world.data, grasp.eq
    k = d if kin_data is None else kin_data
    grip = k.xpos[grasp.object_body] if grasp.grip_site < 0 else k.site_xpos[grasp.grip_site]
    near = jnp.linalg.norm(k.site_xpos[palm_site] - grip) <= grasp.radius_m
    grab = close & near
    pos, quat = weld_relpose(k, grasp.hand_body, grasp.object_body)
    row = world.eq_data[eq]
    new_row = row.at[0:3].set(0.0).at[3:6].set(pos).at[6:10].set(quat)
    eq_data = world.eq_data.at[eq].set(jnp.where(grab, new_row, row))
    active = jnp.where(grab, True, jnp.where(release, False, d.eq_active[eq]))
    return world.replace(data=d.replace(eq_active=d.eq_active.at[eq].set(active)), eq_data=eq_data), active


__all__ = ["GraspSpec", "HandKinematics", "ROT_EPS_RAD", "arm_plan", "finger_targets", "grasp_spec",
           "hand_kinematics", "is_closed", "rigid_motion", "weld_relpose", "weld_update"]
