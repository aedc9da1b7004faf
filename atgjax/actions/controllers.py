"""Control-basis controllers φ|^σ_τ that descend a potential with `jax.grad` through MJX kinematics.

A controller moves a set of *controlled points* to goals. A point is a site plus an offset in that site's
frame: a robot frame (palm / fingertip site, zero offset) for φ_R, or a tool feature that moves rigidly with
the hand (palm site + the feature's palm-frame offset, `tool_points_in_frame`) for φ_V. The potential is D's
`phi_r` / `phi_v` (Σ ‖x − g‖² over valid points, ICRA'17 §III-A5).

Each control tick (one world, inside `atgjax.sim.rollout`):
  q = data.qpos;  ∇φ = jax.grad(φ∘FK)(q);  J = ∂x/∂q (jacfwd of the same FK)
  Δq = −(JᵀJ + λI)⁻¹ ½∇φ over the joints of the current phase (a Gauss-Newton-scaled gradient step),
  clipped per joint (slides: metres, hinges: radians per tick); actuator target = q + Δq.
The arm-then-hand order of Humanoids'16 §IV-B3: phase 0 moves the arm joints (floating-hand slides and
hinges) to bring the palm points (`point_phase == 0`) to their goals; once converged, phase 1 moves the wrist
hinges and fingers for the remaining points (`point_phase == 1`, fingertips); then done (targets held).
The palm stays inside the reach sphere around its shoulder (the arm simplification of `atgjax.sim.scenes`).
Structural search (ICRA'17 §III-A5): zero-mean Gaussian noise N(0, σ²I) added to the goals each tick, seeded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.actions.potentials import phi_r, phi_v, search_noise
from atgjax.sim.scenes import ARM_JOINTS, FINGER_JOINTS, REACH_RADIUS_M, WRIST_JOINTS, hand_joint_names, name_id

PHASE_ARM, PHASE_HAND, PHASE_DONE = 0, 1, 2


@struct.dataclass
class ControllerState:
    """Per-world controller state (batch it with a leading axis for `rollout`).

    Attributes:
      goals: (K, 3) goal positions of the controlled points, world frame, metres.
      offsets: (K, 3) point offsets in their site's frame, metres.
      valid: (K,) bool, points that take part.
      phase: () int32 PHASE_ARM / PHASE_HAND / PHASE_DONE.
      phi: () float32 potential at the last tick (before its step); inf before the first tick.
      key: PRNG key of the structural search.
      tick: () int32 control ticks so far.
    """

    goals: jnp.ndarray
    offsets: jnp.ndarray
    valid: jnp.ndarray
    phase: jnp.ndarray
    phi: jnp.ndarray
    key: jnp.ndarray
    tick: jnp.ndarray

    @property
    def converged(self) -> jnp.ndarray:
        return self.phase >= PHASE_DONE


@struct.dataclass
class PotentialController:
    """Descends φ_R (robot frames) or φ_V (tool features) for one hand; see the module docstring.

    Build with `PotentialController.create(model, ...)`; call as `(ctrl, state) = c(mjx_model, data, state)`.
    """

    site_ids: tuple = struct.field(pytree_node=False)  # (K,) site of each controlled point
    point_phase: tuple = struct.field(pytree_node=False)  # (K,) 0 = arm phase, 1 = hand phase
    kind: str = struct.field(pytree_node=False)  # "r" (φ_R) or "v" (φ_V)
    arm_mask: jnp.ndarray = None  # (nq,) qpos entries moved in phase 0
    hand_mask: jnp.ndarray = None  # (nq,) qpos entries moved in phase 1
    is_slide: jnp.ndarray = None  # (nq,) bool
    act_qadr: jnp.ndarray = None  # (nu,) qpos address of each actuator's joint
    act_active: jnp.ndarray = None  # (nu,) bool: actuators of this hand
    slide_adr: jnp.ndarray = None  # (3,) qpos addresses of the hand's x, y, z slides
    home: jnp.ndarray = None  # (3,) palm-body position at zero slides, world
    shoulder: jnp.ndarray = None  # (3,) shoulder site, world
    reach_radius: jnp.ndarray = None
    max_step_slide_m: jnp.ndarray = None
    max_step_hinge_rad: jnp.ndarray = None
    tolerance_m: jnp.ndarray = None  # converged when every active point is within this distance
    damping: jnp.ndarray = None  # λ of the Gauss-Newton scaling
    search_sigma_m: jnp.ndarray = None  # structural search noise std (0 = off)

    @classmethod
    def create(cls, model, sites, point_phase=None, side: str = "right", kind: str = "r",
               max_step_slide_m: float = 0.02, max_step_hinge_rad: float = 0.1, tolerance_m: float = 0.001,
               damping: float = 1e-6, search_sigma_m: float = 0.0, reach_radius_m: float = REACH_RADIUS_M):
        """Host-side constructor.

        Args:
          model: `mujoco.MjModel` of an atgjax scene.
          sites: K site names (e.g. `("right_palm",)`, or the hand's fingertips; for φ_V repeat "right_palm" once
            per tool feature and give the offsets in `init_state`).
          point_phase: K ints, 0 = arm phase, 1 = hand phase (default: all 0).
          side: the hand that moves ("right" / "left").
          kind: "r" (φ_R) or "v" (φ_V).
        """
        if kind not in ("r", "v"):
            raise ValueError(f"kind: expected 'r' or 'v', got {kind!r}")
        site_ids = tuple(name_id(model, "site", s) for s in sites)
        point_phase = tuple(int(p) for p in (point_phase if point_phase is not None else [0] * len(site_ids)))
        if len(point_phase) != len(site_ids):
            raise ValueError(f"point_phase: expected {len(site_ids)} entries, got {len(point_phase)}")
        joints = hand_joint_names(side)
        adr = np.array([model.jnt_qposadr[name_id(model, "joint", j)] for j in joints])
        arm = np.zeros(model.nq, bool)
        arm[adr[ARM_JOINTS]] = True
        hand = np.zeros(model.nq, bool)
        hand[adr[WRIST_JOINTS]] = True
        hand[adr[FINGER_JOINTS]] = True
        slide = np.zeros(model.nq, bool)
        slide[adr[0:3]] = True
        act_qadr = model.jnt_qposadr[model.actuator_trnid[:, 0]]
        act_active = np.isin(act_qadr, adr)
        home = model.body_pos[name_id(model, "body", f"{side}_hand")]
        shoulder = model.site_pos[name_id(model, "site", f"{side}_shoulder")] + model.body_pos[
            model.site_bodyid[name_id(model, "site", f"{side}_shoulder")]]
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return cls(site_ids=site_ids, point_phase=point_phase, kind=kind, arm_mask=jnp.asarray(arm),
                   hand_mask=jnp.asarray(hand), is_slide=jnp.asarray(slide), act_qadr=jnp.asarray(act_qadr, jnp.int32),
                   act_active=jnp.asarray(act_active), slide_adr=jnp.asarray(adr[0:3], jnp.int32), home=f32(home),
                   shoulder=f32(shoulder), reach_radius=f32(reach_radius_m), max_step_slide_m=f32(max_step_slide_m),
                   max_step_hinge_rad=f32(max_step_hinge_rad), tolerance_m=f32(tolerance_m), damping=f32(damping),
                   search_sigma_m=f32(search_sigma_m))

    def init_state(self, goals, key, offsets=None, valid=None) -> ControllerState:
        """State for one world: goals (K, 3) world; offsets (K, 3) in the sites' frames (default 0); valid (K,)."""
        k = len(self.site_ids)
        goals = jnp.asarray(goals, jnp.float32)
        if goals.shape != (k, 3):
            raise ValueError(f"goals: expected shape ({k}, 3), got {goals.shape}")
        offsets = jnp.zeros((k, 3), jnp.float32) if offsets is None else jnp.asarray(offsets, jnp.float32)
        valid = jnp.ones((k,), bool) if valid is None else jnp.asarray(valid, bool)
        has_arm = jnp.any(valid & jnp.asarray(np.array(self.point_phase) == 0))
        phase = jnp.where(has_arm, PHASE_ARM, PHASE_HAND).astype(jnp.int32)
        # phi strongly typed float32 (as the value a tick returns), so a jitted tick compiles once, not twice
        phi = jnp.asarray(jnp.inf, jnp.float32)
        return ControllerState(goals=goals, offsets=offsets, valid=valid, phase=phase, phi=phi, key=key,
                               tick=jnp.asarray(0, jnp.int32))

    def points(self, mjx_model, data, qpos, offsets):
        """(K, 3) world positions of the controlled points at joint positions `qpos` (MJX forward kinematics)."""
        from mujoco import mjx

        with jax.numpy_rank_promotion("allow"):  # MJX internals broadcast implicitly
            d = mjx.kinematics(mjx_model, data.replace(qpos=qpos))
        ids = np.array(self.site_ids)
        return d.site_xpos[ids] + jnp.einsum("kij,kj->ki", d.site_xmat[ids], offsets)

    def potential(self, x, goals, mask):
        return phi_v(x, goals, mask) if self.kind == "v" else phi_r(x, goals, mask)

    def __call__(self, mjx_model, data, state: ControllerState):
        phase_of = jnp.asarray(np.array(self.point_phase))
        key, sub = jax.random.split(state.key)
        noise = search_noise(sub, jnp.eye(3) * jnp.square(self.search_sigma_m), len(self.site_ids))
        goals = state.goals + noise
        active = state.valid & (phase_of == jnp.minimum(state.phase, PHASE_HAND))
        dof = jnp.where(state.phase == PHASE_ARM, self.arm_mask, self.hand_mask) & (state.phase < PHASE_DONE)
        q = data.qpos

        def phi_of_q(qq):
            return self.potential(self.points(mjx_model, data, qq, state.offsets), goals, active)

        def residual(qq):
            x = self.points(mjx_model, data, qq, state.offsets)
            return jnp.where(active[:, None], x - goals, 0.0).reshape(-1)

        phi, grad = jax.value_and_grad(phi_of_q)(q)
        jac = jax.jacfwd(residual)(q) * dof[None, :]
        nq = q.shape[0]
        hess = jac.T @ jac + self.damping * jnp.eye(nq) + jnp.diag(jnp.where(dof, 0.0, 1.0))
        dq = -jnp.linalg.solve(hess, jnp.where(dof, 0.5 * grad, 0.0))
        lim = jnp.where(self.is_slide, self.max_step_slide_m, self.max_step_hinge_rad)
        dq = jnp.where(dof, jnp.clip(dq, -lim, lim), 0.0)
        target_q = q + dq
        # Reach limit: keep the commanded palm-body position inside the sphere around the shoulder.
        palm = self.home + target_q[self.slide_adr]
        off = palm - self.shoulder
        dist = jnp.linalg.norm(off)
        palm = jnp.where(dist > self.reach_radius, self.shoulder + off * (self.reach_radius / dist), palm)
        target_q = target_q.at[self.slide_adr].set(jnp.where(dof[self.slide_adr], palm - self.home, target_q[self.slide_adr]))
        move = self.act_active & dof[self.act_qadr]
        ctrl = jnp.where(move, target_q[self.act_qadr], data.ctrl)
        # Convergence test on the noise-free goals: every active point within tolerance.
        x = self.points(mjx_model, data, q, state.offsets)
        err = jnp.linalg.norm(x - state.goals, axis=-1)
        done = jnp.all(jnp.where(active, err <= self.tolerance_m, True))
        has_hand = jnp.any(state.valid & (phase_of == 1))
        next_phase = jnp.where(state.phase == PHASE_ARM, jnp.where(has_hand, PHASE_HAND, PHASE_DONE), PHASE_DONE)
        phase = jnp.where(done & (state.phase < PHASE_DONE), next_phase, state.phase).astype(jnp.int32)
        return ctrl, state.replace(phase=phase, phi=phi, key=key, tick=state.tick + 1)


