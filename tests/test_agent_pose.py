"""Full frame goals on the agent loop (`atgjax.agent`): the hand's rotation along a screw path, grip changes with the
grasp weld, and translation-only steps exactly as before.

One small MJX program: scene "ratchet_task", three worlds run as one `run_batch` of four agent steps under three
hand-built ATGs (node 0 observed → a chain of a_RP edges → goal). The body observes a fixed feature cluster plus the
robot frames read from the simulator (no rendering: what is tested is the execution). Expected values come from
independent constructions: NumPy rotations and C MuJoCo forward kinematics of the recorded joint positions.
The loop's decisions on translation-only tasks are also checked against hand-computed values in
tests/test_agent.py (a point-mass body).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from flax import struct

from atgjax.actions import REF_BODY, REF_END_EFFECTOR, RobotProprio, as_arrays
from atgjax.actions.translation import frame_command
from atgjax.agent import AgentConfig, HandBody, make_task, run_batch, stack_tasks
from atgjax.agent.hand import arm_plan, finger_targets, hand_kinematics
from atgjax.aspects import AspectBank
from atgjax.geometry import se3
from atgjax.graph import ATG
from atgjax.perception import Observation, PerceptionConfig, observation_aspects
from atgjax.sim import build_model, robot_frames
from atgjax.sim.sensors import FRAME_INDEX, HAND_FRAMES, frame_site_ids
from atgjax.sim.worlds import Perturbation, make_worlds

MOVE_STEPS, SUBSTEPS = 60, 5  # 5 path segments of 10 physics steps (50 ms), then 10 steps holding the goal
THETA = np.deg2rad(30.0)  # the turn: 30° about the palm's z axis through a point 0.13 m ahead (palm x)
AHEAD = np.array([0.13, 0.0, 0.0])
SHIFT = np.array([0.03, -0.02, 0.01], np.float32)  # the translation-only a_RP (body frame)
RISE_M = 0.03  # the palm's rise: lifting the grasped ratchet (body frame), and in the release a_RP (its own z)
FEATURES = np.array([[0.6, 0.1, 0.76], [0.62, 0.1, 0.76], [0.6, 0.12, 0.77]], np.float32)  # a fixed cluster
PALM = FRAME_INDEX["right_palm"]
TIPS = [FRAME_INDEX[n] for n in HAND_FRAMES["right"][1:]]
HAND_JOINTS = ("rh_x", "rh_y", "rh_z", "rh_rx", "rh_ry", "rh_rz", "rh_index", "rh_middle", "rh_thumb")
# world 1: the palm body 6 / -3 / +2 mm off the ratchet's nominal grasp (grip + 18 mm) and turned 0.08 rad, so the
# welded pose differs from the scene's default relpose; worlds 0 and 2: the free hand at home
GRASP_HAND_Q = (0.5 + 0.006 - 0.45, -0.2 - 0.003 + 0.15, 0.802 + 0.018 + 0.002 - 0.90, 0.0, 0.0, 0.08)


@struct.dataclass
class FrameBody(HandBody):
    """`HandBody` observing one fixed feature cluster and the robot frames of the simulated world."""

    def observe(self, world, k):
        pos, rot = robot_frames(self.mjx_model, world.data)
        r = pos.shape[0]
        return Observation(
            feature_ids=jnp.asarray([[[1, -1, -1], [2, -1, -1], [3, -1, -1]]], jnp.int32),
            feature_level=jnp.full((1, 3), 5, jnp.int32), feature_response=jnp.ones((1, 3)),
            feature_xyz=jnp.asarray(FEATURES)[None], feature_uv=jnp.zeros((1, 3, 2)),
            feature_valid=jnp.ones((1, 3), bool), cluster_valid=jnp.ones((1,), bool), frame_pos=pos, frame_rot=rot,
            holding=jnp.zeros((r,), bool).at[PALM].set(self.holding(world)), force=jnp.zeros(3),
            force_valid=jnp.asarray(False), cam_pos=jnp.zeros(3), cam_rot=jnp.eye(3))


def _rz(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _tip_offsets(model, angle_from, angle_to):
    """(3, 3) each fingertip's motion from finger angle `angle_from` to `angle_to`, in its own frame before (the
    end-effector reference of a demonstrated "close / open fingers" a_RP), from C MuJoCo kinematics."""
    d = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(n).id] for n in HAND_JOINTS[6:]]
    sites = frame_site_ids(model, HAND_FRAMES["right"][1:])
    d.qpos[adr] = angle_from
    mujoco.mj_kinematics(model, d)
    p0, r0 = d.site_xpos[sites].copy(), d.site_xmat[sites].reshape(-1, 3, 3).copy()
    d.qpos[adr] = angle_to
    mujoco.mj_kinematics(model, d)
    return np.einsum("kji,kj->ki", r0, d.site_xpos[sites] - p0)


def _actions(model):
    yaw = [[np.cos(THETA / 2), 0.0, 0.0, np.sin(THETA / 2)]]
    turn = RobotProprio.create([PALM], (AHEAD - _rz(THETA) @ AHEAD)[None], offset_quat=yaw, reference=REF_END_EFFECTOR)
    close = RobotProprio.create([PALM] + TIPS, np.concatenate([np.zeros((1, 3)), _tip_offsets(model, 0.0, 1.2)]),
                                reference=REF_END_EFFECTOR)
    # open and rise 3 cm (the demonstrations' release): the fingers must clear the handle before the palm leaves
    release = RobotProprio.create([PALM] + TIPS, np.concatenate([[[0.0, 0.0, RISE_M]], _tip_offsets(model, 1.2, 0.0)]),
                                  reference=REF_END_EFFECTOR)
    shift = RobotProprio.create([PALM], SHIFT[None], reference=REF_BODY)
    lift = RobotProprio.create([PALM], [[0.0, 0.0, RISE_M]], reference=REF_BODY)
    return turn, close, release, shift, lift


@pytest.fixture(scope="module")
def model():
    return build_model("ratchet_task")


@pytest.fixture(scope="module")
def episode(model):
    """Worlds 0 (turn), 1 (close on the ratchet in its holder, lift it, open and rise), 2 (translation) after 4
    agent steps, and the per-step record (probe: the simulator state before each step's action)."""
    from mujoco import mjx

    mm = mjx.put_model(model)
    body = FrameBody.create(model, mm, None, jax.random.PRNGKey(0), pcfg=PerceptionConfig(max_clusters=1),
                            move_steps=MOVE_STEPS, settle_rollouts=0, substeps=SUBSTEPS, grip_site="ratchet_grip")
    hand_q = np.zeros((3, 2, 6), np.float32)
    hand_q[1, 0] = GRASP_HAND_Q
    worlds = make_worlds(model, Perturbation.create(np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)), hand_q=hand_q),
                         mjx_model=mm)
    first = jax.tree_util.tree_map(lambda x: x[0], worlds)
    aspect = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], observation_aspects(body.observe(first, 0)))
    bank = AspectBank.from_stacked(jax.tree_util.tree_map(lambda x: x[None], aspect), 1,
                                   node_ids=np.array([0], np.int32))

    def task(edges):  # node 0 (the observed aspect) -> edges in a chain -> the goal
        g = ATG("pose")
        for i in range(4):
            g.add_node(aspect if i == 0 else None, name=f"x{i}")
        for i, a in enumerate(edges):
            g.add_edge(i, i + 1, a)
        return make_task(g.freeze(4, 3), len(edges), bank)

    turn, close, release, shift, lift = _actions(model)
    tasks = stack_tasks([task([turn]), task([close, lift, release]), task([shift])])
    palm_site = body.hand.palm_site

    def probe(w):
        d = w.data
        return {"qpos": d.qpos, "ctrl": d.ctrl, "eq_data": w.eq_data, "eq_active": d.eq_active, "xpos": d.xpos,
                "palm": d.site_xpos[palm_site], "palm_rot": d.site_xmat[palm_site]}

    fn = jax.jit(lambda ws, ts, b: run_batch(ws, ts, b, AgentConfig(), 4, probe=probe))
    out_w, _, info = fn(worlds, tasks, body)
    return jax.tree_util.tree_map(np.asarray, (out_w, info))


