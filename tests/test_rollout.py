"""MJX rollouts: agreement with C MuJoCo (with socket-bolt contacts), batch == per-world, force feature."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.actions.controllers import PotentialController

# Same controller, batch size and step counts as tests/test_controllers.py: one compile serves both files.
N_STEPS, CONTROL_EVERY = 300, 10
# MJX (float32, JAX solver) vs C MuJoCo (float64): joint positions over 100 steps of contact-rich motion.
QPOS_TOL_M = 1.5e-3


@pytest.fixture(scope="module")
def seated():
    """Two perturbed worlds whose palm controller (ground-truth goal) lowers the socket onto the bolt."""
    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02]], [0.2, -0.1], [[0.03, 0.0], [0.0, 0.0]])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    # palm goal that puts the socket tip 3 mm below the seated target (pressing it onto the plate)
    palm = np.asarray(worlds.data.site_xpos[:, model.site("right_palm").id])
    tip = np.asarray(sim.socket_position(model, worlds.data))
    target = np.asarray(sim.seated_socket_target(model, worlds.data)) - np.array([0.0, 0.0, 0.003])
    goals = jnp.asarray((palm + target - tip)[:, None, :])
    ctrl = PotentialController.create(model, ["right_palm"], side="right")
    state = jax.vmap(ctrl.init_state)(goals, jax.random.split(jax.random.PRNGKey(0), 2))
    out = sim.rollout(mjx_model, worlds, N_STEPS, controller=ctrl, controller_state=state, control_every=CONTROL_EVERY)
    return model, mjx_model, worlds, ctrl, state, out


def test_socket_seats_over_bolt_with_contacts(seated):
    model, _, _, _, _, (final, _, traj) = seated
    err = np.asarray(sim.socket_error(model, final.data))
    assert np.all(err < 0.003), err  # seated: tip on the bolt axis (1 mm clearance) on the plate
    # the socket really pushed against something: the wrist force changed from the hanging-load value
    fz = np.asarray(traj.wrist_force_body[:, :, 0, 2])
    assert np.all(np.abs(fz[:, -1] - fz[:, 0]) > 0.5)


def test_mjx_matches_c_mujoco_replaying_the_controls(seated):
    model, _, worlds, _, _, (_, _, traj) = seated
    for i in range(2):
        m, d = sim.to_mujoco_data(model, worlds, i)
        ref = []
        for t in range(100):
            d.ctrl[:] = np.asarray(traj.ctrl[i, t])
            mujoco.mj_step(m, d)
            ref.append(d.qpos.copy())
        ref = np.array(ref)
        got = np.asarray(traj.qpos[i, :100])
        positions = np.r_[0:3, 18:21]  # right-hand slides and the ratchet's position
        assert np.abs(got[:, positions] - ref[:, positions]).max() < QPOS_TOL_M


def test_batch_rollout_equals_each_world_alone(seated):
    # Each world rolled out in a batch made only of copies of itself (same compiled function) must give
    # the same trajectory as in the mixed batch: worlds do not interact through vmap.
    _, mjx_model, worlds, ctrl, state, (final, _, traj) = seated
    for i in range(2):
        pick = jnp.array([i, i])
        alone_w = jax.tree_util.tree_map(lambda x: x[pick], worlds)
        alone_s = jax.tree_util.tree_map(lambda x: x[pick], state)
        f, _, tr = sim.rollout(mjx_model, alone_w, N_STEPS, controller=ctrl, controller_state=alone_s,
                               control_every=CONTROL_EVERY)
        np.testing.assert_allclose(np.asarray(tr.qpos[0]), np.asarray(traj.qpos[i]), atol=1e-5)
        np.testing.assert_allclose(np.asarray(f.data.qpos[1]), np.asarray(final.data.qpos[i]), atol=1e-5)


def test_force_feature_samples_10hz_over_1s():
    dt = 0.005
    t = np.arange(400) * dt
    hist = np.stack([t, 2 * t, np.ones_like(t)], -1)[None]  # (1, T, 3)
    force, valid = sim.force_feature(jnp.asarray(hist), dt)
    # samples at steps 399, 379, ..., 219 (every 0.1 s): mean time = t[309]
    expect = np.array([t[309], 2 * t[309], 1.0])
    np.testing.assert_allclose(np.asarray(force[0]), expect, rtol=1e-5)
    assert bool(valid)
    _, short_valid = sim.force_feature(jnp.asarray(hist[:, :100]), dt)
    assert not bool(short_valid)