def tool_points_in_frame(site_pos, site_rot, points_world):
    """Offsets (K, 3) in a site's frame of world points (K, 3) that move rigidly with it: Rᵀ (p − x)."""
    return (points_world - site_pos[None, :]) @ site_rot


def hand_ctrl(model, ctrl, side: str, palm_pos=None, palm_rot_xyz=None, fingers=None):
    """Actuator targets that put a hand's palm body at `palm_pos` (world, metres), its hinges at `palm_rot_xyz`
    (radians, R = Rx·Ry·Rz) and its fingers at `fingers` (3,) radians (0 open, 1.4 closed); None keeps `ctrl`.

    Args: model `mujoco.MjModel`; ctrl (nu,) or (B, nu) current targets. Returns the new targets (same shape).
    """
    joints = hand_joint_names(side)
    act = [name_id(model, "actuator", j) for j in joints]
    ctrl = jnp.asarray(ctrl, jnp.float32)
    if palm_pos is not None:
        home = jnp.asarray(model.body_pos[name_id(model, "body", f"{side}_hand")], jnp.float32)
        ctrl = ctrl.at[..., jnp.array(act[0:3])].set(jnp.asarray(palm_pos, jnp.float32) - home)
    if palm_rot_xyz is not None:
        ctrl = ctrl.at[..., jnp.array(act[3:6])].set(jnp.asarray(palm_rot_xyz, jnp.float32))
    if fingers is not None:
        ctrl = ctrl.at[..., jnp.array(act[6:9])].set(jnp.asarray(fingers, jnp.float32))
    return ctrl


__all__ = [
    "PHASE_ARM",
    "PHASE_DONE",
    "PHASE_HAND",
    "ControllerState",
    "PotentialController",
    "hand_ctrl",
    "tool_points_in_frame",
]