def _palm_fk(model, hand_q):
    """World pose of the right palm frame with the hand's 9 joints at `hand_q` (C MuJoCo kinematics)."""
    d = mujoco.MjData(model)
    d.qpos[[model.jnt_qposadr[model.joint(n).id] for n in HAND_JOINTS]] = hand_q
    mujoco.mj_kinematics(model, d)
    s = model.site("right_palm").id
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy()


def _angle_deg(rot):
    return np.degrees(np.arccos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)))


# ---------------------------------------------------------------------------------- pure pieces, no physics


def test_se3_rotations_and_screws_against_numpy():
    rng = np.random.default_rng(0)
    for _ in range(4):
        a = rng.uniform(-1.2, 1.2, 3)
        expected = _rx(a[0]) @ _ry(a[1]) @ _rz(a[2])  # the palm hinges' order R = Rx·Ry·Rz
        np.testing.assert_allclose(np.asarray(se3.euler_xyz_to_mat(jnp.asarray(a))), expected, atol=1e-6)
        np.testing.assert_allclose(np.asarray(se3.mat_to_euler_xyz(jnp.asarray(expected, jnp.float32))), a, atol=1e-5)
        twist = rng.normal(size=6) * np.r_[0.1, 0.1, 0.1, 0.8, 0.8, 0.8]
        rot, pos = se3.se3_exp(jnp.asarray(twist, jnp.float32))
        np.testing.assert_allclose(np.asarray(se3.se3_log(rot, pos)), twist, atol=2e-5)
    # a rotation by 30° about the vertical axis through c: every screw point turns the origin about c (radius |c|)
    c = np.array([0.1, 0.05, 0.0])
    rot = _rz(THETA)
    twist = se3.se3_log(jnp.asarray(rot, jnp.float32), jnp.asarray(c - rot @ c, jnp.float32))
    for s in (0.25, 0.5, 1.0):
        r_s, p_s = (np.asarray(x) for x in se3.se3_exp(s * twist))
        np.testing.assert_allclose(r_s, _rz(s * THETA), atol=1e-6)
        np.testing.assert_allclose(p_s, c - _rz(s * THETA) @ c, atol=1e-7)  # image of the origin, on the circle
    assert float(se3.quat_angle(se3.rotvec_to_quat(jnp.zeros(3)))) == 0.0
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda w: se3.se3_exp(jnp.concatenate([jnp.ones(3), w]))[1].sum())(
        jnp.zeros(3)))))


