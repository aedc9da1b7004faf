"""Batches of MJX worlds built from one model and per-world perturbations (ICRA'17 ratchet paper §IV-D).

A perturbation P = (r_xy, r_θ, b_xy): r_xy is the ratchet's offset in the palm's xy plane, r_θ its rotation
about the palm's z axis (through the grip point), b_xy the bolt platform's offset in the table plane (world
x, y). The grasp is modelled by the weld equality `grasp` (palm -> ratchet) at the perturbed relative pose:
its relpose lives in `Model.eq_data`, so a batch carries its own `eq_data` next to the batched `mjx.Data` and
`atgjax.sim.rollout` swaps it into the model per world. The bolt platform is a mocap body, so its offset is
`data.mocap_pos`.
"""

from __future__ import annotations

import copy
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry import se3
from atgjax.sim.scenes import DIMENSIONS, name_id


@struct.dataclass
class Perturbation:
    """Per-world perturbations (batch B).

    Attributes:
      r_xy: (B, 2) ratchet offset in the palm's xy plane, metres.
      r_theta: (B,) ratchet rotation about the palm's z axis, radians.
      b_xy: (B, 2) bolt-platform offset in the world xy (table) plane, metres.
    """

    r_xy: jnp.ndarray
    r_theta: jnp.ndarray
    b_xy: jnp.ndarray

    @classmethod
    def zeros(cls, n_worlds: int) -> "Perturbation":
        return cls(jnp.zeros((n_worlds, 2)), jnp.zeros((n_worlds,)), jnp.zeros((n_worlds, 2)))

    @classmethod
    def create(cls, r_xy, r_theta, b_xy) -> "Perturbation":
        """Checked constructor (host boundary): r_xy (B, 2), r_theta (B,), b_xy (B, 2), metres / radians."""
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
        return cls(jnp.asarray(r_xy), jnp.asarray(r_theta), jnp.asarray(b_xy))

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


def make_worlds(model, perturbations: Perturbation | None = None, n_worlds: int | None = None, mjx_model=None):
    """Build a batch of worlds of `model` with per-world perturbations, forward-evaluated (ready to render).

    Args:
      model: `mujoco.MjModel` (e.g. `atgjax.sim.build_model("socket_placement")`).
      perturbations: per-world `Perturbation` (B worlds); None = `n_worlds` unperturbed worlds. The in-hand
        part applies where the model has the `grasp` weld and the `ratchet` body; the bolt part where it has
        the mocap body `bolt_platform`.
      n_worlds: B when `perturbations` is None.
      mjx_model: the `mjx.put_model(model)` to use (built if None).

    Returns:
      `Worlds` (batched mjx.Data + per-world eq_data). The ratchet starts exactly at the welded pose.

    Raises:
      ValueError/TypeError: bad arguments.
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
    bolt = _has(model, "body", "bolt_platform")
    # -1 = that part of the perturbation does not apply to this model (static: one program per model layout)
    eq_id = name_id(model, "equality", "grasp") if grasp else -1
    palm_id = name_id(model, "body", "right_palm") if grasp else -1
    ratchet_adr = int(model.jnt_qposadr[name_id(model, "joint", "ratchet_free")]) if grasp else -1
    mocap_id = int(model.body_mocapid[name_id(model, "body", "bolt_platform")]) if bolt else -1
    base = mjx.make_data(model)
    base_eq = jnp.asarray(model.eq_data, jnp.float32)
    return _make_worlds_jit(mjx_model, base, base_eq, perturbations.r_xy, perturbations.r_theta, perturbations.b_xy,
                            eq_id=eq_id, palm_id=palm_id, ratchet_adr=ratchet_adr, mocap_id=mocap_id)


@partial(jax.jit, static_argnames=("eq_id", "palm_id", "ratchet_adr", "mocap_id"))
def _make_worlds_jit(mjx_model, base, base_eq, r_xy, r_theta, b_xy, eq_id, palm_id, ratchet_adr, mocap_id):
    """The vmapped world construction of `make_worlds`, jitted at module level with the model as an argument, so
    calls with models of the same layout (e.g. the same scene built twice) reuse one compiled program."""
    from mujoco import mjx

    def one(r_xy, r_theta, b_xy):
        with jax.numpy_rank_promotion("allow"):  # MJX internals broadcast implicitly
            return one_impl(r_xy, r_theta, b_xy)

    def one_impl(r_xy, r_theta, b_xy):
        d, eq = base, base_eq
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
        # Kinematics + cameras only (cheap to compile); the first physics step computes everything else.
        d = mjx.camlight(mjx_model, mjx.kinematics(mjx_model, d))
        return Worlds(data=d, eq_data=eq)

    return jax.vmap(one)(r_xy, r_theta, b_xy)


def paper_grid() -> Perturbation:
    """The 125 perturbations of the ratchet paper's Fig. 11 (ICRA'17 §IV-D), r_xy-major order:
    r_xy ∈ {(0,0),(2,0),(0,2),(−2,0),(0,−2)} cm × r_θ ∈ {−0.2,−0.1,0,0.1,0.2} rad × b_xy ∈ {(0,0),(3,0),(0,3),
    (−3,0),(0,−3)} cm."""
    r_xy = np.array([(0, 0), (2, 0), (0, 2), (-2, 0), (0, -2)], np.float32) * 0.01
    r_theta = np.array([-0.2, -0.1, 0.0, 0.1, 0.2], np.float32)
    b_xy = np.array([(0, 0), (3, 0), (0, 3), (-3, 0), (0, -3)], np.float32) * 0.01
    i, j, k = np.meshgrid(np.arange(5), np.arange(5), np.arange(5), indexing="ij")
    return Perturbation.create(r_xy[i.ravel()], r_theta[j.ravel()], b_xy[k.ravel()])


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


__all__ = ["Perturbation", "Worlds", "make_worlds", "paper_grid", "to_mujoco_data", "weld_relpose"]
