"""Control-basis controllers: reach within 2 mm, φ decreasing without contacts, orientation goals, planner goals,
arm-then-hand order, search."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import actions as A
from atgjax import sim
from atgjax.actions.controllers import PHASE_ARM, PHASE_DONE, PHASE_HAND, PotentialController, tool_points_in_frame
from atgjax.geometry import se3

N_STEPS, CONTROL_EVERY = 300, 10  # as in tests/test_rollout.py (one compile for both, 3 worlds)
N_WORLDS = 3
REACH_TOL_M = 0.002
# φ may rise by actuator settling noise near the goal (a position-controlled hand re-targeted every 50 ms).
PHI_NOISE_M2 = 1e-7  # (0.3 mm)^2
ORIENT_TOL_RAD = 0.01  # an orientation goal reached: angle between the palm frame and its goal frame


@pytest.fixture(scope="module")
def scene():
    model = sim.build_model("socket_placement")
    return model, mjx.put_model(model)


def _kinematic_loop(model, mjx_model, ctrl_obj, state, n_ticks, data=None):
    """Apply the controller's targets as if the actuators were perfect (qpos = target): no dynamics, no contacts."""
    data = mjx.make_data(model) if data is None else data  # committed to the device, as the step's outputs are
    # commit the initial state too, or the second tick (fed the step's committed outputs) compiles again
    state = jax.device_put(state, jax.devices()[0])
    act_qadr = np.asarray(ctrl_obj.act_qadr)
    step = jax.jit(lambda d, s: ctrl_obj(mjx_model, d, s))
    states, qs = [], []
    for _ in range(n_ticks):
        ctrl, state = step(data, state)
        qpos = data.qpos.at[act_qadr].set(ctrl)
        data = data.replace(qpos=qpos, ctrl=ctrl)
        states.append(state)
        qs.append(np.asarray(qpos))
    return states, np.array(qs)


def _site_positions(model, qs, names):
    d = mujoco.MjData(model)
    ids = [model.site(n).id for n in names]
    out = []
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out.append(d.site_xpos[ids].copy())
    return np.array(out)


def _perturbed_starts(model, mjx_model, seed=6):
    """N_WORLDS worlds with different in-hand poses and, seeded, the right hand started away from home: slides
    ±3 cm in x, y and 0..3 cm up, hinges ±0.1 rad (qpos and actuator targets, so each hand starts at rest there; the
    welded ratchet at its in-hand pose), and a goal 4-7 cm from each start, not below it (no contacts)."""
    rng = np.random.default_rng(seed)
    hand_q = np.zeros((N_WORLDS, 2, 6), np.float32)
    hand_q[:, 0, 0:2] = rng.uniform(-0.03, 0.03, (N_WORLDS, 2))
    hand_q[:, 0, 2] = rng.uniform(0.0, 0.03, N_WORLDS)
    hand_q[:, 0, 3:6] = rng.uniform(-0.1, 0.1, (N_WORLDS, 3))
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02], [-0.02, 0.0]], [0.2, -0.1, 0.0],
                                   [[0.03, 0.0], [0.0, 0.0], [0.0, -0.03]], hand_q=hand_q)
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    direction = rng.normal(size=(N_WORLDS, 3))
    direction[:, 2] = np.abs(direction[:, 2])
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    start = np.asarray(sim.robot_frames(mjx_model, worlds.data)[0][:, sim.FRAME_INDEX["right_palm"]])
    goals = start + direction * rng.uniform(0.04, 0.07, (N_WORLDS, 1))
    return worlds, hand_q, jnp.asarray(goals[:, None, :], jnp.float32)