def test_arm_plan_jumps_for_a_translation_and_follows_the_screw_for_a_turn(model):
    kin = hand_kinematics(model)
    act = np.asarray(kin.act[:6])
    ctrl = np.zeros(model.nu, np.float32)
    ctrl[act] = [0.01, -0.02, 0.03, 0.0, 0.0, 0.2]
    ident = jnp.asarray([1.0, 0.0, 0.0, 0.0])
    rows, rotated = arm_plan(kin, jnp.asarray(ctrl), jnp.asarray(SHIFT), ident, jnp.zeros(3), SUBSTEPS, MOVE_STEPS)
    expected = ctrl[act].copy()
    expected[:3] += SHIFT  # exactly what a translating body commands: slide targets += move, hinges kept
    assert not bool(rotated)
    np.testing.assert_array_equal(np.asarray(rows), np.broadcast_to(expected, (MOVE_STEPS, 6)))
    # a 30° turn about the vertical axis through c: the hand body's target origin ends at c + Rz (p - c), yaw + 30°
    home = np.asarray(kin.home)
    p = home + ctrl[act][:3]
    c = p + np.array([0.1, 0.05, 0.0])
    turn = jnp.asarray([np.cos(THETA / 2), 0.0, 0.0, np.sin(THETA / 2)], jnp.float32)
    pivot = jnp.asarray(c, jnp.float32)
    rows, rotated = arm_plan(kin, jnp.asarray(ctrl), jnp.zeros(3), turn, pivot, SUBSTEPS, MOVE_STEPS)
    rows = np.asarray(rows)
    seg = MOVE_STEPS // (SUBSTEPS + 1)
    assert bool(rotated)
    np.testing.assert_allclose(rows[-1, :3], c + _rz(THETA) @ (p - c) - home, atol=1e-6)
    np.testing.assert_allclose(rows[-1, 3:], [0.0, 0.0, 0.2 + THETA], atol=1e-6)
    # the row ending segment k is knot k (on the circle) plus its segment's velocity lead (kv / kp) x step / time
    knots = [c + _rz(THETA * k / SUBSTEPS) @ (p - c) - home for k in range(SUBSTEPS + 1)]
    tau = np.asarray(kin.lead_s)[:3] / (seg * float(kin.dt))
    for k in range(1, SUBSTEPS + 1):
        np.testing.assert_allclose(rows[k * seg - 1, :3], knots[k] + tau * (knots[k] - knots[k - 1]), atol=2e-6)
    np.testing.assert_allclose(rows[SUBSTEPS * seg:, :3], np.broadcast_to(knots[-1], (seg, 3)), atol=1e-6)  # hold


