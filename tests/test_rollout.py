"""MJX rollouts: agreement with C MuJoCo (socket-bolt contacts; every scene open loop), batch == per-world, wrist
force and its feature."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.actions.controllers import PotentialController, hand_ctrl
from atgjax.sim.scenes import DIMENSIONS, HAND_HOME_M
from atgjax.studies.socket_config import default_config

# Same controller, batch size (3 worlds) and step counts as tests/test_controllers.py: one compile serves both files.
N_STEPS, CONTROL_EVERY = 300, 10
# MJX (float32, JAX solver) vs C MuJoCo (float64) replaying the same controls, every one of the N_STEPS steps of
# contact-rich motion (the socket lowered over the bolt), per world. Measured 2026-12-19 (CPU, 3 worlds): socket tip
# 0.61 / 0.54 / 0.47 mm apart at most (a transient at step 2, where MJX's weld rows settle the held ratchet
# differently from C MuJoCo's; < 0.2 mm after step 200), hand slides + ratchet position 0.58 mm, ratchet orientation
# 2.9e-3 rad, hand hinges 9.2e-5 rad. The tolerances keep a ~1.3-1.7x margin and stay below the 1 mm radial
# clearance of the seated socket over the bolt: a deviation of the clearance's size would change whether it seats.
TIP_TOL_M = 0.8e-3
QPOS_TOL_M = 0.8e-3  # hand slides and the ratchet's position, metres
ORIENT_TOL_RAD = 5e-3  # ratchet orientation; x the 0.138 m ratchet origin -> socket tip lever arm: 0.69 mm at the tip
HINGE_TOL_RAD = 5e-4  # hand hinges (measured 9.2e-5)
# Open loop, every scene: SCENE_STEPS steps from a C state settled for SETTLE_STEPS (objects resting on their
# contacts), both hands driven to new targets. Every qpos entry (slides / free positions metres, hinges radians,
# quaternion components) within SCENE_QPOS_TOL (measured 2026-12-17: ratchet_task 2.1e-5, drill 8e-8), or
# WELD_QPOS_TOL in a scene with a weld active at the start (socket_placement, measured 1.4e-3 on the welded
# ratchet's quaternion): that gap is not float32 (the same with MJX in float64 and with 100 solver iterations,
# and 1e-17 in float64 with the weld off), but MJX 3.17's weld rows against C MuJoCo 4.0.1's.
SETTLE_STEPS, SCENE_STEPS = 100, 20
SCENE_QPOS_TOL = 1e-4
WELD_QPOS_TOL = 3e-3
# The study's success: the socket tip within metric.seated_tol_m of its seated target.
SEATED_TOL_M = default_config()["metric"]["seated_tol_m"]
# Static hanging load (N) against m·g from the C model's masses, after 2 s at rest.
FORCE_TOL_N = 1e-3


def _seated_perturbations():
    return sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02], [-0.02, 0.0]], [0.2, -0.1, 0.0],
                                   [[0.03, 0.0], [0.0, 0.0], [0.0, -0.03]])


@pytest.fixture(scope="module")
def seated():
    """Three perturbed worlds whose palm controller (ground-truth goal) lowers the socket onto the bolt."""
    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    worlds = sim.make_worlds(model, _seated_perturbations(), mjx_model=mjx_model)
    # palm goal that puts the socket tip 3 mm below the seated target (pressing it onto the plate)
    palm = np.asarray(worlds.data.site_xpos[:, model.site("right_palm").id])
    tip = np.asarray(sim.socket_position(model, worlds.data))
    target = np.asarray(sim.seated_socket_target(model, worlds.data)) - np.array([0.0, 0.0, 0.003])
    goals = jnp.asarray((palm + target - tip)[:, None, :])
    ctrl = PotentialController.create(model, ["right_palm"], side="right")
    state = jax.vmap(ctrl.init_state)(goals, jax.random.split(jax.random.PRNGKey(0), 3))
    out = sim.rollout(mjx_model, worlds, N_STEPS, controller=ctrl, controller_state=state, control_every=CONTROL_EVERY)
    return model, mjx_model, worlds, ctrl, state, out


@pytest.mark.slow
def test_socket_seats_over_bolt_with_contacts(seated):
    model, _, _, _, _, (final, _, traj) = seated
    err = np.asarray(sim.socket_error(model, final.data))
    # seated as the study counts it (metric.seated_tol_m, 2 mm: tip on the bolt axis within its 1 mm clearance, on
    # the plate); measured 1.14-1.17 mm
    assert np.all(err <= SEATED_TOL_M), err
    assert np.all(np.asarray(sim.is_seated(model, final.data, SEATED_TOL_M)))
    # the socket really pushed against something: the wrist force changed from the hanging-load value
    fz = np.asarray(traj.wrist_force_body[:, :, 0, 2])
    assert np.all(np.abs(fz[:, -1] - fz[:, 0]) > 0.5)


@pytest.mark.slow
def test_mjx_matches_c_mujoco_replaying_the_controls(seated):
    model, _, worlds, _, _, (_, _, traj) = seated
    assert traj.qpos.shape[1] == N_STEPS
    lever_m = np.linalg.norm(DIMENSIONS["socket_tip_in_ratchet"])  # ratchet origin -> socket tip
    assert TIP_TOL_M < DIMENSIONS["socket_radial_clearance"]
    assert ORIENT_TOL_RAD * lever_m < DIMENSIONS["socket_radial_clearance"]
    free = model.jnt_qposadr[model.joint("ratchet_free").id]
    positions = np.r_[0:3, free : free + 3]  # right-hand slides and the ratchet's position (metres)
    hinges = np.r_[3:9]  # right-hand rx, ry, rz and fingers (radians)
    tip_site = model.site("socket_tip").id
    for i in range(worlds.n_worlds):
        m, d = sim.to_mujoco_data(model, worlds, i)
        ref = []
        for t in range(N_STEPS):
            d.ctrl[:] = np.asarray(traj.ctrl[i, t])
            mujoco.mj_step(m, d)
            ref.append(d.qpos.copy())
        ref = np.array(ref)
        got = np.asarray(traj.qpos[i], np.float64)
        assert np.abs(got[:, positions] - ref[:, positions]).max() < QPOS_TOL_M, i
        assert np.abs(got[:, hinges] - ref[:, hinges]).max() < HINGE_TOL_RAD, i
        angle = _quat_angle(got[:, free + 3 : free + 7], ref[:, free + 3 : free + 7])
        assert angle.max() < ORIENT_TOL_RAD, (i, angle.max())
        tip_gap = np.linalg.norm(_site_positions(m, got, tip_site) - _site_positions(m, ref, tip_site), axis=1)
        assert tip_gap.max() < TIP_TOL_M, (i, tip_gap.max(), int(tip_gap.argmax()))
        assert np.abs(ref[-1, positions] - ref[0, positions]).max() > 0.01  # the hand really moved (cm)


def _quat_angle(q1, q2):
    """(T,) rotation angle (rad) between unit quaternions (T, 4) (q and −q are the same rotation)."""
    dot = np.abs(np.sum(q1 * q2, -1)) / (np.linalg.norm(q1, axis=-1) * np.linalg.norm(q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _site_positions(model, qpos, site):
    """(T, 3) world position of `site` for each row of qpos (T, nq), by C MuJoCo's forward kinematics (float64)."""
    d = mujoco.MjData(model)
    out = []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out.append(d.site_xpos[site].copy())
    return np.array(out)


