"""Beyond the paper: refine a learned a_VV's offsets by gradient descent (optax) on the demonstrations only.

Loss (demonstration data only, never the test grid): for each demonstration d used by the ATG, the hand
translation the policy commands from the demonstration's first keyframe, `vv_command(obs_d, policy, θ)`,
should equal the translation the demonstrator actually made (proprioception: palm at keyframe 1 − palm at
keyframe 0):  L(θ) = mean_d |Δ(θ; obs_d) − Δ_d|².  The gradient flows through goal computation
(`goals_from_features`) and the controller's φ_V solve; perception is held at the recorded observations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from atgjax.sim.sensors import FRAME_INDEX
from atgjax.studies.pipeline import VVPolicy, vv_command


def refine_offsets(policy: VVPolicy, demos, steps: int, learning_rate: float) -> tuple[VVPolicy, dict]:
    """Adam on the a_VV offsets; returns the refined policy and {"loss_before", "loss_after", "steps"}."""
    palm = FRAME_INDEX["right_palm"]
    obs = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]),
                                 *[d.keyframe(0) for d in demos])
    target = jnp.asarray(np.stack([np.asarray(d.keyframes.frame_pos[1, palm] - d.keyframes.frame_pos[0, palm])
                                   for d in demos]), jnp.float32)

    def loss_fn(offsets):
        delta, ok, _ = jax.vmap(lambda o: vv_command(o, policy, offsets))(obs)
        err = jnp.sum(jnp.square(delta - target), axis=-1)
        return jnp.sum(jnp.where(ok, err, 0.0)) / jnp.maximum(jnp.sum(ok), 1)

    opt = optax.adam(learning_rate)
    theta = policy.offsets
    state = opt.init(theta)

    @jax.jit
    def update(theta, state):
        loss, grad = jax.value_and_grad(loss_fn)(theta)
        upd, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, upd), state, loss

    before = float(loss_fn(theta))
    for _ in range(int(steps)):
        theta, state, _ = update(theta, state)
    after = float(loss_fn(theta))
    return policy.replace(offsets=theta), {"loss_before_m2": before, "loss_after_m2": after, "steps": int(steps),
                                           "offset_change_m": float(jnp.max(jnp.abs(theta - policy.offsets)))}
