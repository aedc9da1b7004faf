"""Control-basis controllers: reach within 2 mm, φ decreasing without contacts, arm-then-hand order, search."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.actions.controllers import PHASE_ARM, PHASE_DONE, PHASE_HAND, PotentialController, tool_points_in_frame

N_STEPS, CONTROL_EVERY = 300, 10  # as in tests/test_rollout.py (one compile for both)
REACH_TOL_M = 0.002
# φ may rise by actuator settling noise near the goal (a position-controlled hand re-targeted every 50 ms).
PHI_NOISE_M2 = 1e-7  # (0.3 mm)^2


@pytest.fixture(scope="module")
def scene():
    model = sim.build_model("socket_placement")
    return model, mjx.put_model(model)


def _kinematic_loop(model, mjx_model, ctrl_obj, state, n_ticks):
    """Apply the controller's targets as if the actuators were perfect (qpos = target): no dynamics, no contacts."""
    data = mjx.make_data(model)  # committed to the device, as the step's outputs are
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


def test_palm_reaches_goal_from_perturbed_starts_and_phi_decreases(scene):
    model, mjx_model = scene
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02]], [0.2, -0.1], [[0.03, 0.0], [0.0, 0.0]])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    # perturbed starts: different in-hand loads; goals 4-7 cm away, above the plate (no contacts)
    goals = jnp.array([[[0.50, -0.10, 0.88]], [[0.40, -0.20, 0.95]]])
    ctrl = PotentialController.create(model, ["right_palm"], side="right")
    state = jax.vmap(ctrl.init_state)(goals, jax.random.split(jax.random.PRNGKey(0), 2))
    final, fstate, traj = sim.rollout(mjx_model, worlds, N_STEPS, controller=ctrl, controller_state=state,
                                      control_every=CONTROL_EVERY)
    pos, _ = sim.robot_frames(mjx_model, final.data)
    err = np.linalg.norm(np.asarray(pos[:, sim.FRAME_INDEX["right_palm"]]) - np.asarray(goals[:, 0]), axis=-1)
    assert np.all(err < REACH_TOL_M), err
    assert np.all(np.asarray(fstate.phase) == PHASE_DONE)
    for i in range(2):
        palm = _site_positions(model, np.asarray(traj.qpos[i, CONTROL_EVERY - 1 :: CONTROL_EVERY]), ["right_palm"])
        phi = np.sum(np.square(palm[:, 0] - np.asarray(goals[i, 0])), -1)  # φ_R = ‖palm − goal‖², independent
        assert phi[0] > 1e-3 and phi[-1] < REACH_TOL_M**2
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
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02]], [0.2, -0.1], [[0.03, 0.0], [0.0, 0.0]])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    # both lanes are world 0; the goal 1 cm from its palm, so the first step is not clipped and shows the noise
    worlds = jax.tree_util.tree_map(lambda x: x[jnp.array([0, 0])], worlds)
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

    a, c = first_ctrl(noisy, (3, 4))
    b, _ = first_ctrl(noisy, (3, 4))
    z, _ = first_ctrl(quiet, (3, 3))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4
    assert np.abs(a - z).max() > 1e-4
