"""Batches of MJX worlds built from one model and per-world perturbations (ICRA'17 ratchet paper §IV-D).

A perturbation P = (r_xy, r_θ, b_xy): r_xy is the ratchet's offset in the palm's xy plane, r_θ its rotation
about the palm's z axis (through the grip point), b_xy the bolt platform's offset in the table plane (world
x, y). The grasp is modelled by the weld equality `grasp` (palm -> ratchet) at the perturbed relative pose:
its relpose lives in `Model.eq_data`, so a batch carries its own `eq_data` next to the batched `mjx.Data` and
`atgjax.sim.rollout` swaps it into the model per world. The bolt platform is a mocap body, so its offset is
`data.mocap_pos`.

Optional parts (None = not applied, the worlds as without them):
  * hand_q: the hands' start pose, offsets of their slide / hinge joints from home (qpos and actuator targets
    alike, so the hands start at rest there); a welded tool is placed at its in-hand pose after it.
  * obj_xy, obj_theta: the scene's loose object moved in the table plane and turned about world z, rigidly,
    about a pivot: the tool holder (mocap) with the objects resting in it (ratchet_task: holder + ratchet), or
    the free object itself (drill). "Loose" = a free joint not held by a weld that is active at the start.
"""

from __future__ import annotations

import copy
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry import se3
from atgjax.sim.scenes import ARM_JOINTS, DIMENSIONS, hand_joint_names, name_id


@struct.dataclass
class Perturbation:
    """Per-world perturbations (batch B).

    Attributes:
      r_xy: (B, 2) ratchet offset in the palm's xy plane, metres.
      r_theta: (B,) ratchet rotation about the palm's z axis, radians.
      b_xy: (B, 2) bolt-platform offset in the world xy (table) plane, metres.
      hand_q: (B, 2, 6) or None: start offsets of the (right, left) hands' x, y, z slides (metres) and rx, ry,
        rz hinges (radians) from home, applied to qpos and the actuator targets.
      obj_xy: (B, 2) or None: the loose object's offset in the world xy plane, metres (see the module docstring).
      obj_theta: (B,) or None: its rotation about world z through the pivot, radians.
      b_theta: (B,) or None: the bolt platform's yaw about world z through its origin, radians (after b_xy).
    """

    r_xy: jnp.ndarray
    r_theta: jnp.ndarray
    b_xy: jnp.ndarray
    hand_q: jnp.ndarray | None = None
    obj_xy: jnp.ndarray | None = None
    obj_theta: jnp.ndarray | None = None
    b_theta: jnp.ndarray | None = None

    @classmethod
    def zeros(cls, n_worlds: int) -> "Perturbation":
        return cls(jnp.zeros((n_worlds, 2)), jnp.zeros((n_worlds,)), jnp.zeros((n_worlds, 2)))

    @classmethod
    def create(cls, r_xy, r_theta, b_xy, hand_q=None, obj_xy=None, obj_theta=None, b_theta=None) -> "Perturbation":
        """Checked constructor (host boundary): r_xy (B, 2), r_theta (B,), b_xy (B, 2), metres / radians; optional
        hand_q (B, 2, 6), obj_xy (B, 2), obj_theta (B,) (one of the obj pair given = the other zero), b_theta (B,)."""
        r_xy = np.asarray(r_xy, np.float32)
        r_theta = np.asarray(r_theta, np.float32)
        b_xy = np.asarray(b_xy, np.float32)
        if r_xy.ndim != 2 or r_xy.shape[1] != 2:
            raise ValueError(f"r_xy: expected shape (B, 2), got {r_xy.shape}")
        n = r_xy.shape[0]
        if r_theta.shape != (n,):
            raise ValueError(f"r_theta: expected shape ({n},), got {r_theta.shape}")
        if b_xy.shape != (n, 2):
            raise ValueError(f"b_xy: expected shape ({n}, 2), got {b_xy.shape}")
        if hand_q is not None:
            hand_q = np.asarray(hand_q, np.float32)
            if hand_q.shape != (n, 2, 6):
                raise ValueError(f"hand_q: expected shape ({n}, 2, 6), got {hand_q.shape}")
            hand_q = jnp.asarray(hand_q)
        if obj_xy is not None or obj_theta is not None:
            obj_xy = np.zeros((n, 2), np.float32) if obj_xy is None else np.asarray(obj_xy, np.float32)
            obj_theta = np.zeros((n,), np.float32) if obj_theta is None else np.asarray(obj_theta, np.float32)
            if obj_xy.shape != (n, 2):
                raise ValueError(f"obj_xy: expected shape ({n}, 2), got {obj_xy.shape}")
            if obj_theta.shape != (n,):
                raise ValueError(f"obj_theta: expected shape ({n},), got {obj_theta.shape}")
            obj_xy, obj_theta = jnp.asarray(obj_xy), jnp.asarray(obj_theta)
        if b_theta is not None:
            b_theta = np.asarray(b_theta, np.float32)
            if b_theta.shape != (n,):
                raise ValueError(f"b_theta: expected shape ({n},), got {b_theta.shape}")
            b_theta = jnp.asarray(b_theta)
        return cls(jnp.asarray(r_xy), jnp.asarray(r_theta), jnp.asarray(b_xy), hand_q, obj_xy, obj_theta, b_theta)

    @property
    def n_worlds(self) -> int:
        return int(self.r_theta.shape[0])