def test_finger_targets_close_past_half_and_keep_fingers_without_goals(model):
    kin = hand_kinematics(model)
    d = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(n).id] for n in HAND_JOINTS[6:]]
    sites = frame_site_ids(model, HAND_FRAMES["right"][1:])
    palm = model.site("right_palm").bodyid[0]

    def tips_at(angle):  # fingertip positions (3, 3) in the palm body's frame at one finger angle
        d.qpos[adr] = angle
        mujoco.mj_kinematics(model, d)
        return (d.site_xpos[sites] - d.xpos[palm]) @ d.xmat[palm].reshape(3, 3)

    keep = jnp.asarray([0.3, 0.3, 0.3])
    for angle, expected in ((1.2, 1.4), (0.9, 1.4), (0.5, 0.0), (0.0, 0.0)):  # closed iff past 0.7 rad
        out = finger_targets(kin, keep, jnp.asarray(tips_at(angle), jnp.float32), jnp.ones(3, bool))
        np.testing.assert_allclose(np.asarray(out), expected, atol=1e-6)
    out = finger_targets(kin, keep, jnp.asarray(tips_at(1.2), jnp.float32), jnp.asarray([True, False, True]))
    np.testing.assert_allclose(np.asarray(out), [1.4, 0.3, 1.4], atol=1e-6)


def test_frame_command_turn_and_move_of_an_end_effector_a_rp(model):
    rot0 = _rz(0.4) @ _rx(0.1)  # the palm frame's current orientation
    p0 = np.array([0.5, -0.1, 0.9])
    frames = np.zeros((11, 3), np.float32)
    frames[PALM] = p0
    quats = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (11, 1))
    quats[PALM] = np.asarray(se3.mat_to_quat(jnp.asarray(rot0, jnp.float32)))
    turn = _actions(model)[0]
    fc = frame_command(as_arrays(turn), jnp.zeros((1, 3), jnp.int32), jnp.zeros((1, 3)), jnp.zeros((1,), bool),
                       jnp.asarray(frames), jnp.asarray(quats))
    assert bool(fc.ok)
    # in the palm's axes: rotate by Rz(30°) about the point 0.13 m ahead; in the world: R0 Rz R0ᵀ, R0 (d - Rz d)
    np.testing.assert_allclose(np.asarray(se3.quat_to_mat(fc.turn)), rot0 @ _rz(THETA) @ rot0.T, atol=1e-6)
    np.testing.assert_allclose(np.asarray(fc.move), rot0 @ (AHEAD - _rz(THETA) @ AHEAD), atol=1e-6)
    np.testing.assert_allclose(np.asarray(fc.pivot), p0, atol=1e-6)


# ----------------------------------------------------------------------------------- the MJX program


def test_turn_follows_the_screw_motion_and_stays_on_the_circle(model, episode):
    _, info = episode
    pr = info["probe"]
    assert info["edge"][:, 0].tolist() == [0, -1, -1, -1] and bool(info["rotated"][0, 0])
    assert info["turn_rad"][0, 0] == pytest.approx(THETA, abs=1e-5)
    p0, r0 = pr["palm"][0, 0], pr["palm_rot"][0, 0].reshape(3, 3)
    centre = p0 + r0 @ AHEAD
    goal_p, goal_r = p0 + r0 @ (AHEAD - _rz(THETA) @ AHEAD), r0 @ _rz(THETA)
    p1, r1 = pr["palm"][1, 0], pr["palm_rot"][1, 0].reshape(3, 3)
    assert np.linalg.norm(p1 - goal_p) <= 1e-3  # measured 0.22 mm
    assert _angle_deg(goal_r.T @ r1) <= 1.0  # measured 0.38°
    # the path, at each segment's end (C MuJoCo kinematics of the recorded joints): the palm on the circle about
    # the axis through the point ahead, and that point (where an engaged socket would be) kept still. A jump of the
    # targets instead swings the palm 4.8 mm off the circle and the point ahead 21 mm (C MuJoCo, same hand).
    yaw = []
    for q in info["hand_path"][0, 0]:
        p, r = _palm_fk(model, q)
        assert abs(np.linalg.norm(p - centre) - 0.13) <= 5e-4  # measured <= 0.11 mm
        assert abs((p - centre) @ r0[:, 2]) <= 5e-4
        assert np.linalg.norm(p + r @ AHEAD - centre) <= 1.5e-3
        yaw.append(np.degrees(np.arctan2((r0.T @ r)[1, 0], (r0.T @ r)[0, 0])))
    assert np.all(np.diff(yaw[:SUBSTEPS]) > 4.0) and yaw[SUBSTEPS - 1] == pytest.approx(30.0, abs=1.5)