def test_palm_reaches_goal_from_perturbed_starts_and_phi_decreases(scene):
    model, mjx_model = scene
    worlds, hand_q, goals = _perturbed_starts(model, mjx_model)
    # the starts really differ: the hand joints at the perturbed pose, at rest (targets = positions)
    adr = [model.joint(j).qposadr[0] for j in sim.hand_joint_names("right")[:6]]
    act = [model.actuator(j).id for j in sim.hand_joint_names("right")[:6]]
    np.testing.assert_allclose(np.asarray(worlds.data.qpos[:, adr]), hand_q[:, 0], atol=1e-7)
    np.testing.assert_allclose(np.asarray(worlds.data.ctrl[:, act]), hand_q[:, 0], atol=1e-7)
    ctrl = PotentialController.create(model, ["right_palm"], side="right")
    state = jax.vmap(ctrl.init_state)(goals, jax.random.split(jax.random.PRNGKey(0), N_WORLDS))
    final, fstate, traj = sim.rollout(mjx_model, worlds, N_STEPS, controller=ctrl, controller_state=state,
                                      control_every=CONTROL_EVERY)
    pos, _ = sim.robot_frames(mjx_model, final.data)
    err = np.linalg.norm(np.asarray(pos[:, sim.FRAME_INDEX["right_palm"]]) - np.asarray(goals[:, 0]), axis=-1)
    assert np.all(err < REACH_TOL_M), err
    assert np.all(np.asarray(fstate.phase) == PHASE_DONE)
    for i in range(N_WORLDS):
        # φ_R = ‖palm − goal‖² (C kinematics, independent) at the start and at the end of every control tick
        ticks = np.asarray(traj.qpos[i, CONTROL_EVERY - 1 :: CONTROL_EVERY])
        qs = np.concatenate([np.asarray(worlds.data.qpos[i])[None], ticks])
        palm = _site_positions(model, qs, ["right_palm"])
        phi = np.sum(np.square(palm[:, 0] - np.asarray(goals[i, 0])), -1)
        assert phi[0] > 0.04**2 - 1e-9 and phi[-1] < REACH_TOL_M**2
        assert np.all(np.diff(phi) <= PHI_NOISE_M2), np.diff(phi).max()


def test_phi_v_moves_rigid_tool_features_to_goals(scene):
    model, mjx_model = scene
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    palm = model.site("right_palm").id
    features = np.stack([d.site("socket_tip").xpos, d.site("ratchet_head").xpos, d.site("ratchet_grip").xpos])
    offsets = tool_points_in_frame(jnp.asarray(d.site_xpos[palm]), jnp.asarray(d.site_xmat[palm].reshape(3, 3)),
                                   jnp.asarray(features))
    # goals: the features turned by 0.15 rad about z around the grip and shifted (needs slides and hinges)
    c, s = np.cos(0.15), np.sin(0.15)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    goals = (features - features[2]) @ rz.T + features[2] + np.array([0.03, 0.02, -0.04])
    ctrl = PotentialController.create(model, ["right_palm"] * 3, side="right", kind="v")
    state = ctrl.init_state(jnp.asarray(goals, jnp.float32), jax.random.PRNGKey(1), offsets=offsets)
    states, qs = _kinematic_loop(model, mjx_model, ctrl, state, 12)
    phi = np.array([float(s.phi) for s in states])  # φ at each tick, before its step
    assert np.all(np.diff(phi) <= 1e-9), phi
    d.qpos[:] = qs[-1]
    mujoco.mj_kinematics(model, d)
    final = np.stack([d.site("socket_tip").xpos, d.site("ratchet_head").xpos, d.site("ratchet_grip").xpos])
    # the ratchet is welded, so its sites follow the palm only through physics; compare via the palm-frame offsets
    moved = d.site_xpos[palm] + np.asarray(offsets) @ d.site_xmat[palm].reshape(3, 3).T
    assert np.linalg.norm(moved - goals, axis=-1).max() < REACH_TOL_M
    assert final.shape == (3, 3)


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle_between(rot_a, rot_b):
    """Angle (rad) of the rotation taking frame a to frame b, from the trace: cos θ = (tr(AᵀB) − 1) / 2."""
    return float(np.arccos(np.clip((np.trace(rot_a.T @ rot_b) - 1.0) / 2.0, -1.0, 1.0)))


def _palm_pose(model, q):
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    palm = model.site("right_palm").id
    return d.site_xpos[palm].copy(), d.site_xmat[palm].reshape(3, 3).copy()