@struct.dataclass
class Worlds:
    """A batch of B worlds of one model.

    Attributes:
      data: `mjx.Data` with a leading batch axis B on every array.
      eq_data: (B, neq, mjNEQDATA) per-world equality data (the grasp weld's relpose), replaces Model.eq_data.
    """

    data: object
    eq_data: jnp.ndarray

    @property
    def n_worlds(self) -> int:
        return int(self.eq_data.shape[0])

    def world(self, i: int) -> "Worlds":
        """World i as a batch of one."""
        return jax.tree_util.tree_map(lambda x: x[i : i + 1], self)


def weld_relpose(r_xy, r_theta):
    """Relative pose (pos (3,), quat (4,)) of the ratchet in the palm frame for one perturbation."""
    nominal = jnp.asarray(DIMENSIONS["grasp_nominal_pos_in_palm"], jnp.float32)
    pos = nominal + jnp.concatenate([r_xy, jnp.zeros((1,), r_xy.dtype)])
    quat = se3.axis_angle_to_quat(jnp.array([0.0, 0.0, 1.0]), r_theta)
    return pos, quat


def _has(model, kind, name) -> bool:
    try:
        name_id(model, kind, name)
        return True
    except ValueError:
        return False


def _welded_at_start(model) -> set:
    """Bodies held by a weld equality that is active at the start (body ids)."""
    import mujoco

    weld = (model.eq_type == mujoco.mjtEq.mjEQ_WELD) & model.eq_active0.astype(bool)
    return set(model.eq_obj1id[weld].tolist()) | set(model.eq_obj2id[weld].tolist())


def loose_objects(model):
    """What `Perturbation.obj_xy / obj_theta` move in `model`: (free-joint qpos addresses (tuple), mocap ids
    (tuple), pivot (3,) world metres); ((), (), None) when the model has no loose object.

    The tool holder (mocap body `tool_holder`) if present, with the pivot at its origin; and every free joint
    whose body is not held by a weld active at the start (ratchet_task: the ratchet in the holder; drill: the
    drill, the pivot then at its start position).
    """
    import mujoco

    held = _welded_at_start(model)
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
            and int(model.jnt_bodyid[j]) not in held]
    adr = tuple(int(model.jnt_qposadr[j]) for j in free)
    mocap, pivot = (), None
    if _has(model, "body", "tool_holder") and int(model.body_mocapid[name_id(model, "body", "tool_holder")]) >= 0:
        holder = name_id(model, "body", "tool_holder")
        mocap, pivot = (int(model.body_mocapid[holder]),), np.array(model.body_pos[holder], np.float32)
    elif adr:
        pivot = np.array(model.qpos0[adr[0] : adr[0] + 3], np.float32)
    return adr, mocap, pivot