def test_close_fingers_welds_at_the_pose_reached_lift_holds_and_open_releases(model, episode):
    from atgjax.sim.grasp import body_relpose

    out_w, info = episode
    pr = info["probe"]
    eq = model.equality("grasp").id
    fingers = [model.actuator(n).id for n in HAND_JOINTS[6:]]
    ratchet = model.body("ratchet").id
    assert info["edge"][:, 1].tolist() == [0, 1, 2, -1] and info["at_goal"][3, 1]
    assert not pr["eq_active"][0, 1, eq] and info["grasped"][:, 1].tolist() == [True, True, False, False]
    # after the close: weld active, fingers closed, the weld's relpose = the ratchet's pose in the palm body then
    # (C MuJoCo kinematics of that state, the demonstrator's `body_relpose`)
    assert pr["eq_active"][1, 1, eq]
    np.testing.assert_allclose(pr["ctrl"][1, 1, fingers], 1.4)
    d = mujoco.MjData(model)
    d.qpos[:] = pr["qpos"][1, 1]
    mujoco.mj_kinematics(model, d)
    rel_pos, rel_quat = body_relpose(model, d, "right_palm", "ratchet")
    np.testing.assert_allclose(pr["eq_data"][1, 1, eq, 3:6], rel_pos, atol=2e-5)
    assert abs(np.dot(pr["eq_data"][1, 1, eq, 6:10], rel_quat)) == pytest.approx(1.0, abs=1e-5)
    # ... not the scene's default relpose (0, 0, -18 mm): the closing fingers lift the handle into the palm
    assert np.linalg.norm(pr["eq_data"][1, 1, eq, 3:6] - model.eq_data[eq, 3:6]) > 0.005
    # the lift: the ratchet rises with the palm, held at the welded pose (within the weld's compliance)
    np.testing.assert_allclose(pr["xpos"][2, 1, ratchet] - pr["xpos"][1, 1, ratchet], [0.0, 0.0, RISE_M], atol=2e-3)
    d.qpos[:] = pr["qpos"][2, 1]
    mujoco.mj_kinematics(model, d)
    assert np.linalg.norm(body_relpose(model, d, "right_palm", "ratchet")[0] - rel_pos) <= 1e-3
    # after the open (and rise): released, fingers open, the palm 3 cm up; the ratchet fell back into the holder
    # (within 1 cm of its start; rising while the fingers are still under the handle throws it ~0.2 m, C MuJoCo)
    assert not pr["eq_active"][3, 1, eq] and not out_w.data.eq_active[1, eq]
    np.testing.assert_allclose(pr["ctrl"][3, 1, fingers], 0.0)
    np.testing.assert_allclose(pr["palm"][3, 1] - pr["palm"][2, 1], [0.0, 0.0, RISE_M], atol=2e-3)
    assert np.linalg.norm(out_w.data.xpos[1, ratchet] - pr["xpos"][0, 1, ratchet]) <= 0.01


def test_translation_only_step_is_exactly_the_translation(model, episode):
    _, info = episode
    pr = info["probe"]
    slides = [model.actuator(n).id for n in HAND_JOINTS[:3]]
    assert info["edge"][:, 2].tolist() == [0, -1, -1, -1] and info["kind"][:, 2].tolist() == [1, -1, -1, -1]
    assert not info["rotated"][0, 2] and info["turn_rad"][0, 2] == 0.0
    p0 = pr["palm"][0, 2]  # the body-frame offset, as goal - frame in float32: (p0 + offset) - p0
    np.testing.assert_array_equal(info["move"][0, 2], (p0 + SHIFT) - p0)
    # the actuator targets: slides += move exactly (as the translation-only body), nothing else changed
    np.testing.assert_array_equal(pr["ctrl"][1, 2, slides], pr["ctrl"][0, 2, slides] + info["move"][0, 2])
    others = np.setdiff1d(np.arange(model.nu), slides)
    np.testing.assert_array_equal(pr["ctrl"][1, 2, others], pr["ctrl"][0, 2, others])
    np.testing.assert_allclose(pr["palm"][1, 2] - pr["palm"][0, 2], SHIFT, atol=1e-4)
    np.testing.assert_allclose(pr["palm_rot"][1, 2], pr["palm_rot"][0, 2], atol=1e-5)
