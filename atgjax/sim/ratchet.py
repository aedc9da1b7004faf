"""Ground truth of the ratchet task (000 §IV-A/B, Table I): the bolt's angle and one predicate per subtask.

Scene `ratchet_task` (`atgjax/sim/assets/ratchet_task.xml`, dimensions in `atgjax.sim.scenes.DIMENSIONS`): the nut
`bolt_nut` sits on the bolt platform at the plate top and turns on the hinge `bolt_turn` about the bolt axis; its
angle (+ = clockwise seen from above = tightening) is the tightening result. It resists with a breakaway torque
(frictionloss `NUT_BREAKAWAY_TORQUE_NM`) and damping, and nothing touches it but six spring-loaded lugs (collision
capsules) standing on the socket ring's circle. Engagement is by contact, not by an equality: a socket that seats at
any angle presses the lugs under its ring capsules down; turned clockwise, the lugs pop up into the next gaps of the
ring (their phases modulo the ring's 60° period are 10° apart, so one catches within about 10°) and the ring capsules
push them tangentially: the nut turns with the socket. Each lug slides along an axis tilted 15° from vertical, its top
leaning clockwise, held at its upper limit by a preloaded spring: a clockwise push drives it into the limit (the
nut follows), a counter-clockwise push runs it down its tilted axis (it retracts under the ring, the nut stays).
So the scene is a ratchet: a counter-clockwise return stroke of the seated socket leaves the bolt where it is. A
socket held above the bolt, beside it, or turned anticlockwise does not turn it; a socket pulled off sideways stops
turning it: the compliant grasp lets the ratchet tip up and walk off the bolt when the hand pulls back along the
handle (the paper's one tightening failure; measured: off after ~15 mm of hand travel, at 70-87 N along the handle).

Why contacts and not a weld between socket and nut: the engagement then needs no per-step switching logic in the
rollout or the demonstrators (any `mj_step` / `mjx.step` tightens), and slipping off is the physics' own outcome.
Why sprung lugs and not a rigid hex: the socket's ring (6 capsules, 60° apart) would seat on a rigid key only at
6 angles; sprung lugs let it seat at any angle (in-hand yaw, platform orientation) and catch within ~10°.

Commanding a turn (what `tests/test_sim_ratchet.py` measures): seat the socket (tip on the bolt axis at the plate
top, the palm target 0-15 mm lower to press), then move the palm on a circle about the bolt axis while its yaw
changes by the same angle (`turn_waypoints`), clockwise = yaw decreasing. The nut turns by the commanded angle less
the catch angle (0-10°) and the grasp's compliance: a 45° turn in 1.5 s gave 31-49° (mean 41°), 60° gave 49-64°,
30° gave 17-33° (C MuJoCo 4.0.1, 2026-12-18, random seated yaw, press and offset); the same counter-clockwise
return loses < 0.5°; MJX follows C MuJoCo within 0.1° over a turn. Keep the handle clear of the tool holder's posts
while turning (it collides with them), and the palm within reach.

Predicates are pure functions of one world's state: `model` is a `mujoco.MjModel` or `mjx.Model` (only names and
static sizes are read, so they trace under `jax.jit` with the model closed over or passed as an `mjx.Model`);
`data` is an `mjx.Data` or a `mujoco.MjData` after `mj_forward` / `mj_step` (read with `jnp`, so the results are
jax arrays) and may carry leading batch axes (results then have them) or be vmapped over.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from atgjax.sim.scenes import DIMENSIONS, name_id

# --- the nut's physics (documented here, checked against the compiled model by tests/test_sim_ratchet.py) ---
NUT_JOINT = "bolt_turn"
NUT_BREAKAWAY_TORQUE_NM = 0.06  # frictionloss of bolt_turn, N·m
NUT_DAMPING_NMS = 0.01  # N·m·s/rad
NUT_LUG_COUNT = 6
NUT_LUG_AZIMUTH0_RAD = math.radians(30.0)  # lug k at azimuth 30° + 70°·k in the nut frame
NUT_LUG_AZIMUTH_STEP_RAD = math.radians(70.0)  # = 60° (the ring's period) + 10°: phases 10° apart
NUT_LUG_TILT_RAD = math.radians(15.0)  # slide axis from vertical, its top leaning clockwise (tightening)
NUT_LUG_SPRING_N_M = 20.0  # lug spring stiffness, N/m
NUT_LUG_PRELOAD_N = 0.1  # spring force at the upper limit, N (5 mm preload)

# --- subtask success (000 §IV-B, Table I), simulator truth ---
TIGHTENED_RAD = math.radians(30.0)  # tightened: the nut turned at least this far (clockwise) from its start at 0
# mated: socket tip (bottom centre of the socket) on the bolt axis within the 1.0 mm radial clearance + 1.0 mm
# compliance, and at the plate top within -2 / +3 mm: up to ~3 mm above the plate a 45° turn still drives the nut
# (measured 33-36°), from ~5 mm up the ring no longer reaches the lugs (0°); a pressing hand moves the tip by ~1 mm,
# and a socket resting on the bolt's top instead sits >= 14 mm up
MATED_RADIAL_TOL_M = 0.002
MATED_ABOVE_TOL_M = 0.003
MATED_BELOW_TOL_M = 0.002
# removed: the socket's ring clear of the bolt: its tip above the bolt top by this much, or its axis further from the
# bolt axis than the ring's outer radius (16 mm) + the bolt radius (6 mm) + 3 mm
REMOVED_ABOVE_BOLT_M = 0.005
REMOVED_RADIAL_M = 0.025
# grasped: welded in the hand and clear of the holder: the handle's lowest point this far above the posts' top, or
# the handle's footprint this far outside the holder's
GRASP_CLEAR_M = 0.005
# replaced: resting in the slot with the hand released: the grip point within this of its resting height, the
# handle's yaw within this of the holder's, the handle's centre line between the posts, and slower than this
REPLACED_HEIGHT_TOL_M = 0.006
REPLACED_YAW_TOL_RAD = 0.3
RESTING_SPEED_M_S = 0.02

GRASP_WELD = "grasp"
_FOOTPRINT_SAMPLES = 16  # points along the handle's axis for its distance to the holder's footprint


def _rows(arr, idx):
    return jnp.asarray(arr)[..., idx, :]


def _mat(arr, idx):
    """Rotation (..., 3, 3) of object idx from an xmat array: mjx (..., n, 3, 3) or MjData (..., n, 9)."""
    a = jnp.asarray(arr)
    if a.shape[-1] == 9:
        return a[..., idx, :].reshape(a.shape[:-2] + (3, 3))
    return a[..., idx, :, :]


def _const(values, like):
    """Constant vector (n,) shaped (1, ..., 1, n) to the rank of `like` (..., n) (rank promotion is an error here)."""
    v = jnp.asarray(values, like.dtype)
    return v.reshape((1,) * (like.ndim - 1) + v.shape)


def _site(model, data, name):
    return _rows(data.site_xpos, name_id(model, "site", name))


def bolt_angle(model, data) -> jnp.ndarray:
    """(...,) the nut's angle about the bolt axis, radians (+ = clockwise seen from above = tightened; 0 at start)."""
    adr = int(np.asarray(model.jnt_qposadr)[name_id(model, "joint", NUT_JOINT)])
    return jnp.asarray(data.qpos)[..., adr]