def make_worlds(model, perturbations: Perturbation | None = None, n_worlds: int | None = None, mjx_model=None):
    """Build a batch of worlds of `model` with per-world perturbations, forward-evaluated (ready to render).

    Args:
      model: `mujoco.MjModel` (e.g. `atgjax.sim.build_model("socket_placement")`).
      perturbations: per-world `Perturbation` (B worlds); None = `n_worlds` unperturbed worlds. The in-hand
        part applies where the model has the `grasp` weld, active at the start, and the `ratchet` body (so not
        in ratchet_task, whose ratchet rests in the holder until a demonstrator grasps it); the bolt part where
        it has the mocap body `bolt_platform`; hand_q to both hands; obj_xy / obj_theta to `loose_objects`.
      n_worlds: B when `perturbations` is None.
      mjx_model: the `mjx.put_model(model)` to use (built if None).

    Returns:
      `Worlds` (batched mjx.Data + per-world eq_data). The ratchet starts exactly at the welded pose.

    Raises:
      ValueError/TypeError: bad arguments (ValueError also for obj_xy / obj_theta on a model without a loose
        object).
    """
    import mujoco
    from mujoco import mjx

    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"model: expected a mujoco.MjModel, got {type(model).__name__}")
    if perturbations is None:
        if n_worlds is None or int(n_worlds) <= 0:
            raise ValueError(f"n_worlds: expected a positive count when perturbations is None, got {n_worlds!r}")
        perturbations = Perturbation.zeros(int(n_worlds))
    if not isinstance(perturbations, Perturbation):
        raise TypeError(f"perturbations: expected a Perturbation, got {type(perturbations).__name__}")
    mjx_model = mjx.put_model(model) if mjx_model is None else mjx_model

    grasp = _has(model, "equality", "grasp") and _has(model, "body", "ratchet")
    grasp = grasp and bool(model.eq_active0[name_id(model, "equality", "grasp")])
    bolt = _has(model, "body", "bolt_platform")
    # -1 / () = that part of the perturbation does not apply to this model (static: one program per model layout)
    eq_id = name_id(model, "equality", "grasp") if grasp else -1
    palm_id = name_id(model, "body", "right_palm") if grasp else -1
    ratchet_adr = int(model.jnt_qposadr[name_id(model, "joint", "ratchet_free")]) if grasp else -1
    mocap_id = int(model.body_mocapid[name_id(model, "body", "bolt_platform")]) if bolt else -1
    hand_qadr = hand_act = ()
    if perturbations.hand_q is not None:
        names = [hand_joint_names(side)[ARM_JOINTS] for side in ("right", "left")]
        hand_qadr = tuple(tuple(int(model.jnt_qposadr[name_id(model, "joint", j)]) for j in js) for js in names)
        hand_act = tuple(tuple(name_id(model, "actuator", j) for j in js) for js in names)
    obj_adr, obj_mocap, pivot = (), (), None
    if perturbations.obj_xy is not None:
        obj_adr, obj_mocap, pivot = loose_objects(model)
        if pivot is None:
            raise ValueError("perturbations: obj_xy / obj_theta given, but the model has no loose object "
                             "(a free joint not held by an active weld, or the mocap tool_holder)")
    base = mjx.make_data(model)
    base_eq = jnp.asarray(model.eq_data, jnp.float32)
    if perturbations.b_theta is not None and not bolt:
        raise ValueError("perturbations: b_theta given, but the model has no mocap body bolt_platform")
    optional = (perturbations.hand_q, perturbations.obj_xy, perturbations.obj_theta,
                None if pivot is None else jnp.asarray(pivot), perturbations.b_theta)
    return _make_worlds_jit(mjx_model, base, base_eq, perturbations.r_xy, perturbations.r_theta, perturbations.b_xy,
                            *optional, eq_id=eq_id, palm_id=palm_id, ratchet_adr=ratchet_adr, mocap_id=mocap_id,
                            hand_qadr=hand_qadr, hand_act=hand_act, obj_adr=obj_adr, obj_mocap=obj_mocap)


