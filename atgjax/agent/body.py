"""The robot an agent controls in simulation: what it observes and how a commanded hand motion is realised.

`HandBody` is the two-hand robot of `atgjax/sim/assets/robot.xml` acting with its right hand. It bundles, for
one world (unbatched, pure, jit/vmap-able):

    observe(world, k)        render → plane + clusters → hierarchical features (`atgjax.perception.observe`)
    execute(world, dec)      the decision's hand motion in one rollout of `move_steps` physics steps (MJX):
                             with `hand` (`HandBody.create`): the rigid motion of the hand frame as a screw path
                             over `substeps` knots, rotation and translation (`atgjax.agent.hand.arm_plan`), the
                             fingertip goals as finger targets and the grasp weld's release / activation
                             (`finger_targets`, `weld_update`); without `hand`: `move(world, dec.move)`
    move(world, delta)       hand position targets += delta, then `move_steps` physics steps (translation only)
    settle(world)            `settle_rollouts` more rollouts of `move_steps` with the targets held
    wrist(world)             (6,) wrist force / torque, body frame (the structural search's free-hanging rest)
    search(world, rest)      the structural search's rollout (`atgjax.actions.search.SpiralSearch`)

Every physics call is `atgjax.sim.rollout` keeping only what it reports (the end state; `execute` also each
path segment's end), so a body compiles one physics program per rollout length. A translation-only decision
executes exactly as `move` (the same actuator targets, held for the whole rollout), so translation-only tasks
(the socket study) give the same outcomes with or without `hand`.

Grip rule (`hand`, `grasp`): a finger goes to its closed target (1.4 rad) when its fingertip goal lies past
half-closed, else open (0). When the fingers' mean target goes from open to closed, the arm moves first and the
fingers close linearly after one path segment (closing at once kicks the object away); if then, after the
rollout, the palm frame is within `GraspSpec.radius_m` (default 30 mm) of the object's grip site, the weld
`grasp` is activated at the relative pose reached (its eq_data row, per world), as the demonstrator does. When
they go from closed to open, the weld is released before the rollout, the fingers open at once and the arm
waits one segment (moving away with the fingers still under the object lifts it).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from atgjax.actions.search import SpiralSearch
from atgjax.agent.hand import (GraspSpec, HandKinematics, arm_plan, finger_targets, grasp_spec, hand_kinematics,
                               is_closed, rigid_motion, weld_update)
from atgjax.perception import PerceptionConfig, PerceptionParams, observe
from atgjax.sim.rollout import rollout


def _batch1(tree):
    return jax.tree_util.tree_map(lambda x: x[None], tree)


def _unbatch1(tree):
    return jax.tree_util.tree_map(lambda x: x[0], tree)


@struct.dataclass
class HandBody:
    """A position-controlled right hand in one MJX scene, with its perception (a pytree; static sizes are fields
    that are not pytree nodes, so a body with other sizes compiles again and one with other arrays does not).

    Attributes:
      mjx_model: `mjx.put_model(model)`; pparams: `PerceptionParams` (CNN weights, shading, oracle points).
      key: () PRNG key of perception (RANSAC); observation k uses `fold_in(key, k)`.
      search: the structural search controller, or None (no search).
      pcfg: `PerceptionConfig`; slide_act: actuator ids of the right hand's x / y / z slides.
      move_steps: physics steps after a commanded move (5 ms each); settle_rollouts: rollouts after an a_RP.
      search_steps, search_every: the search rollout's length and its control period, physics steps.
      hand: `HandKinematics` of the acting hand (None: the body only translates, `move`).
      grasp: `GraspSpec` of the weld the hand's grip activates (None: grips never weld).
      substeps: knots of the screw path of a rotating hand motion (static; `move_steps` must be a multiple of
        substeps + 1: n segments of move_steps / (n + 1) steps along the path, then one holding the goal).
    """

    mjx_model: Any
    pparams: PerceptionParams
    key: jnp.ndarray
    search: SpiralSearch | None = None
    pcfg: PerceptionConfig = struct.field(pytree_node=False, default=PerceptionConfig())
    slide_act: tuple = struct.field(pytree_node=False, default=())
    move_steps: int = struct.field(pytree_node=False, default=50)
    settle_rollouts: int = struct.field(pytree_node=False, default=1)
    search_steps: int = struct.field(pytree_node=False, default=0)
    search_every: int = struct.field(pytree_node=False, default=5)
    hand: HandKinematics | None = None
    grasp: GraspSpec | None = None
    substeps: int = struct.field(pytree_node=False, default=4)

    @classmethod
    def create(cls, model, mjx_model, pparams, key, search=None, *, side: str = "right", weld: str | None = "grasp",
               grip_site: str | None = None, grasp_radius_m: float = 0.03, **static):
        """A body acting with the full hand of `side` (host side): `hand_kinematics(model, side)`, the weld
        `weld` of the scene as its grasp (None, or a scene without it: no grasp; body1 must be the hand's palm),
        the grip site `grip_site` on the object (None: the object body's origin).

        static: pcfg, move_steps, settle_rollouts, search_steps, search_every, substeps (see the class).

        Raises:
          ValueError: a bad name or knob (`hand_kinematics`, `grasp_spec`), or move_steps not a multiple of
            substeps + 1.
        """
        from atgjax.sim.scenes import name_id

        kin = hand_kinematics(model, side)
        grasp = None
        if weld is not None:
            try:
                name_id(model, "equality", weld)
            except ValueError:
                weld = None
        if weld is not None:
            grasp = grasp_spec(model, kin, weld, grip_site, grasp_radius_m)
        body = cls(mjx_model, pparams, key, search, slide_act=tuple(kin.act[:3]), hand=kin, grasp=grasp, **static)
        n, m = int(body.substeps), int(body.move_steps)
        if n < 1 or m % (n + 1):
            raise ValueError(f"substeps: expected >= 1 with move_steps ({m}) a multiple of substeps + 1, got {n}")
        return body

    @property
    def has_search(self) -> bool:
        return self.search is not None and self.search_steps > 0

    def holding(self, world):
        """() bool the proprioceptive grasp flag: the grasp weld is active (True without a grasp spec: the
        socket study's tool is always held)."""
        if self.grasp is None:
            return jnp.asarray(True)
        return world.data.eq_active[self.grasp.eq]

    def observe(self, world, k):
        """The `atgjax.perception.Observation` of one world at observation index k (features in the world frame)."""
        with jax.default_matmul_precision(self.pcfg.precision):
            obs, _ = observe(self.mjx_model, world.data, self.pparams, jax.random.fold_in(self.key, k), self.pcfg,
                             holding=self.holding(world))
        return obs

    def _rollout(self, world, n_steps: int):
        with jax.default_matmul_precision(self.pcfg.precision):  # physics as reproducible as perception
            out, _, _ = rollout(self.mjx_model, _batch1(world), n_steps, record_every=n_steps)
        return _unbatch1(out)

    def move(self, world, delta):
        """Add `delta` (3,) (world frame, metres) to the hand's position targets and simulate `move_steps`."""
        ctrl = world.data.ctrl.at[jnp.asarray(self.slide_act)].add(jnp.asarray(delta, jnp.float32))
        return self._rollout(world.replace(data=world.data.replace(ctrl=ctrl)), self.move_steps)

    def execute(self, world, dec):
        """The hand motion of `dec` (`atgjax.agent.Decision`) in one rollout of `move_steps` (see the module
        docstring). Returns (world, extra info): "hand_path" (substeps + 1, 9) the hand's joint positions (x, y, z,
        rx, ry, rz, index, middle, thumb) at each path segment's end, "rotated" () bool the motion rotated the
        hand, "grasped" () bool the grasp weld is active after it (without `grasp`: False)."""
        if self.hand is None:
            return self.move(world, dec.move), {}
        kin, d = self.hand, world.data
        arm_act, finger_act = jnp.asarray(kin.act[:6]), jnp.asarray(kin.act[6:])
        n_steps, seg = int(self.move_steps), int(self.move_steps) // (int(self.substeps) + 1)
        arm, rotated = arm_plan(kin, d.ctrl, dec.move, dec.turn, dec.pivot, int(self.substeps), n_steps)
        # fingertip goals in the palm body's frame at the hand's goal pose (the observed pose moved rigidly)
        rot_d, pos_d = rigid_motion(dec.move, dec.turn, dec.pivot)
        palm_rot = rot_d @ d.xmat[kin.palm_body].reshape(3, 3)
        palm_pos = rot_d @ d.xpos[kin.palm_body] + pos_d
        match = (dec.frame_ids[None, :] == jnp.asarray(kin.tip_frames)[:, None]) & dec.goal_valid[None, :]  # (3, R)
        tips = (dec.goal_pos[jnp.argmax(match, axis=1)] - palm_pos[None, :]) @ palm_rot
        fingers0 = d.ctrl[finger_act]
        fingers = finger_targets(kin, fingers0, tips, jnp.any(match, axis=1))
        opened = is_closed(kin, fingers0) & ~is_closed(kin, fingers)
        closed = ~is_closed(kin, fingers0) & is_closed(kin, fingers)
        # grip order: an opening grip opens at once and the arm waits one segment (fingers under an object
        # would lift it); a closing grip waits one segment (the arm arrives), then closes linearly (a jump of
        # the finger targets kicks the object away)
        t = jnp.arange(n_steps)
        late = jnp.concatenate([jnp.tile(d.ctrl[arm_act][None, :], (seg, 1)), arm[: n_steps - seg]]).at[-1].set(arm[-1])
        arm = jnp.where(opened, late, arm)
        frac = jnp.where(closed, jnp.clip((t + 1 - seg) / (n_steps - seg), 0.0, 1.0), 1.0)[:, None]
        finger_rows = jnp.where(frac >= 1.0, fingers[None, :], fingers0[None, :] + frac * (fingers - fingers0)[None, :])
        ctrl = jnp.tile(d.ctrl[None, :], (n_steps, 1)).at[:, arm_act].set(arm).at[:, finger_act].set(finger_rows)
        if self.grasp is not None:
            world, _ = weld_update(self.grasp, world, kin.palm_site, opened, jnp.asarray(False))
        with jax.default_matmul_precision(self.pcfg.precision):
            out, _, traj = rollout(self.mjx_model, _batch1(world), n_steps, ctrl=ctrl[None], record_every=seg)
        world = _unbatch1(out)
        grasped = jnp.asarray(False)
        if self.grasp is not None:
            from mujoco import mjx

            with jax.numpy_rank_promotion("allow"):  # MJX internals broadcast implicitly
                now = mjx.kinematics(self.mjx_model, world.data)  # poses of the final qpos (the weld's pose)
            world, grasped = weld_update(self.grasp, world, kin.palm_site, jnp.asarray(False), closed, now)
        path = traj.qpos[0][:, jnp.asarray(kin.qadr)]
        return world, {"hand_path": path, "rotated": rotated, "grasped": grasped}

    def settle(self, world):
        """`settle_rollouts` rollouts of `move_steps` with the targets held (after an a_RP's move)."""
        for _ in range(int(self.settle_rollouts)):
            world = self._rollout(world, self.move_steps)
        return world

    def wrist(self, world):
        """(6,) wrist force and torque, body frame (zeros without a search)."""
        if self.search is None:
            return jnp.zeros((6,), jnp.float32)
        return self.search.wrist(world.data)

    def run_search(self, world, rest, enabled=True):
        """The structural search's rollout after a seating move (sensors fresh at every control tick).

        Args: rest: (6,) wrist force and torque with the tool hanging free (before the move); enabled: () bool.
        Returns: (world, `atgjax.actions.search.SearchState`).
        """
        if not self.has_search:
            raise ValueError("body: has no structural search (search is None or search_steps = 0)")
        state = self.search.start(world.data, rest[:3], rest[3:], enabled)
        ce = int(self.search_every)
        with jax.default_matmul_precision(self.pcfg.precision):
            out, sstate, _ = rollout(self.mjx_model, _batch1(world), int(self.search_steps), controller=self.search,
                                     controller_state=_batch1(state), control_every=ce, record_every=ce)
        return _unbatch1(out), _unbatch1(sstate)

    def search_idle(self, world):
        """The `SearchState` of a search that did not run (same pytree as `run_search`'s)."""
        z = jnp.zeros((6,), jnp.float32)
        return self.search.start(world.data, z[:3], z[3:], False)