def socket_offset(model, data) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Socket tip relative to the bolt: (radial distance from the bolt axis (...,), height above the plate top along
    the bolt axis (...,)), metres. The bolt axis runs from site `bolt_base` (plate top) to `bolt_top`."""
    base, top = _site(model, data, "bolt_base"), _site(model, data, "bolt_top")
    axis = (top - base) / jnp.linalg.norm(top - base, axis=-1, keepdims=True)
    rel = _site(model, data, "socket_tip") - base
    height = jnp.sum(rel * axis, axis=-1)
    radial = jnp.linalg.norm(rel - height[..., None] * axis, axis=-1)
    return radial, height


def mated(model, data) -> jnp.ndarray:
    """(...,) bool: the socket is seated on the bolt (tip within `MATED_RADIAL_TOL_M` of the bolt axis and between
    `MATED_BELOW_TOL_M` below and `MATED_ABOVE_TOL_M` above the plate top)."""
    radial, height = socket_offset(model, data)
    return (radial <= MATED_RADIAL_TOL_M) & (height >= -MATED_BELOW_TOL_M) & (height <= MATED_ABOVE_TOL_M)


def tightened(model, data, min_angle_rad: float = TIGHTENED_RAD) -> jnp.ndarray:
    """(...,) bool: the bolt was turned clockwise by at least `min_angle_rad` (radians) from its start."""
    return bolt_angle(model, data) >= min_angle_rad


def removed(model, data) -> jnp.ndarray:
    """(...,) bool: the socket is clear of the bolt (tip `REMOVED_ABOVE_BOLT_M` above the bolt top, or its axis
    `REMOVED_RADIAL_M` from the bolt axis)."""
    radial, height = socket_offset(model, data)
    return (height >= DIMENSIONS["bolt_height_above_plate"] + REMOVED_ABOVE_BOLT_M) | (radial >= REMOVED_RADIAL_M)


def in_hand(model, data) -> jnp.ndarray:
    """(...,) bool: the grasp weld (palm -> ratchet) is active."""
    return jnp.asarray(data.eq_active)[..., name_id(model, "equality", GRASP_WELD)] != 0


def _holder_frame(model, data):
    holder = name_id(model, "body", "tool_holder")
    return _rows(data.xpos, holder), _mat(data.xmat, holder)


def _in_frame(points, pos, rot):
    """points (..., [K,] 3) world -> the frame (pos (..., 3), rot (..., 3, 3)): rotᵀ (p − pos)."""
    if points.ndim == pos.ndim + 1:
        return jnp.einsum("...ji,...kj->...ki", rot, points - pos[..., None, :])
    return jnp.einsum("...ji,...j->...i", rot, points - pos)


def clear_of_holder(model, data) -> jnp.ndarray:
    """(...,) bool: the ratchet's handle is clear of the tool holder: its lowest point at least `GRASP_CLEAR_M` above
    the posts' top, or its footprint (the handle's axis, widened by its half-width) at least `GRASP_CLEAR_M` outside
    the holder's footprint in the holder's plane."""
    hx, hy, hz = DIMENSIONS["ratchet_handle_half_size"]
    handle = name_id(model, "geom", "ratchet_handle")
    centre, rot = _rows(data.geom_xpos, handle), _mat(data.geom_xmat, handle)
    h_pos, h_rot = _holder_frame(model, data)
    # lowest corner of the handle box along the holder's up axis
    up = h_rot[..., :, 2]
    spread = jnp.sum(jnp.abs(jnp.einsum("...i,...ij->...j", up, rot)) * _const([hx, hy, hz], centre), axis=-1)
    lowest = jnp.sum((centre - h_pos) * up, axis=-1) - spread
    above = lowest - DIMENSIONS["holder_post_top_z"] >= GRASP_CLEAR_M
    s = jnp.linspace(-hx, hx, _FOOTPRINT_SAMPLES, dtype=centre.dtype)
    s = s.reshape((1,) * (centre.ndim - 1) + (_FOOTPRINT_SAMPLES, 1))
    pts = centre[..., None, :] + s * rot[..., None, :, 0]  # (..., S, 3) along the handle's x axis
    local = _in_frame(pts, h_pos, h_rot)[..., :2]
    half = _const(DIMENSIONS["holder_base_half_size"][:2], local)
    outside = jnp.linalg.norm(jnp.maximum(jnp.abs(local) - half, 0.0), axis=-1).min(axis=-1)
    beside = outside - hy >= GRASP_CLEAR_M
    return above | beside


def grasped(model, data) -> jnp.ndarray:
    """(...,) bool: subtask (a) done: the ratchet is in the hand (grasp weld active) and clear of the holder."""
    return in_hand(model, data) & clear_of_holder(model, data)


def in_holder_slot(model, data) -> jnp.ndarray:
    """(...,) bool: the ratchet lies in the holder's slot: its grip point within `REPLACED_HEIGHT_TOL_M` of the resting
    height, its yaw within `REPLACED_YAW_TOL_RAD` of the holder's, the handle's centre line between the posts, and
    the handle spanning them (holder frame)."""
    ratchet = name_id(model, "body", "ratchet")
    h_pos, h_rot = _holder_frame(model, data)
    grip = _in_frame(_rows(data.xpos, ratchet), h_pos, h_rot)
    axis = jnp.einsum("...ji,...j->...i", h_rot, _mat(data.xmat, ratchet)[..., :, 0])  # handle direction, holder frame
    yaw = jnp.arctan2(axis[..., 1], axis[..., 0])
    dx = jnp.where(jnp.abs(axis[..., 0]) > 1e-6, axis[..., 0], 1e-6)
    centre_y = grip[..., 1] - grip[..., 0] / dx * axis[..., 1]  # handle's centre line at the posts (holder x = 0)
    hx = DIMENSIONS["ratchet_handle_half_size"][0]
    cx = DIMENSIONS["ratchet_handle_center_in_ratchet"][0]
    post_x = DIMENSIONS["holder_post_half_size"][0]
    reach_back = (-post_x - grip[..., 0]) / dx  # handle parameter (along its axis from the grip) at the posts' ends
    reach_front = (post_x - grip[..., 0]) / dx
    spans = (reach_back >= cx - hx) & (reach_front <= cx + hx)
    height_ok = jnp.abs(grip[..., 2] - DIMENSIONS["ratchet_rest_z_in_holder"]) <= REPLACED_HEIGHT_TOL_M
    between = jnp.abs(centre_y) <= DIMENSIONS["holder_slot_half_width"]
    return height_ok & (jnp.abs(yaw) <= REPLACED_YAW_TOL_RAD) & between & spans


def resting(model, data) -> jnp.ndarray:
    """(...,) bool: the ratchet's linear speed is below `RESTING_SPEED_M_S`."""
    adr = int(np.asarray(model.jnt_dofadr)[name_id(model, "joint", "ratchet_free")])
    return jnp.linalg.norm(jnp.asarray(data.qvel)[..., adr : adr + 3], axis=-1) <= RESTING_SPEED_M_S


