"""The robot an agent controls in simulation: what it observes and how a commanded hand motion is realised.

`HandBody` is the two-hand robot of `atgjax/sim/assets/robot.xml` with its right hand position-controlled on
x / y / z slides (the hand translates; its orientation is the grasp's). It bundles, for one world (unbatched,
pure, jit/vmap-able):

    observe(world, k)        render → plane + clusters → hierarchical features (`atgjax.perception.observe`)
    move(world, delta)       hand position targets += delta, then `move_steps` physics steps (MJX)
    settle(world)            `settle_rollouts` more rollouts of `move_steps` with the targets held
    wrist(world)             (6,) wrist force / torque, body frame (the structural search's free-hanging rest)
    search(world, rest)      the structural search's rollout (`atgjax.actions.search.SpiralSearch`)

Every physics call is `atgjax.sim.rollout` with `record_every` equal to its length (only the end state is
kept), so a body compiles one physics program per rollout length.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from atgjax.actions.search import SpiralSearch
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

    @property
    def has_search(self) -> bool:
        return self.search is not None and self.search_steps > 0

    def observe(self, world, k):
        """The `atgjax.perception.Observation` of one world at observation index k (features in the world frame)."""
        with jax.default_matmul_precision(self.pcfg.precision):
            obs, _ = observe(self.mjx_model, world.data, self.pparams, jax.random.fold_in(self.key, k), self.pcfg)
        return obs

    def _rollout(self, world, n_steps: int):
        with jax.default_matmul_precision(self.pcfg.precision):  # physics as reproducible as perception
            out, _, _ = rollout(self.mjx_model, _batch1(world), n_steps, record_every=n_steps)
        return _unbatch1(out)

    def move(self, world, delta):
        """Add `delta` (3,) (world frame, metres) to the hand's position targets and simulate `move_steps`."""
        ctrl = world.data.ctrl.at[jnp.asarray(self.slide_act)].add(jnp.asarray(delta, jnp.float32))
        return self._rollout(world.replace(data=world.data.replace(ctrl=ctrl)), self.move_steps)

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