@pytest.mark.slow
def test_palm_orientation_goal_is_reached_and_masked_by_default(scene):
    model, mjx_model = scene
    start_pos, start_rot = _palm_pose(model, model.qpos0)
    # goal: the palm frame turned 0.2 rad about world z, and moved 2 cm; its quaternion from the goal frame's xmat
    goal_rot = _rot_z(0.2) @ start_rot
    goal_quat = se3.mat_to_quat(jnp.asarray(goal_rot, jnp.float32))[None]
    goal_pos = jnp.asarray(start_pos + np.array([0.02, -0.01, 0.01]), jnp.float32)[None]
    ctrl = PotentialController.create(model, ["right_palm"], side="right")
    key = jax.random.PRNGKey(3)
    states, qs = _kinematic_loop(model, mjx_model, ctrl, ctrl.init_state(goal_pos, key, goal_quat=goal_quat), 8)
    pos, rot = _palm_pose(model, qs[-1])  # C kinematics: independent of the controller's MJX + quaternions
    assert _angle_between(goal_rot, rot) < ORIENT_TOL_RAD, _angle_between(goal_rot, rot)
    assert np.linalg.norm(pos - np.asarray(goal_pos[0])) < REACH_TOL_M
    assert int(states[-1].phase) == PHASE_DONE  # the convergence test includes the orientation
    phi = np.array([float(s.phi) for s in states])
    assert phi[0] > 0.009 and np.all(np.diff(phi) <= 1e-9), phi  # φ_R(0) ≥ sin²(0.1) = 0.00997 from the turn alone
    # masked off (orient_valid False) = no orientation goals: the same steps as the position-only controller,
    # which reaches the position but leaves the palm turned ~0.2 rad away from the goal orientation
    masked = ctrl.init_state(goal_pos, key, goal_quat=goal_quat, orient_valid=jnp.array([False]))
    _, qs_masked = _kinematic_loop(model, mjx_model, ctrl, masked, 8)
    _, qs_plain = _kinematic_loop(model, mjx_model, ctrl, ctrl.init_state(goal_pos, key), 8)
    np.testing.assert_allclose(qs_masked, qs_plain, atol=1e-6)
    pos, rot = _palm_pose(model, qs_plain[-1])
    assert np.linalg.norm(pos - np.asarray(goal_pos[0])) < REACH_TOL_M
    assert _angle_between(goal_rot, rot) > 0.15
    with pytest.raises(ValueError, match="goal_quat"):
        ctrl.init_state(goal_pos, key, goal_quat=jnp.ones((2, 4)))
    with pytest.raises(ValueError, match="orient_valid"):
        ctrl.init_state(goal_pos, key, orient_valid=jnp.array([True]))


def test_planner_goals_adapt_to_controller_goals(scene):
    model, mjx_model = scene
    # The observation's robot frames (world poses, quaternions from site_xmat) at the home pose.
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    sites = [model.site(n).id for n in sim.ROBOT_FRAMES]
    frame_pos = jnp.asarray(d.site_xpos[sites], jnp.float32)
    frame_quat = jax.vmap(se3.mat_to_quat)(jnp.asarray(d.site_xmat[sites].reshape(-1, 3, 3), jnp.float32))
    # a_RP in body axes: slot 0 the index tip up 1 cm; slot 1 the palm moved (2, 0, 1) cm, turned 0.2 rad about z
    turn = [np.cos(0.1), 0.0, 0.0, np.sin(0.1)]
    action = A.as_arrays(A.RobotProprio.create(
        [sim.FRAME_INDEX["right_index_tip"], sim.FRAME_INDEX["right_palm"]], [[0.0, 0.0, 0.01], [0.02, 0.0, 0.01]],
        offset_quat=[[1.0, 0.0, 0.0, 0.0], turn], reference=A.REF_BODY))
    no_features = (-jnp.ones((1, 3), jnp.int32), jnp.zeros((1, 3)), jnp.zeros((1,), bool))
    goals = A.action_goals(action, *no_features, frame_pos, frame_quat)  # what plan_step puts in PlanResult.goals
    two = PotentialController.create(model, ["right_palm", "right_thumb_tip"], side="right")
    got = two.plan_goals(goals)
    np.testing.assert_array_equal(np.asarray(got["valid"]), [True, False])  # no goal for the thumb tip
    np.testing.assert_array_equal(np.asarray(got["orient_valid"]), [True, False])
    np.testing.assert_allclose(np.asarray(got["goals"][0]), np.asarray(goals.pos[1]), atol=0)
    np.testing.assert_allclose(np.asarray(got["goals"][0]), d.site_xpos[sites[0]] + [0.02, 0.0, 0.01], atol=1e-6)
    np.testing.assert_allclose(np.asarray(got["goal_quat"][0]), np.asarray(goals.quat[1]), atol=0)
    vv = two.plan_goals(goals.replace(kind=jnp.asarray(A.KIND_VV, jnp.int32)))  # tool-feature goals: not φ_R
    assert not np.any(np.asarray(vv["valid"]))
    # end to end: the palm controller driven by the adapted goals reaches the a_RP goal pose
    palm = PotentialController.create(model, ["right_palm"], side="right")
    state = palm.init_state(key=jax.random.PRNGKey(3), **palm.plan_goals(goals))
    _, qs = _kinematic_loop(model, mjx_model, palm, state, 8)
    pos, rot = _palm_pose(model, qs[-1])
    goal_rot = _rot_z(0.2) @ d.site_xmat[sites[0]].reshape(3, 3)
    assert np.linalg.norm(pos - np.asarray(goals.pos[1])) < REACH_TOL_M
    assert _angle_between(goal_rot, rot) < ORIENT_TOL_RAD