def _turn_about_z(pos, quat, pivot, shift_xy, theta):
    """A pose (pos (3,), quat (4,)) turned by theta about world z through pivot (3,), then shifted in xy."""
    rz = se3.rot_z(theta)
    shift = jnp.concatenate([shift_xy, jnp.zeros((1,), shift_xy.dtype)])
    turned = pivot + rz @ (pos - pivot) + shift
    return turned, se3.quat_mul(se3.axis_angle_to_quat(jnp.array([0.0, 0.0, 1.0]), theta), quat)


@partial(jax.jit, static_argnames=("eq_id", "palm_id", "ratchet_adr", "mocap_id", "hand_qadr", "hand_act", "obj_adr",
                                   "obj_mocap"))
def _make_worlds_jit(mjx_model, base, base_eq, r_xy, r_theta, b_xy, hand_q, obj_xy, obj_theta, pivot, b_theta, eq_id,
                     palm_id, ratchet_adr, mocap_id, hand_qadr, hand_act, obj_adr, obj_mocap):
    """The vmapped world construction of `make_worlds`, jitted at module level with the model as an argument, so
    calls with models of the same layout (e.g. the same scene built twice) reuse one compiled program. The
    optional parts (hand_q, obj_xy / obj_theta, b_theta) are None when not given: their code is then not traced."""
    from mujoco import mjx

    def one(r_xy, r_theta, b_xy, hand_q, obj_xy, obj_theta, b_theta):
        with jax.numpy_rank_promotion("allow"):  # MJX internals broadcast implicitly
            return one_impl(r_xy, r_theta, b_xy, hand_q, obj_xy, obj_theta, b_theta)

    def one_impl(r_xy, r_theta, b_xy, hand_q, obj_xy, obj_theta, b_theta):
        d, eq = base, base_eq
        if hand_q is not None:
            adr, act = jnp.array(hand_qadr), jnp.array(hand_act)  # (2, 6) each
            d = d.replace(qpos=d.qpos.at[adr].add(hand_q), ctrl=d.ctrl.at[act].add(hand_q))
        if obj_xy is not None:
            qpos = d.qpos
            for a in obj_adr:
                p, q = _turn_about_z(qpos[a : a + 3], qpos[a + 3 : a + 7], pivot, obj_xy, obj_theta)
                qpos = qpos.at[a : a + 3].set(p).at[a + 3 : a + 7].set(q)
            mpos, mquat = d.mocap_pos, d.mocap_quat
            for k in obj_mocap:
                p, q = _turn_about_z(mpos[k], mquat[k], pivot, obj_xy, obj_theta)
                mpos, mquat = mpos.at[k].set(p), mquat.at[k].set(q)
            d = d.replace(qpos=qpos, mocap_pos=mpos, mocap_quat=mquat)
        if eq_id >= 0:
            rel_pos, rel_quat = weld_relpose(r_xy, r_theta)
            eq = eq.at[eq_id, 3:6].set(rel_pos).at[eq_id, 6:10].set(rel_quat)
            kin = mjx.kinematics(mjx_model, d)
            palm_pos, palm_rot = kin.xpos[palm_id], kin.xmat[palm_id]
            world_pos = palm_pos + palm_rot @ rel_pos
            world_quat = se3.quat_mul(se3.mat_to_quat(palm_rot), rel_quat)
            qpos = d.qpos.at[ratchet_adr : ratchet_adr + 3].set(world_pos)
            d = d.replace(qpos=qpos.at[ratchet_adr + 3 : ratchet_adr + 7].set(world_quat))
        if mocap_id >= 0:
            shift = jnp.concatenate([b_xy, jnp.zeros((1,), b_xy.dtype)])
            d = d.replace(mocap_pos=d.mocap_pos.at[mocap_id].add(shift))
            if b_theta is not None:
                turn = se3.axis_angle_to_quat(jnp.array([0.0, 0.0, 1.0]), b_theta)
                d = d.replace(mocap_quat=d.mocap_quat.at[mocap_id].set(se3.quat_mul(turn, d.mocap_quat[mocap_id])))
        # Kinematics + cameras only (cheap to compile); the first physics step computes everything else.
        d = mjx.camlight(mjx_model, mjx.kinematics(mjx_model, d))
        return Worlds(data=d, eq_data=eq)

    return jax.vmap(one)(r_xy, r_theta, b_xy, hand_q, obj_xy, obj_theta, b_theta)


