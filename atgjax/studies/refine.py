"""Beyond the paper: refine a learned a_VV's offsets θ by gradient descent (optax) through the simulation, on
the demonstrations only (never the test grid).

For each demonstration d used by the ATG, in d's own world (its perturbation, settled as every world is,
`SocketSim.make`: the state of d's first keyframe):

    obs_d      the recorded observation of keyframe 0 (perception held fixed: it does not depend on θ)
    δ_d(θ)   = vv_command(obs_d, policy, θ)           goals from the target features + θ, then the φ_V solve
    tip_d(θ) = socket tip after `hand targets += gain · δ_d` and `move_steps` MJX physics steps
               (`pipeline._move_one`: the move of the study's episode, first a_VV iteration)
    L(θ)     = mean_d |tip_d(θ) − target_d|²,   target_d = bolt top_d + approach_height_m · ẑ

target_d is the demonstrated relation: the socket tip on the bolt axis, `approach_height_m` above the bolt top,
computed from d's world, where the scripted demonstrator (the teleoperator, who sees the real socket and
bolt) servoed the socket; it is the ground truth the study's socket_error_m measures against, here only in
demonstration worlds. Differentiated: the first a_VV iteration's free-space move (later iterations re-observe,
and rendering is not differentiated here); the seating (socket-bolt contacts) is not.

Gradient: MuJoCo's constraint solver runs a `lax.while_loop` (opt.iterations > 1), which has no reverse-mode
derivative. The move is therefore a `jax.custom_vjp` whose forward pass also computes the 3 x 3 Jacobian
∂tip/∂(hand target shift) by forward mode (`jax.jacfwd`: three tangents through the same MJX steps) and
whose backward pass returns Jᵀ ḡ; `jax.value_and_grad(L)` is then the exact derivative of the simulated
move (tests/test_refine.py checks it against central finite differences). The differentiated move runs with
contact detection (and sensors) off, `free_space_model`: the a_VV move is in free space (the scene's only
contacts are socket-bolt/plate), and the collision code would triple the compile. `refine_offsets` measures
the losses before and after with the study's own move (contacts on) and reports the largest tip difference
between the two at the initial θ (free_space_check_m).

Why it may not help: θ enters the command only through δ = mean_m(target feature_m + θ_m − tool feature_m),
so for pairs seen in every demonstration only mean_m θ_m acts, as one common shift of the goals; it can
remove the demonstrations' mean tip error (mean_error_*_m), not their scatter about it, and the distilled
offsets (means over the demonstrations) leave little mean error when the simulated move reproduces the
demonstrator's.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from atgjax.studies.pipeline import VVPolicy, _move_one, vv_command


@partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6))
def tip_after_move(mjx_model, world, shift, slide_act, n_steps, socket_site, precision):
    """Socket tip (3,) world metres after `shift` (3,) is added to one world's hand targets and `n_steps` MJX
    steps run (unbatched; vmap over worlds). Reverse-mode differentiable in `shift` only (see the module doc).

    Args:
      mjx_model: `mjx.Model`; world: one world's `Worlds` entry (unbatched); shift: (3,) metres, world frame.
      slide_act: tuple of the hand's x / y / z slide actuator ids; n_steps: physics steps; socket_site: site
        id of the socket tip; precision: matmul precision (as the episode's).
    """
    with jax.default_matmul_precision(precision):
        out = _move_one(mjx_model, world, shift, slide_act, n_steps)
    return out.data.site_xpos[socket_site]


def _tip_and_jacobian(mjx_model, world, shift, slide_act, n_steps, socket_site, precision):
    def f(s):
        tip = tip_after_move.fun(mjx_model, world, s, slide_act, n_steps, socket_site, precision)
        return tip, tip

    jac, tip = jax.jacfwd(f, has_aux=True)(shift)  # (3, 3): d tip_i / d shift_j; primal computed once
    return tip, jac


def _tip_fwd(mjx_model, world, shift, slide_act, n_steps, socket_site, precision):
    tip, jac = _tip_and_jacobian(mjx_model, world, shift, slide_act, n_steps, socket_site, precision)
    return tip, (jac, mjx_model, world)


def _tip_bwd(slide_act, n_steps, socket_site, precision, res, g):
    jac, mjx_model, world = res
    zeros = lambda tree: jax.tree_util.tree_map(  # noqa: E731 (no cotangent for the scene or the start state)
        lambda x: jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.inexact)
        else np.zeros(x.shape, jax.dtypes.float0), tree)
    return zeros(mjx_model), zeros(world), g @ jac


tip_after_move.defvjp(_tip_fwd, _tip_bwd)


def free_space_model(mjx_model):
    """`mjx_model` with contact detection and sensors off: the physics of a free-space move (no active
    contacts; sensors never feed back into the dynamics), and a much smaller program to differentiate."""
    from mujoco.mjx._src.types import DisableBit

    flags = mjx_model.opt.disableflags | DisableBit.CONTACT | DisableBit.SENSOR
    return mjx_model.replace(opt=mjx_model.opt.replace(disableflags=flags))


def demo_loss(offsets, policy: VVPolicy, obs, worlds, targets, weight, mjx_model, gain: float, move: tuple):
    """L(θ) of the module doc (m²) for D padded demonstrations, and (commands (D, 3), tips (D, 3), ok (D,)).

    Args:
      offsets: (M, 3) θ, world metres.
      policy: `VVPolicy` (unbatched).
      obs: `Observation` stacked (D, ...): each demonstration's keyframe 0.
      worlds: `Worlds` (D): each demonstration's settled start world.
      targets: (D, 3) demonstrated socket-tip targets, world metres; weight: (D,) 1 = used, 0 = padding.
      mjx_model: `mjx.Model` (`free_space_model` for the differentiated move); gain: the controller gain;
      move: (slide_act, n_steps, socket_site, precision) as `tip_after_move`.
    """

    def one(o, w, target):
        delta, ok, _ = vv_command(o, policy, offsets)
        tip = tip_after_move(mjx_model, w, gain * delta, *move)
        return jnp.sum(jnp.square(tip - target)), (delta, tip, ok)

    err, (delta, tip, ok) = jax.vmap(one)(obs, worlds, targets)
    return _masked_mean(err, ok, weight), (delta, tip, ok)


def _masked_mean(err, ok, weight):
    w = jnp.where(ok, weight, 0.0)
    return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1.0)


@partial(jax.jit, static_argnames=("gain", "move", "learning_rate"))
def _update(theta, state, policy, obs, worlds, targets, weight, mjx_model, gain, move, learning_rate):
    (loss, aux), grad = jax.value_and_grad(demo_loss, has_aux=True)(
        theta, policy, obs, worlds, targets, weight, mjx_model, gain, move)
    upd, state = optax.adam(learning_rate).update(grad, state, theta)
    return optax.apply_updates(theta, upd), state, loss, grad, aux


_commands = jax.jit(jax.vmap(vv_command, in_axes=(0, None, None)))


def refine_offsets(policy: VVPolicy, demos, steps: int, learning_rate: float, sim, worlds,
                   move_steps: int | None = None) -> tuple[VVPolicy, dict]:
    """Adam on the a_VV offsets through the simulated move (module doc) on the demonstrations' own worlds.

    The differentiated move runs with contacts off (`free_space_model`); the losses before and after are
    measured with the study's own move (`SocketSim.move`: contacts and sensors on, as in the episode), and
    their tips are compared with the differentiated move's (free_space_check_m: 0 when no contact acts).

    Args:
      policy: the ATG's `VVPolicy`.
      demos: the D demonstrations the ATG was learned from (their keyframe 0 is the held observation).
      steps: Adam steps (>= 0); learning_rate: Adam's step size, metres.
      sim: the study's `SocketSim` (scene, loop configuration: gain, move_steps; approach_height_m).
      worlds: `Worlds` (B >= D) from `sim.make` of the demonstrations' perturbations: row d is demos[d]'s
        world; rows >= D are padding (weight 0; a fixed B lets every ATG reuse one compile).
      move_steps: physics steps of the moves; None = the study's `lcfg.move_steps` (the episode's move; a
        shorter one ends before the hand settles).

    Returns:
      (refined policy, dict): loss_before_m2 / loss_after_m2 (the study's move at the initial / refined θ),
      steps, offset_change_m (max |Δθ|), loss_curve_m2 (the differentiated loss at the start of every step),
      grad_norm_first (|∂L/∂θ| at the initial θ; None without steps), mean_error_before_m / _after_m (the norm
      of the demonstrations' mean tip error vector: the part a common shift of the goals can remove),
      free_space_check_m (max |tip difference| between the differentiated and the study's move at the initial θ,
      metres; None without steps), move_steps, target (what the loss aims at).

    Raises:
      ValueError: steps < 0, no demonstrations, fewer worlds than demonstrations, move_steps not an int >= 1.
    """
    from atgjax.sim.truth import bolt_position, socket_position

    steps = int(steps)
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    n_demos, n_worlds = len(demos), int(worlds.n_worlds)
    if n_demos < 1:
        raise ValueError("demos: expected at least one demonstration")
    if n_worlds < n_demos:
        raise ValueError(f"worlds: expected at least one world per demonstration ({n_demos}), got {n_worlds}")
    n_steps = sim.lcfg.move_steps if move_steps is None else move_steps
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"move_steps: expected an integer >= 1 or None, got {n_steps!r}")
    ae = sim.agent_episode()
    n_steps = int(n_steps)
    move = (tuple(int(i) for i in sim.slide_act), n_steps, ae.socket_site, sim.pcfg.precision)
    kfs = [demos[min(i, n_demos - 1)].keyframe(0) for i in range(n_worlds)]
    obs = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *kfs)
    targets = np.asarray(bolt_position(sim.model, worlds.data), np.float32) + np.array(
        [0.0, 0.0, ae.approach_height_m], np.float32)
    used = np.arange(n_worlds) < n_demos
    weight = jnp.asarray(used, jnp.float32)
    lr, gain = float(learning_rate), float(sim.lcfg.gain)
    free = free_space_model(sim.mjx_model)

    def study_move(theta):
        """The study's move (contacts on) from every demonstration's start: (loss, tips (B, 3), ok (B,))."""
        delta, ok, _ = _commands(obs, policy, theta)
        moved = sim.move(worlds, gain * np.asarray(delta), n_steps)
        tips = np.asarray(socket_position(sim.model, moved.data), np.float64)
        err = np.sum(np.square(tips - targets), axis=-1)
        ok = np.asarray(ok) & used
        return float(np.sum(err * ok) / max(ok.sum(), 1)), tips, ok

    def mean_error(tips, ok):
        return float(np.linalg.norm(np.mean((tips - targets)[ok], axis=0))) if ok.any() else float("nan")

    theta = policy.offsets
    before, tips0, ok0 = study_move(theta)
    # θ and the optimiser state committed to one device from the start, as `_update` returns them: otherwise
    # its second call (committed inputs) compiles the whole program a second time.
    device = jax.devices()[0]
    theta = jax.device_put(theta, device)
    state = jax.device_put(optax.adam(lr).init(theta), device)
    curve, grad0, check = [], None, None
    for k in range(steps):
        theta, state, loss, grad, (_, tips, _) = _update(theta, state, policy, obs, worlds, jnp.asarray(targets),
                                                         weight, free, gain, move, lr)
        curve.append(float(loss))
        if k == 0:  # the differentiated (contact-free) move against the study's at the same θ
            grad0 = float(jnp.linalg.norm(grad))
            check = float(np.max(np.abs(np.asarray(tips, np.float64) - tips0)[ok0], initial=0.0))
    after, tips1, ok1 = study_move(theta)
    return policy.replace(offsets=theta), {
        "loss_before_m2": before, "loss_after_m2": after, "steps": steps,
        "offset_change_m": float(jnp.max(jnp.abs(theta - policy.offsets))), "loss_curve_m2": curve,
        "grad_norm_first": grad0, "mean_error_before_m": mean_error(tips0, ok0),
        "mean_error_after_m": mean_error(tips1, ok1), "free_space_check_m": check, "move_steps": n_steps,
        "target": "socket tip on the bolt axis approach_height_m above the bolt top, in each demonstration's world"}
