"""Regions of attraction of robot-frame goals, measured by batched MJX rollouts (Robotics-TR §1).

`frame_attraction_rollout(model, goal_xyz, n_steps)` builds `rollout(offsets (B, 3)) -> final errors (B,)`, the
form `atgjax.graph.estimate_region_of_attraction` takes:

    rollout = frame_attraction_rollout(model, goal_xyz, n_steps=200)
    roa = estimate_region_of_attraction(rollout, key, radii=[0.02, 0.05, 0.1], dim=3, eps_radius=0.01)

World b starts with the hand translated so that its controlled frame (default the palm site) lies at
goal + offsets[b], at rest; the φ_R controller of `atgjax.actions.controllers.PotentialController` (arm phase:
the floating hand's slides and hinges) then drives that frame to the goal for `n_steps` physics steps through the
position actuators, and the error is the frame's final distance from the goal (C MuJoCo kinematics of the
final state), metres. A rollout converges when that error lies within the aspect's ε-region.

What bounds the region here (all of it simulated, nothing assumed): the controller moves each slide at most
`max_step_slide_m` per control tick (2 cm by default), so starts farther than about n_steps / control_every
ticks of that cannot converge in the budget; its commands stay inside the reach sphere around the shoulder
(`REACH_RADIUS_M`, the arm simplification of `atgjax.sim.scenes`: a command outside is projected onto it) and the
slide actuators' ctrlrange; the scene's contacts act as in any rollout. A start is set directly in qpos, so it
may lie outside the reach sphere (where the arm could not be put); it then jumps to the sphere and walks from
there. A start that drives a carried tool deep into a contact (e.g. the ratchet under socket_placement's plate
plane) can blow the state up: its error is then NaN, which no ε-region contains (not converged).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.actions.controllers import PotentialController
from atgjax.sim.rollout import rollout as _rollout
from atgjax.sim.scenes import hand_joint_names, name_id


def _in_subtree(model, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return False


def carried_free_joints(model, side: str) -> tuple[int, ...]:
    """qpos addresses of the free joints of bodies welded to `side`'s hand (an active weld equality between a
    body of the hand's subtree and a free body, e.g. the `grasp` weld of socket_placement): they move with the
    hand when a start is set, so the weld starts satisfied."""
    import mujoco

    hand = name_id(model, "body", f"{side}_hand")
    out = set()
    for i in range(model.neq):
        if model.eq_type[i] != mujoco.mjtEq.mjEQ_WELD or not model.eq_active0[i]:
            continue
        if hasattr(model, "eq_objtype") and model.eq_objtype[i] != mujoco.mjtObj.mjOBJ_BODY:
            continue
        a, b = int(model.eq_obj1id[i]), int(model.eq_obj2id[i])
        for held, other in ((a, b), (b, a)):
            if not _in_subtree(model, held, hand) or _in_subtree(model, other, hand) or model.body_jntnum[other] < 1:
                continue
            jnt = int(model.body_jntadr[other])
            if model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE:
                out.add(int(model.jnt_qposadr[jnt]))
    return tuple(sorted(out))


def _site_at_qpos0(model, site_id: int) -> np.ndarray:
    """(3,) world position of a site at the model's qpos0 (C MuJoCo kinematics)."""
    import mujoco

    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    return np.array(d.site_xpos[site_id], np.float32)


@partial(jax.jit, static_argnames=("slide_adr", "slide_act", "carried_adr"))
def _start(worlds, offsets, slide_adr, slide_act, carried_adr):
    """Worlds with the hand's slides (and welded free bodies) shifted by `offsets` (B, 3) world metres, at rest."""
    data = worlds.data
    adr, act = jnp.array(slide_adr), jnp.array(slide_act)
    qpos = data.qpos.at[:, adr].add(offsets)
    for a in carried_adr:
        qpos = qpos.at[:, a : a + 3].add(offsets)
    ctrl = data.ctrl.at[:, act].set(qpos[:, adr])  # the actuators hold the start until the first control tick
    data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), ctrl=ctrl)
    return worlds.replace(data=data)


def final_frame_error(model, worlds, goal_xyz, site_id: int) -> np.ndarray:
    """(B,) float32 distance of site `site_id` from `goal_xyz` (3,) in each world's final state, metres, from C MuJoCo
    kinematics of its qpos (and mocap poses): exact for the state reached, where `mjx.step` leaves `site_xpos` at the
    positions before its last integration, and independent of the MJX pipeline that produced the state."""
    import mujoco

    d = mujoco.MjData(model)
    qpos = np.asarray(worlds.data.qpos)
    mocap = (np.asarray(worlds.data.mocap_pos), np.asarray(worlds.data.mocap_quat)) if model.nmocap else None
    goal = np.asarray(goal_xyz, np.float64)
    out = np.empty(qpos.shape[0], np.float32)
    for b in range(qpos.shape[0]):
        d.qpos[:] = qpos[b]
        if mocap is not None:
            d.mocap_pos[:], d.mocap_quat[:] = mocap[0][b], mocap[1][b]
        mujoco.mj_kinematics(model, d)
        out[b] = np.linalg.norm(d.site_xpos[site_id] - goal)
    return out


def _check_frame(model, goal_xyz, site, side):
    joints = hand_joint_names(side)[0:3]  # raises for a bad side
    goal = np.asarray(goal_xyz, np.float32)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal_xyz: expected a finite (3,) world position, got {goal_xyz!r}")
    site = f"{side}_palm" if site is None else site
    site_id = name_id(model, "site", site)
    if not _in_subtree(model, int(model.site_bodyid[site_id]), name_id(model, "body", f"{side}_hand")):
        raise ValueError(f"site: {site!r} is not on the {side} hand")
    return goal, site, site_id, joints