# The ratchet paper's test grid (000 §IV-D, Fig. 11), metres / radians: r_xy the ratchet's in-hand offset,
# r_theta its in-hand angle, b_xy the bolt platform's offset on the table.
PAPER_R_XY_M = ((0.0, 0.0), (0.02, 0.0), (0.0, 0.02), (-0.02, 0.0), (0.0, -0.02))
PAPER_R_THETA_RAD = (-0.2, -0.1, 0.0, 0.1, 0.2)
PAPER_B_XY_M = ((0.0, 0.0), (0.03, 0.0), (0.0, 0.03), (-0.03, 0.0), (0.0, -0.03))


def grid_rows(r_xy_m=PAPER_R_XY_M, r_theta_rad=PAPER_R_THETA_RAD, b_xy_m=PAPER_B_XY_M) -> np.ndarray:
    """Every combination as (N, 5) float64 rows (r_x, r_y, r_theta, b_x, b_y), r_xy slowest, b_xy fastest (the
    paper's trial order: index = 25 i_rxy + 5 i_rtheta + i_bxy with the defaults)."""
    import itertools

    rows = [(rxy[0], rxy[1], rth, bxy[0], bxy[1]) for rxy, rth, bxy in
            itertools.product(np.asarray(r_xy_m, np.float64), np.asarray(r_theta_rad, np.float64).reshape(-1),
                              np.asarray(b_xy_m, np.float64))]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5)


def paper_grid() -> Perturbation:
    """The 125 perturbations of the ratchet paper's Fig. 11 (000 §IV-D), r_xy-major order:
    r_xy ∈ {(0,0),(2,0),(0,2),(−2,0),(0,−2)} cm × r_θ ∈ {−0.2,−0.1,0,0.1,0.2} rad × b_xy ∈ {(0,0),(3,0),(0,3),
    (−3,0),(0,−3)} cm."""
    rows = grid_rows().astype(np.float32)
    return Perturbation.create(rows[:, 0:2], rows[:, 2], rows[:, 3:5])


def to_mujoco_data(model, worlds: Worlds, i: int):
    """World i as a C `mujoco.MjData` (state only: qpos, qvel, act, ctrl, mocap), plus an `MjModel` copy with
    that world's eq_data. For references and pictures with `mujoco.Renderer`."""
    import mujoco

    m = copy.copy(model)
    m.eq_data[:] = np.asarray(worlds.eq_data[i])
    d = mujoco.MjData(m)
    dd = worlds.data
    d.qpos[:] = np.asarray(dd.qpos[i])
    d.qvel[:] = np.asarray(dd.qvel[i])
    d.ctrl[:] = np.asarray(dd.ctrl[i])
    if m.nmocap:
        d.mocap_pos[:] = np.asarray(dd.mocap_pos[i])
        d.mocap_quat[:] = np.asarray(dd.mocap_quat[i])
    d.eq_active[:] = np.asarray(dd.eq_active[i])
    d.time = float(dd.time[i])
    mujoco.mj_forward(m, d)
    return m, d


__all__ = ["Perturbation", "Worlds", "loose_objects", "make_worlds", "paper_grid", "to_mujoco_data", "weld_relpose"]
