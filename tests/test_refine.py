"""The a_VV offset refinement through the simulation (atgjax.studies.refine): gradient vs finite differences.

A synthetic two-world setting (no rendering: the observation is built from the simulator's own sites, so the
only compiled programs are the worlds and the one refinement step): tool features around each world's socket
tip, target features around its bolt top, offsets θ wrong by ~1 cm, a short differentiated move (10 physics
steps: the compile does not depend on it, the finite differences' run time does).
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from atgjax.studies import refine

N_STEPS = 10
TOOL_REL = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.01], [-0.01, 0.015, 0.02]], np.float32)  # around the tip
TARGET_REL = np.array([[0.0, 0.0, 0.0], [0.03, 0.01, -0.01], [-0.02, -0.02, -0.01]], np.float32)  # bolt top
UP = np.array([0.0, 0.0, 0.01], np.float32)  # the demonstrated approach height
THETA_ERROR = np.array([0.01, -0.006, 0.008], np.float32)


def _observation(tool_xyz, target_xyz):
    from atgjax.learn.demonstration import Observation
    from atgjax.sim.sensors import ROBOT_FRAMES

    k, r = tool_xyz.shape[0], len(ROBOT_FRAMES)
    ids = np.full((2, k, 3), -1, np.int32)
    ids[0, :, 0], ids[1, :, 0] = 10 + np.arange(k), 20 + np.arange(k)
    return Observation(
        feature_ids=jnp.asarray(ids), feature_level=jnp.full((2, k), 5, jnp.int32),
        feature_response=jnp.ones((2, k)), feature_xyz=jnp.asarray(np.stack([tool_xyz, target_xyz]), jnp.float32),
        feature_uv=jnp.zeros((2, k, 2)), feature_valid=jnp.ones((2, k), bool), cluster_valid=jnp.ones((2,), bool),
        frame_pos=jnp.zeros((r, 3)), frame_rot=jnp.broadcast_to(jnp.eye(3), (r, 3, 3)), holding=jnp.zeros((r,), bool),
        force=jnp.zeros(3), force_valid=jnp.asarray(False), cam_pos=jnp.zeros(3), cam_rot=jnp.eye(3))


@pytest.fixture(scope="module")
def setting():
    from mujoco import mjx

    from atgjax.aspects import AspectBank
    from atgjax.sim.scenes import build_model, name_id
    from atgjax.sim.truth import bolt_position, socket_position
    from atgjax.sim.worlds import Perturbation, make_worlds
    from atgjax.studies.pipeline import TARGET_LABEL, TOOL_LABEL, VVPolicy, observation_aspects

    model = build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    worlds = make_worlds(model, Perturbation.create([[0.01, 0.0], [-0.01, 0.005]], [0.1, -0.15],
                                                    [[0.02, 0.0], [0.0, -0.02]]), mjx_model=mjx_model)
    tip = np.asarray(socket_position(model, worlds.data))
    bolt = np.asarray(bolt_position(model, worlds.data))
    obs = [_observation(tip[b] + TOOL_REL, bolt[b] + TARGET_REL) for b in range(2)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *obs)
    asp = observation_aspects(obs[0])
    bank = AspectBank.from_stacked(jax.tree_util.tree_map(np.asarray, asp), 2,
                                   node_ids=np.array([TOOL_LABEL, TARGET_LABEL], np.int32))
    # goal_m = target_m + θ_m; the command lands tool feature m there, i.e. the tip at bolt + UP + THETA_ERROR
    theta = jnp.asarray(TOOL_REL - TARGET_REL + UP + THETA_ERROR, jnp.float32)
    policy = VVPolicy(tool_ids=stacked.feature_ids[0, 0], target_ids=stacked.feature_ids[0, 1],
                      valid=jnp.ones((3,), bool), offsets=theta, bank=bank,
                      bank_label=jnp.asarray([TOOL_LABEL, TARGET_LABEL], jnp.int32), seat_offset=jnp.zeros(3))
    slide = tuple(int(name_id(model, "actuator", n)) for n in ("rh_x", "rh_y", "rh_z"))
    move = (slide, N_STEPS, name_id(model, "site", "socket_tip"), "highest")
    targets = jnp.asarray(bolt + UP, jnp.float32)
    free = refine.free_space_model(mjx_model)

    def loss_grad(theta, weight=(1.0, 1.0)):
        state = optax.adam(1e-3).init(theta)
        _, _, loss, grad, aux = refine._update(theta, state, policy, stacked, worlds, targets,
                                               jnp.asarray(weight, jnp.float32), free, 1.0, move, 1e-3)
        return float(loss), np.asarray(grad, np.float64), aux

    return types.SimpleNamespace(theta=theta, loss_grad=loss_grad, tip=tip, targets=np.asarray(targets))


@pytest.mark.slow
def test_gradient_through_the_simulation_matches_central_differences(setting):
    theta = setting.theta
    loss, grad, (delta, tips, ok) = setting.loss_grad(theta)
    assert np.all(np.asarray(ok))
    # The move is real physics: the tips moved by about the commanded shift (a 10-step move is not settled),
    # and the loss is the mean squared tip error the module doc defines.
    # (measured 2026-12-19: 0.952 and 0.947 of the commanded shift after the 10 steps)
    moved = np.asarray(tips) - setting.tip
    assert np.all(np.linalg.norm(moved, axis=1) > 0.9 * np.linalg.norm(np.asarray(delta), axis=1))
    # (measured: equal to float32 rounding, 0 relative error)
    np.testing.assert_allclose(loss, np.mean(np.sum((np.asarray(tips) - setting.targets) ** 2, axis=1)), rtol=1e-6)
    # Every pair is found in every world, so θ acts only through mean_m θ_m: one gradient row per pair, all equal
    # (measured: bit-equal rows).
    np.testing.assert_allclose(grad, np.broadcast_to(grad.mean(axis=0), grad.shape), rtol=1e-6, atol=0)
    assert np.linalg.norm(grad) > 1e-3  # θ is ~1 cm off: a gradient of order 2 * 1 cm / M
    # Central differences (h = 1 mm moves the command by h / M, M = 3 pairs): with the rows equal, the gradient is
    # the 3 components of one row, each checked along its own axis (pair 0), plus one seeded direction mixing all
    # 9 components (every pair and axis at once), which checks the equal-rows structure against the simulation
    # itself: 4 directions (8 loss evaluations) instead of all 9 (18).
    h = 1e-3
    directions = [np.zeros(grad.shape, np.float32) for _ in range(3)]
    for k, e in enumerate(directions):
        e[0, k] = 1.0
    mixed = np.random.default_rng(0).normal(size=grad.shape).astype(np.float32)
    directions.append(mixed / np.linalg.norm(mixed))
    fd = np.array([(setting.loss_grad(theta + h * e)[0] - setting.loss_grad(theta - h * e)[0]) / (2 * h)
                   for e in directions])
    ad = np.array([np.sum(grad * e) for e in directions])  # the directional derivatives the gradient predicts
    # Measured 2026-12-19 (CPU): |fd - ad| = 9.9e-5 |grad row| along the axes and 4.3e-5 |grad| along the mixed
    # direction, the O(h²) truncation of the differences (float32 rounding of the loss contributes ~3e-7 |grad|);
    # the bounds keep a ~10x margin.
    assert np.linalg.norm(fd[:3] - ad[:3]) <= 1e-3 * np.linalg.norm(grad[0]), (ad, fd)
    assert abs(fd[3] - ad[3]) <= 5e-4 * np.linalg.norm(grad), (ad, fd)


@pytest.mark.slow
def test_padding_worlds_have_no_effect(setting):
    both, g_both, _ = setting.loss_grad(setting.theta)
    first, g_first, _ = setting.loss_grad(setting.theta, (1.0, 0.0))
    second, g_second, _ = setting.loss_grad(setting.theta, (0.0, 1.0))
    # mean over the two worlds = the average of each world alone (same program: the weight is an array)
    # (measured: the loss exactly, the gradient to 3e-8 of its largest component: float32 rounding)
    np.testing.assert_allclose(both, (first + second) / 2, rtol=1e-6)
    np.testing.assert_allclose(g_both, (g_first + g_second) / 2, rtol=0, atol=5e-7 * np.abs(g_both).max())
    assert abs(first - second) > 1e-6  # the two worlds differ, so the mask is really selecting


def test_refine_offsets_rejects_bad_arguments():
    from atgjax.sim.worlds import Worlds

    sim = types.SimpleNamespace(lcfg=types.SimpleNamespace(move_steps=50))
    one_world = Worlds(data=None, eq_data=np.zeros((1, 1, 11), np.float32))
    with pytest.raises(ValueError, match="steps"):
        refine.refine_offsets(None, [object()], -1, 1e-3, sim, one_world)
    with pytest.raises(ValueError, match="demos"):
        refine.refine_offsets(None, [], 1, 1e-3, sim, one_world)
    with pytest.raises(ValueError, match="worlds"):
        refine.refine_offsets(None, [object(), object()], 1, 1e-3, sim, one_world)
    for bad in (0, 2.5, "10", True):
        with pytest.raises(ValueError, match="move_steps"):
            refine.refine_offsets(None, [object()], 1, 1e-3, sim, one_world, move_steps=bad)