def replaced(model, data) -> jnp.ndarray:
    """(...,) bool: subtask (e) done: the ratchet rests in the holder's slot and the hand has released it."""
    return in_holder_slot(model, data) & resting(model, data) & ~in_hand(model, data)


SUBTASKS = ("grasped", "mated", "tightened", "removed", "replaced")  # 000 §IV-A's subtasks (a)-(e), in order


def subtask_status(model, data) -> dict[str, jnp.ndarray]:
    """Every subtask's predicate at once: {name in `SUBTASKS`: (...,) bool}, plus "bolt_angle_rad" (...,)."""
    return {"grasped": grasped(model, data), "mated": mated(model, data), "tightened": tightened(model, data),
            "removed": removed(model, data), "replaced": replaced(model, data),
            "bolt_angle_rad": bolt_angle(model, data)}


def turn_waypoints(palm_pos, palm_yaw, axis_xy, angle_rad: float, n_steps: int):
    """Palm targets that turn a held tool about a vertical axis: the palm on a circle about `axis_xy` while its yaw
    (the rz hinge; R = Rx·Ry·Rz with rx = ry = 0) changes by the same angle, in `n_steps` equal steps.

    Args:
      palm_pos: (3,) the palm's start target, world metres. palm_yaw: its rz target, radians.
      axis_xy: (2,) the turning axis (the bolt axis) in the world xy plane, metres.
      angle_rad: the turn, radians (negative = clockwise seen from above = tightening).
      n_steps: number of waypoints (the last one completes the turn).

    Returns:
      (positions (n_steps, 3) world metres, yaws (n_steps,) radians).

    Raises:
      ValueError: n_steps < 1 or a palm_pos / axis_xy of the wrong shape.
    """
    palm_pos, axis_xy = np.asarray(palm_pos, np.float64), np.asarray(axis_xy, np.float64)
    if palm_pos.shape != (3,):
        raise ValueError(f"palm_pos: expected shape (3,), got {palm_pos.shape}")
    if axis_xy.shape != (2,):
        raise ValueError(f"axis_xy: expected shape (2,), got {axis_xy.shape}")
    if int(n_steps) < 1:
        raise ValueError(f"n_steps: expected >= 1, got {n_steps}")
    a = float(angle_rad) * np.arange(1, int(n_steps) + 1) / int(n_steps)
    r0 = palm_pos[:2] - axis_xy
    c, s = np.cos(a), np.sin(a)
    xy = axis_xy + np.stack([c * r0[0] - s * r0[1], s * r0[0] + c * r0[1]], axis=-1)
    pos = np.concatenate([xy, np.full((a.size, 1), palm_pos[2])], axis=-1)
    return pos, float(palm_yaw) + a


__all__ = [
    "GRASP_CLEAR_M",
    "MATED_ABOVE_TOL_M",
    "MATED_BELOW_TOL_M",
    "MATED_RADIAL_TOL_M",
    "NUT_BREAKAWAY_TORQUE_NM",
    "NUT_DAMPING_NMS",
    "NUT_JOINT",
    "NUT_LUG_AZIMUTH0_RAD",
    "NUT_LUG_AZIMUTH_STEP_RAD",
    "NUT_LUG_COUNT",
    "NUT_LUG_PRELOAD_N",
    "NUT_LUG_SPRING_N_M",
    "NUT_LUG_TILT_RAD",
    "REMOVED_ABOVE_BOLT_M",
    "REMOVED_RADIAL_M",
    "REPLACED_HEIGHT_TOL_M",
    "REPLACED_YAW_TOL_RAD",
    "RESTING_SPEED_M_S",
    "SUBTASKS",
    "TIGHTENED_RAD",
    "bolt_angle",
    "clear_of_holder",
    "grasped",
    "in_hand",
    "in_holder_slot",
    "mated",
    "removed",
    "replaced",
    "resting",
    "socket_offset",
    "subtask_status",
    "tightened",
    "turn_waypoints",
]
