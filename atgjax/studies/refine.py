"""Beyond the paper: refine a learned a_VV's offsets by gradient descent (optax) on the demonstrations only.

Loss (demonstration data only, never the test grid): for each demonstration d used by the ATG, the hand
translation the policy commands from the demonstration's first keyframe, `vv_command(obs_d, policy, θ)`,
should equal the translation the demonstrator actually made (proprioception: palm at keyframe 1 − palm at
keyframe 0):  L(θ) = mean_d |Δ(θ; obs_d) − Δ_d|².  The gradient flows through goal computation
(`goals_from_features`) and the controller's φ_V solve; perception is held at the recorded observations.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from atgjax.sim.sensors import FRAME_INDEX
from atgjax.studies.pipeline import VVPolicy, vv_command


def _loss(offsets, policy: VVPolicy, obs, target):
    delta, ok, _ = jax.vmap(lambda o: vv_command(o, policy, offsets))(obs)
    err = jnp.sum(jnp.square(delta - target), axis=-1)
    return jnp.sum(jnp.where(ok, err, 0.0)) / jnp.maximum(jnp.sum(ok), 1)


_loss_jit = jax.jit(_loss)


@partial(jax.jit, static_argnames=("learning_rate",))
def _update(theta, state, policy, obs, target, learning_rate):
    loss, grad = jax.value_and_grad(_loss)(theta, policy, obs, target)
    upd, state = optax.adam(learning_rate).update(grad, state, theta)
    return optax.apply_updates(theta, upd), state, loss


def refine_offsets(policy: VVPolicy, demos, steps: int, learning_rate: float) -> tuple[VVPolicy, dict]:
    """Adam on the a_VV offsets; returns the refined policy and {"loss_before_m2", "loss_after_m2", "steps",
    "offset_change_m", "loss_curve_m2"} (the loss at every step). Module-level jitted steps: one compile per
    shape, reused across ATGs and runs (persistent cache)."""
    palm = FRAME_INDEX["right_palm"]
    obs = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]),
                                 *[d.keyframe(0) for d in demos])
    target = jnp.asarray(np.stack([np.asarray(d.keyframes.frame_pos[1, palm] - d.keyframes.frame_pos[0, palm])
                                   for d in demos]), jnp.float32)
    theta = policy.offsets
    state = optax.adam(float(learning_rate)).init(theta)
    before = float(_loss_jit(theta, policy, obs, target))
    curve = []
    for _ in range(int(steps)):
        theta, state, loss = _update(theta, state, policy, obs, target, float(learning_rate))
        curve.append(float(loss))
    after = float(_loss_jit(theta, policy, obs, target))
    return policy.replace(offsets=theta), {"loss_before_m2": before, "loss_after_m2": after, "steps": int(steps),
                                           "offset_change_m": float(jnp.max(jnp.abs(theta - policy.offsets))),
                                           "loss_curve_m2": curve}