def frame_start_worlds(model, goal_xyz, offsets, *, site: str | None = None, side: str = "right", mjx_model=None):
    """B worlds at rest with `side`'s hand translated so that frame `site` (default the palm) lies at
    goal_xyz + offsets[b] (world metres); a free body welded to the hand is translated with it.

    The floating hand's slides move it along world x, y, z, so the frame moves by exactly the slide shift
    (goal − frame at qpos0) + offset (`atgjax.sim.scenes`; checked against C MuJoCo in tests/test_attraction.py).

    Raises:
      ValueError: goal_xyz not a finite (3,); offsets not (B, 3); a site not on the hand; a bad side.
    """
    from mujoco import mjx

    from atgjax.sim.worlds import make_worlds

    goal, _, site_id, joints = _check_frame(model, goal_xyz, site, side)
    offsets = jnp.asarray(offsets, jnp.float32)
    if offsets.ndim != 2 or offsets.shape[1] != 3 or offsets.shape[0] < 1:
        raise ValueError(f"offsets: expected shape (B, 3), got {offsets.shape}")
    mjx_model = mjx.put_model(model) if mjx_model is None else mjx_model
    slide_adr = tuple(int(model.jnt_qposadr[name_id(model, "joint", j)]) for j in joints)
    slide_act = tuple(name_id(model, "actuator", j) for j in joints)
    to_goal = jnp.asarray(goal - _site_at_qpos0(model, site_id), jnp.float32)
    worlds = make_worlds(model, n_worlds=offsets.shape[0], mjx_model=mjx_model)
    return _start(worlds, to_goal[None, :] + offsets, slide_adr, slide_act, carried_free_joints(model, side))


def frame_attraction_rollout(model, goal_xyz, n_steps: int, *, site: str | None = None, side: str = "right",
                             control_every: int = 10, record_every: int | None = None, batch: int | None = None,
                             mjx_model=None, seed: int = 0, **controller_kwargs):
    """A batched MJX rollout for the region of attraction of one robot-frame goal; see the module docstring.

    Args:
      model: `mujoco.MjModel` of an atgjax scene (`atgjax.sim.build_model`).
      goal_xyz: (3,) the aspect's robot-frame goal, world frame, metres (e.g. an a_RV / a_RP goal of the palm).
      n_steps: physics steps per rollout (static), a multiple of `control_every`.
      site: the controlled frame, a site of `side`'s hand (default f"{side}_palm").
      side: the hand that moves ("right" / "left").
      control_every: physics steps per control tick.
      record_every: as `atgjax.sim.rollout` (the trajectory is discarded): None = n_steps, the cheapest; 1 runs
        the same compiled program as a plain `rollout` call of the same shapes (e.g. tests/test_controllers.py).
      batch: worlds per rollout call (offsets are run in chunks of this many, the last padded by repeating its
        first row; one compile for every chunk); None = all offsets at once.
      mjx_model: `mjx.put_model(model)` (built if None).
      seed: PRNG seed of the controller states (their structural-search noise, off unless search_sigma_m > 0;
        chunk k uses fold_in(PRNGKey(seed), k)).
      **controller_kwargs: passed to `PotentialController.create` (max_step_slide_m, tolerance_m, ...).

    Returns:
      `rollout(offsets) -> errors`: offsets (B, 3) world-frame start offsets from the goal, metres; errors (B,)
      float32 final distance of the frame from the goal, metres. One compile per chunk size (and n_steps).

    Raises:
      ValueError: goal_xyz not (3,) finite; a site not on the hand; bad step counts; batch < 1; offsets not
        (B, 3) (from the returned function).
    """
    from mujoco import mjx


    goal, site, site_id, _ = _check_frame(model, goal_xyz, site, side)
    n_steps, control_every = int(n_steps), int(control_every)
    if n_steps <= 0 or control_every <= 0 or n_steps % control_every:
        raise ValueError(f"n_steps: expected a positive multiple of control_every={control_every}, got {n_steps}")
    record_every = n_steps if record_every is None else int(record_every)
    if batch is not None and int(batch) < 1:
        raise ValueError(f"batch: expected a positive world count or None, got {batch!r}")
    mjx_model = mjx.put_model(model) if mjx_model is None else mjx_model
    controller = PotentialController.create(model, [site], side=side, kind="r", **controller_kwargs)

    def chunk(offsets, index):
        b = offsets.shape[0]
        worlds = frame_start_worlds(model, goal, offsets, site=site, side=side, mjx_model=mjx_model)
        goals = jnp.asarray(np.broadcast_to(goal, (b, 1, 3)))
        state = jax.vmap(controller.init_state)(goals, jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), index), b))
        final, _, _ = _rollout(mjx_model, worlds, n_steps, controller=controller, controller_state=state,
                               control_every=control_every, record_every=record_every)
        return final_frame_error(model, final, goal, site_id)

    def run(offsets):
        offsets = jnp.asarray(offsets, jnp.float32)
        if offsets.ndim != 2 or offsets.shape[1] != 3 or offsets.shape[0] < 1:
            raise ValueError(f"offsets: expected shape (B, 3), got {offsets.shape}")
        n = offsets.shape[0]
        size = n if batch is None else int(batch)
        out = []
        for i in range(0, n, size):
            part = offsets[i : i + size]
            m = part.shape[0]
            if m < size:
                part = jnp.concatenate([part, jnp.broadcast_to(part[:1], (size - m, 3))])
            out.append(chunk(part, i // size)[:m])
        return jnp.asarray(np.concatenate(out))

    return run


__all__ = ["carried_free_joints", "final_frame_error", "frame_attraction_rollout", "frame_start_worlds"]