@pytest.mark.slow
def test_batch_rollout_equals_each_world_alone(seated):
    # A world rolled out in a batch made only of copies of itself (same compiled function), and a world on its own
    # (B = 1, one world per rollout call: a program of its own), must give the same trajectory as in the mixed
    # batch: worlds do not interact through vmap. Any coupling through vmap would show in either world, so one
    # world per check (two different ones) proves what all three did, in 2 rollouts of 300 steps instead of 6.
    _, mjx_model, worlds, ctrl, state, (final, _, traj) = seated
    i = 1  # copies of world 1
    pick = np.array([i] * worlds.n_worlds)
    alone_w = jax.tree_util.tree_map(lambda x: x[pick], worlds)
    alone_s = jax.tree_util.tree_map(lambda x: x[pick], state)
    f, _, tr = sim.rollout(mjx_model, alone_w, N_STEPS, controller=ctrl, controller_state=alone_s,
                           control_every=CONTROL_EVERY)
    for k in range(worlds.n_worlds):
        np.testing.assert_allclose(np.asarray(tr.qpos[k]), np.asarray(traj.qpos[i]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(f.data.qpos[1]), np.asarray(final.data.qpos[i]), atol=1e-5)
    i = 2  # world 2 alone
    one_s = jax.tree_util.tree_map(lambda x: x[i : i + 1], state)
    f1, s1, tr1 = sim.rollout(mjx_model, worlds.world(i), N_STEPS, controller=ctrl, controller_state=one_s,
                              control_every=CONTROL_EVERY)
    assert tr1.qpos.shape == (1,) + traj.qpos.shape[1:]
    np.testing.assert_allclose(np.asarray(tr1.qpos[0]), np.asarray(traj.qpos[i]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(tr1.ctrl[0]), np.asarray(traj.ctrl[i]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(f1.data.qpos[0]), np.asarray(final.data.qpos[i]), atol=1e-5)


def _both_hands_moved(model, ctrl):
    """Targets that move both hands a few cm, turn them ~0.1-0.2 rad and half close their fingers."""
    ctrl = hand_ctrl(model, ctrl, "right", np.array(HAND_HOME_M["right"]) + [0.03, -0.02, 0.02], [0.1, -0.1, 0.2],
                     [0.5, 0.5, 0.5])
    ctrl = hand_ctrl(model, ctrl, "left", np.array(HAND_HOME_M["left"]) + [0.02, 0.02, -0.03], [-0.1, 0.1, -0.2],
                     [0.3, 0.3, 0.3])
    return np.asarray(ctrl, np.float64)


@pytest.mark.slow
@pytest.mark.parametrize("name", sim.SCENES)
def test_open_loop_mjx_matches_c_mujoco_on_every_scene(name):
    model = sim.build_model(name)
    # Sensors do not feed back into the dynamics; off, the MJX step compiles in about half the time.
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
    d = mujoco.MjData(model)
    mujoco.mj_step(model, d, SETTLE_STEPS)  # objects come to rest on their contacts (a drill just touching the
    # table at the start falls one step in MJX, float32 distances, but not in C: g·dt² = 0.25 mm apart)
    d.ctrl[:] = _both_hands_moved(model, d.ctrl)
    mjx_model = mjx.put_model(model)

    def mjx_step(data):
        with jax.numpy_rank_promotion("allow"):  # MJX internals broadcast implicitly
            return mjx.step(mjx_model, data)

    step = jax.jit(mjx_step)  # the model closed over: compiles faster than as an argument
    data = mjx.put_data(model, d)
    got, ref = [], []
    for _ in range(SCENE_STEPS):
        data = step(data)
        got.append(np.asarray(data.qpos))
        mujoco.mj_step(model, d)
        ref.append(d.qpos.copy())
    got, ref = np.array(got), np.array(ref)
    assert np.abs(ref[-1] - ref[0]).max() > 0.01  # something moved (the hands)
    tol = WELD_QPOS_TOL if np.any(model.eq_active0) else SCENE_QPOS_TOL
    assert np.abs(got - ref).max() < tol, np.abs(got - ref).max(0)


def test_wrist_force_is_the_static_hanging_load_in_the_body_frame():
    # The hand turned three ways (so the sensor's site frame differs from the body frame), the ratchet welded at its
    # in-hand pose; after 2 s at rest the right wrist carries the palm subtree (palm + fingers) and the ratchet:
    # f_world = +(m_palm_subtree + m_ratchet)·|g| ẑ, i.e. R_torsoᵀ f_world in the body frame (site `body` is on the
    # torso, unrotated), with R_torso the torso body's xmat; the left wrist carries its palm subtree only.
    model = sim.build_model("socket_placement")
    hand_q = np.zeros((3, 2, 6), np.float32)
    # (rx, ry, rz) radians; |ry| <= 0.2 keeps the socket above the bolt (no contact)
    hand_q[:, 0, 3:] = [[0.3, -0.2, 0.5], [-0.25, 0.15, -1.0], [0.1, -0.1, 1.4]]
    hand_q[:, 1, 3:] = [[0.2, 0.1, -0.4], [-0.1, -0.2, 0.7], [-0.3, -0.1, 1.2]]
    pert = sim.Perturbation.create(np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)), hand_q=hand_q)
    worlds = sim.make_worlds(model, pert)
    mjx_model = mjx.put_model(model)
    g = np.linalg.norm(model.opt.gravity)
    load = {"right": model.body_subtreemass[model.body("right_palm").id] + model.body_mass[model.body("ratchet").id],
            "left": model.body_subtreemass[model.body("left_palm").id]}
    for i in range(3):
        m, d = sim.to_mujoco_data(model, worlds, i)
        mujoco.mj_step(m, d, 400)
        assert np.abs(d.qvel).max() < 1e-6  # at rest
        r_torso = d.xmat[m.body("torso").id].reshape(3, 3)
        for side in ("right", "left"):
            site_rot = d.site_xmat[m.site(f"{side}_wrist").id].reshape(3, 3)
            assert np.abs(site_rot - np.eye(3)).max() > 0.1  # the sensor frame really is turned
            expect = r_torso.T @ np.array([0.0, 0.0, load[side] * g])
            got = np.asarray(sim.wrist_force_body(mjx_model, mjx.put_data(m, d), side))
            np.testing.assert_allclose(got, expect, atol=FORCE_TOL_N)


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