def test_arm_then_hand_order(scene):
    model, mjx_model = scene
    d = mujoco.MjData(model)
    names = ["right_palm", "right_index_tip", "right_middle_tip", "right_thumb_tip"]
    # targets: the hand moved by (2, -1, 3) cm with the fingers closed to 0.6 rad (computed with C kinematics)
    q = np.zeros(model.nq)
    q[:7] = [0.02, -0.01, 0.03, 0, 0, 0, 0.6]
    q[7:9] = 0.6
    q[18:25] = d.qpos[18:25]
    goals = _site_positions(model, q[None], names)[0]
    ctrl = PotentialController.create(model, names, point_phase=[0, 1, 1, 1], side="right")
    state = ctrl.init_state(jnp.asarray(goals, jnp.float32), jax.random.PRNGKey(2))
    states, qs = _kinematic_loop(model, mjx_model, ctrl, state, 25)
    phases = np.array([int(s.phase) for s in states])
    first_hand = int(np.argmax(phases >= PHASE_HAND))
    assert phases[0] == PHASE_ARM and first_hand > 0 and phases[-1] == PHASE_DONE
    assert np.all(np.diff(phases) >= 0)
    finger_adr = [model.joint(j).qposadr[0] for j in ("rh_index", "rh_middle", "rh_thumb")]
    assert np.allclose(qs[:first_hand, finger_adr], 0.0)  # fingers wait for the arm to converge
    tips = _site_positions(model, qs[-1:], names)[0]
    assert np.linalg.norm(tips - goals, axis=-1).max() < REACH_TOL_M


def test_structural_search_noise_is_seeded(scene):
    # Through the same rollout program as the reach test above (same controller structure, batch size and step
    # counts: no compile of its own): the controller's first targets, traj.ctrl[:, 0], with the search noise.
    model, mjx_model = scene
    worlds, _, _ = _perturbed_starts(model, mjx_model)
    # all lanes are world 0; the goal 1 cm from its palm, so the first step is not clipped and shows the noise
    worlds = jax.tree_util.tree_map(lambda x: x[jnp.zeros(N_WORLDS, jnp.int32)], worlds)
    palm = np.asarray(sim.robot_frames(mjx_model, worlds.data)[0][:, sim.FRAME_INDEX["right_palm"]])
    # a host array like the reach test's goals (an uncommitted state: the same compiled program)
    goal = jnp.asarray(palm[:, None, :] + np.array([0.01, -0.005, 0.008]), jnp.float32)
    noisy = PotentialController.create(model, ["right_palm"], side="right", search_sigma_m=0.005)
    quiet = PotentialController.create(model, ["right_palm"], side="right", search_sigma_m=0.0)

    def first_ctrl(c, seeds):
        state = jax.vmap(c.init_state)(goal, jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
        _, _, traj = sim.rollout(mjx_model, worlds, N_STEPS, controller=c, controller_state=state,
                                 control_every=CONTROL_EVERY)
        return np.asarray(traj.ctrl[:, 0])

    a, c, _ = first_ctrl(noisy, (3, 4, 5))
    b, _, _ = first_ctrl(noisy, (3, 4, 5))
    z, _, _ = first_ctrl(quiet, (3, 3, 3))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4
    assert np.abs(a - z).max() > 1e-4
