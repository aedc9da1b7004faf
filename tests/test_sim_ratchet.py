"""The ratchet task's tightenable bolt (atgjax.sim.ratchet, scene ratchet_task): the nut turns only when the seated
socket is turned clockwise, a counter-clockwise return leaves it (a ratchet), a pull along the handle slips the
socket off, MJX agrees with C MuJoCo on a turn, and the subtask predicates on hand-built states.

C MuJoCo drives the right hand with its position actuators (atgjax.sim.scenes.hand_joint_names; palm hinges
R = Rx·Ry·Rz, only rz used here), holding the ratchet by the `grasp` weld at its nominal in-hand pose.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.actions.controllers import hand_ctrl
from atgjax.sim import ratchet
from atgjax.sim.grasp import activate_weld
from atgjax.sim.scenes import DIMENSIONS, hand_joint_names

DEG = math.pi / 180.0
# socket tip in the palm frame at the nominal grasp (ratchet not turned in the hand)
TIP_IN_PALM = np.add(DIMENSIONS["grasp_nominal_pos_in_palm"], DIMENSIONS["socket_tip_in_ratchet"])
PRESS_M = 0.005  # palm target this far below the seated pose while turning (the socket pressed on the plate)
TURN_STEPS = 300  # physics steps (5 ms) per 45° turn: 1.5 s
# A nut left alone moves by at most this much (measured: < 0.15° above / beside / anticlockwise)
STILL_RAD = 1.0 * DEG
# 45° clockwise turn from three seated angles: the nut turns 45° less the catch (0-10°) and the grasp's compliance.
# Measured 2026-12-18 (C MuJoCo 4.0.1): 31-49° over 40 random seated yaws, presses 0-15 mm and offsets <= 0.8 mm.
TURN_RAD = -45.0 * DEG
# Counter-clockwise return stroke of the seated socket: the lugs retract (measured loss <= 0.3°).
RETURN_LOSS_RAD = 1.0 * DEG
# MJX (float32) vs C MuJoCo replaying the same 1 s 45° turn: bolt angle apart by at most this at every step
# (measured 2026-12-18 on the CPU: 0.06°, the nut at 38.2° in both; max_contact_points = 16, while at most 9
# contacts penetrate at once during a turn).
MJX_BOLT_TOL_RAD = 0.5 * DEG
MJX_MAX_CONTACT_POINTS = 16


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Scene:
    """ratchet_task in C MuJoCo with the ratchet welded in the right hand at its nominal pose."""

    def __init__(self):
        self.model = sim.build_model("ratchet_task")
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.joints = hand_joint_names("right")[:6]
        self.act = [self.model.actuator(j).id for j in self.joints]

    def site(self, name):
        return np.array(self.data.site_xpos[self.model.site(name).id])

    @property
    def seat(self):
        """Where a seated socket's tip is: on the bolt axis at the plate top (site bolt_base)."""
        return self.site("bolt_base")

    def hold(self, tip, yaw):
        """Hand and welded ratchet placed (joints and targets) so the socket tip is at `tip` (world), palm yaw `yaw`."""
        m, d = self.model, self.data
        palm = np.asarray(tip, float) - _rz(yaw) @ TIP_IN_PALM
        ctrl = np.asarray(hand_ctrl(m, d.ctrl, "right", palm, (0.0, 0.0, yaw)), np.float64)
        d.ctrl[:] = ctrl
        for j, a in zip(self.joints, self.act):
            d.qpos[m.joint(j).qposadr[0]] = ctrl[a]
        adr = m.joint("ratchet_free").qposadr[0]
        d.qpos[adr : adr + 3] = palm + _rz(yaw) @ np.asarray(DIMENSIONS["grasp_nominal_pos_in_palm"])
        d.qpos[adr + 3 : adr + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        activate_weld(m, d)
        self.step(100)

    def target(self):
        home = self.model.body("right_hand").pos
        return np.array(self.data.ctrl[self.act[:3]]) + home, float(self.data.ctrl[self.act[5]])

    def set_target(self, palm, yaw):
        self.data.ctrl[:] = np.asarray(hand_ctrl(self.model, self.data.ctrl, "right", palm, (0.0, 0.0, yaw)))

    def step(self, n):
        mujoco.mj_step(self.model, self.data, n)

    def move_tip(self, tip, steps=80, settle=100):
        """Targets interpolated to put the socket tip at `tip` (same yaw), then held."""
        p0, yaw = self.target()
        p1 = np.asarray(tip, float) - _rz(yaw) @ TIP_IN_PALM
        for i in range(1, steps + 1):
            self.set_target(p0 + (p1 - p0) * i / steps, yaw)
            self.step(1)
        self.step(settle)

    def seated(self, yaw):
        """Socket lowered onto the bolt from 30 mm above and pressed (PRESS_M)."""
        self.hold(self.seat + [0.0, 0.0, 0.03], yaw)
        self.move_tip(self.seat - [0.0, 0.0, PRESS_M])
        return self

    def turn(self, angle, axis_xy=None, steps=TURN_STEPS, settle=60, record=None):
        """Palm on a circle about `axis_xy` (default the bolt axis), yaw changing by `angle` (− = clockwise)."""
        axis_xy = self.seat[:2] if axis_xy is None else axis_xy
        palm, yaw = self.target()
        pos, yaws = ratchet.turn_waypoints(palm, yaw, axis_xy, angle, steps)
        for p, y in zip(pos, yaws):
            self.set_target(p, y)
            self.step(1)
            if record is not None:
                record.append(np.array(self.data.ctrl))
        self.step(settle)

    def status(self):
        return {k: np.asarray(v) for k, v in ratchet.subtask_status(self.model, self.data).items()}

    def ratchet_yaw(self):
        r = self.data.xmat[self.model.body("ratchet").id].reshape(3, 3)
        return math.atan2(r[1, 0], r[0, 0])


def test_nut_model_matches_documentation():
    model = sim.build_model("ratchet_task")
    nut = model.joint(ratchet.NUT_JOINT)
    assert nut.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(nut.axis, [0.0, 0.0, -1.0])  # + = clockwise seen from above
    assert model.body(model.jnt_bodyid[nut.id]).name == "bolt_nut"
    assert model.body("bolt_nut").parentid[0] == model.body("bolt_platform").id  # moves with the (mocap) platform
    dof = nut.dofadr[0]
    assert math.isclose(model.dof_frictionloss[dof], ratchet.NUT_BREAKAWAY_TORQUE_NM)
    assert math.isclose(model.dof_damping[dof], ratchet.NUT_DAMPING_NMS)
    base = model.site("bolt_base")
    np.testing.assert_allclose(model.body("bolt_nut").pos, base.pos, atol=1e-12)  # the nut sits on the bolt axis
    phases = []
    for k in range(ratchet.NUT_LUG_COUNT):
        body = model.body(f"bolt_lug{k}")
        azimuth = ratchet.NUT_LUG_AZIMUTH0_RAD + k * ratchet.NUT_LUG_AZIMUTH_STEP_RAD
        np.testing.assert_allclose(body.pos[:2], DIMENSIONS["nut_lug_circle_radius"]
                                   * np.array([math.cos(azimuth), math.sin(azimuth)]), atol=1e-6)
        phases.append(math.degrees(azimuth) % 60.0)
        slide = model.joint(f"bolt_lug{k}_slide")
        # the slide axis' top leans clockwise: along −(counter-clockwise tangent) by the tilt
        ccw = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
        assert math.isclose(float(slide.axis @ ccw), -math.sin(ratchet.NUT_LUG_TILT_RAD), abs_tol=1e-6)
        assert math.isclose(float(slide.axis[2]), math.cos(ratchet.NUT_LUG_TILT_RAD), abs_tol=1e-6)
        assert math.isclose(slide.stiffness[0], ratchet.NUT_LUG_SPRING_N_M)
        preload = slide.stiffness[0] * (model.qpos_spring[slide.qposadr[0]] - slide.range[1])
        assert math.isclose(preload, ratchet.NUT_LUG_PRELOAD_N, rel_tol=1e-9)
    assert np.allclose(np.diff(sorted(phases)), 10.0) and len(set(np.round(phases, 6))) == ratchet.NUT_LUG_COUNT
    # bit 4 is the ring's alone: nothing else is ever tested against the lugs or the plate box
    bit4 = [model.geom(i).name for i in range(model.ngeom) if model.geom_contype[i] & 4]
    assert sorted(bit4) == sorted(f"socket_ring{k}" for k in range(6))
    for name in ["plate_collide"] + [f"bolt_lug{k}" for k in range(ratchet.NUT_LUG_COUNT)]:
        assert model.geom(name).contype[0] == 0 and model.geom(name).conaffinity[0] == 4, name


@pytest.mark.parametrize("case", ["above", "hovering", "beside", "anticlockwise"])
def test_bolt_stays_when_the_socket_is_not_driving_it(case):
    scene = _Scene()
    if case == "above":  # socket 10 mm above the bolt top, turned about the bolt axis
        scene.hold(scene.site("bolt_top") + [0.0, 0.0, 0.01], -0.2)
        axis_xy, angle = None, TURN_RAD
    elif case == "hovering":  # around the bolt but held ~7 mm above the plate: the ring's end is above the lugs
        scene.hold(scene.seat + [0.0, 0.0, 0.03], -0.2)
        scene.move_tip(scene.seat + [0.0, 0.0, 0.01])
        radial, height = ratchet.socket_offset(scene.model, scene.data)
        assert not scene.status()["mated"] and float(radial) < ratchet.MATED_RADIAL_TOL_M
        assert float(height) < DIMENSIONS["nut_lug_height"]
        axis_xy, angle = None, TURN_RAD
    elif case == "beside":  # socket 40 mm off the bolt axis, 2 mm above the plate, turned about its own axis
        scene.hold(scene.seat + [0.0, -0.04, 0.002], -0.2)
        axis_xy, angle = scene.site("socket_tip")[:2], TURN_RAD
    else:  # seated, turned counter-clockwise: the ratchet's return direction
        scene.seated(-0.2)
        axis_xy, angle = None, -TURN_RAD
    yaw0 = scene.ratchet_yaw()
    scene.turn(angle, axis_xy)
    assert abs(scene.ratchet_yaw() - yaw0 - angle) < 5 * DEG  # the ratchet really turned
    assert abs(float(scene.status()["bolt_angle_rad"])) < STILL_RAD
    if case == "anticlockwise":
        assert scene.status()["mated"]  # still seated: the lugs retracted under the ring


@pytest.mark.parametrize("yaw", [-0.9, -0.45, 0.1])
def test_seated_socket_turned_clockwise_tightens_and_ratchets(yaw):
    scene = _Scene().seated(yaw)
    before = scene.status()
    assert before["mated"] and not before["tightened"] and not before["removed"] and before["grasped"]
    scene.turn(TURN_RAD)
    first = scene.status()
    assert first["mated"] and first["tightened"]  # >= TIGHTENED_RAD (30°)
    assert float(first["bolt_angle_rad"]) <= abs(TURN_RAD) + 5 * DEG
    scene.turn(-TURN_RAD)  # return stroke
    back = scene.status()
    assert float(first["bolt_angle_rad"] - back["bolt_angle_rad"]) < RETURN_LOSS_RAD and back["mated"]
    scene.turn(TURN_RAD)  # second tightening stroke
    assert float(scene.status()["bolt_angle_rad"]) > float(back["bolt_angle_rad"]) + 20 * DEG


@pytest.mark.parametrize("direction", ["along_handle", "towards_socket"])
def test_pull_along_the_handle_slips_the_socket_off(direction):
    # Pulling the hand 3 cm back along the handle (away from the socket) tips the ratchet in the compliant grasp and
    # walks the socket off the bolt (measured: it leaves after ~15 mm of hand travel, 82-87 N along the handle);
    # a 2 cm push towards the socket only presses it against the bolt. A slipped socket no longer turns the nut.
    yaw = -0.3
    scene = _Scene().seated(yaw)
    handle = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # grip -> socket
    palm, y = scene.target()
    shift = -0.03 * handle if direction == "along_handle" else 0.02 * handle
    for i in range(1, 101):
        scene.set_target(palm + shift * i / 100, y)
        scene.step(1)
    scene.step(100)
    status = scene.status()
    radial, _ = ratchet.socket_offset(scene.model, scene.data)
    if direction == "along_handle":
        assert not status["mated"] and float(radial) > ratchet.MATED_RADIAL_TOL_M + 0.01
    else:
        assert status["mated"]
    scene.turn(TURN_RAD)
    turned = float(scene.status()["bolt_angle_rad"])
    if direction == "along_handle":
        assert abs(turned) < STILL_RAD
    else:
        assert turned >= ratchet.TIGHTENED_RAD


@pytest.mark.slow
def test_mjx_matches_c_mujoco_on_a_turn():
    scene = _Scene()
    scene.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR  # sensors do not feed back into dynamics
    scene.seated(-0.2)
    start = mujoco.MjData(scene.model)
    for f in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "eq_active"):
        getattr(start, f)[:] = getattr(scene.data, f)
    controls = []
    scene.turn(TURN_RAD, steps=200, settle=40, record=controls)  # 1 s turn + hold, in C MuJoCo
    controls = np.array(controls + [controls[-1]] * 40)
    ref_data = mujoco.MjData(scene.model)
    for f in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "eq_active"):
        getattr(ref_data, f)[:] = getattr(start, f)
    mujoco.mj_forward(scene.model, ref_data)
    ref = []
    for u in controls:
        ref_data.ctrl[:] = u
        mujoco.mj_step(scene.model, ref_data)
        ref.append(float(ratchet.bolt_angle(scene.model, ref_data)))
    # the same start state and controls in MJX (the scene with max_contact_points; its weld relpose as activated)
    mjx_c = sim.build_model("ratchet_task", max_contact_points=MJX_MAX_CONTACT_POINTS)
    mjx_c.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
    mjx_c.eq_data[:] = scene.model.eq_data
    start_mjx = mujoco.MjData(mjx_c)
    for f in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "eq_active"):
        getattr(start_mjx, f)[:] = getattr(start, f)
    mujoco.mj_forward(mjx_c, start_mjx)
    mjx_model = mjx.put_model(mjx_c)
    data = jax.tree_util.tree_map(lambda x: x[None], mjx.put_data(mjx_c, start_mjx))
    worlds = sim.Worlds(data=data, eq_data=jnp.asarray(mjx_c.eq_data, jnp.float32)[None])
    _, _, traj = sim.rollout(mjx_model, worlds, len(controls), ctrl=controls[None].astype(np.float32))
    got = np.asarray(traj.qpos[0, :, mjx_c.joint(ratchet.NUT_JOINT).qposadr[0]], np.float64)
    ref = np.array(ref)
    assert ref[-1] >= 25 * DEG and got[-1] >= 25 * DEG  # the nut really turned in both
    assert np.abs(got - ref).max() < MJX_BOLT_TOL_RAD, np.degrees(np.abs(got - ref).max())


def _place_ratchet(scene, pos, yaw, weld):
    m, d = scene.model, scene.data
    adr = m.joint("ratchet_free").qposadr[0]
    d.qpos[adr : adr + 3] = pos
    d.qpos[adr + 3 : adr + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    d.qvel[:] = 0.0
    d.eq_active[m.equality("grasp").id] = int(weld)
    mujoco.mj_forward(m, d)


def _tip_at(scene, tip, yaw, weld=True):
    """Ratchet (flat, yaw) placed so its socket tip is at `tip`."""
    origin = np.asarray(tip, float) - _rz(yaw) @ np.asarray(DIMENSIONS["socket_tip_in_ratchet"])
    _place_ratchet(scene, origin, yaw, weld)


def _predicate_states():
    """Hand-built states (C MuJoCo, kinematics only) and the predicates expected true in each."""
    scene = _Scene()
    holder = scene.model.body("tool_holder").pos
    rest = holder + [0.0, 0.0, DIMENSIONS["ratchet_rest_z_in_holder"]]
    seat = scene.seat
    states = []

    def add(expect, bolt=0.0):
        scene.data.qpos[scene.model.joint(ratchet.NUT_JOINT).qposadr[0]] = bolt
        mujoco.mj_forward(scene.model, scene.data)
        copy = mujoco.MjData(scene.model)
        for f in ("qpos", "qvel", "eq_active", "mocap_pos", "mocap_quat"):
            getattr(copy, f)[:] = getattr(scene.data, f)
        mujoco.mj_forward(scene.model, copy)
        states.append((copy, expect))

    _place_ratchet(scene, rest, 0.0, weld=False)
    add({"replaced", "removed"})  # resting in the slot, released (the socket far from the bolt)
    _place_ratchet(scene, rest + [0.01, 0.002, 0.0], 0.05, weld=False)
    add({"replaced", "removed"})  # a demonstrator's variation: slid along the slot, turned a little
    _place_ratchet(scene, rest, 0.0, weld=True)
    add({"removed"})  # grasped but still in the holder: neither grasped (not clear) nor replaced (held)
    _place_ratchet(scene, rest + [0.0, 0.0, 0.04], 0.0, weld=True)
    add({"grasped", "removed"})  # lifted 4 cm: handle bottom 11 mm above the posts
    _place_ratchet(scene, rest + [0.0, 0.0, 0.02], 0.0, weld=True)
    add({"removed"})  # lifted 2 cm only: still between the posts
    _place_ratchet(scene, rest + [0.0, 0.0, 0.03], 0.0, weld=False)
    add({"removed"})  # on top of the posts, released: not in the slot
    _place_ratchet(scene, rest, 1.2, weld=False)
    add({"removed"})  # turned across the slot
    _tip_at(scene, seat, -0.3)
    add({"grasped", "mated"})  # seated, in hand, beside the holder
    add({"grasped", "mated", "tightened"}, bolt=ratchet.TIGHTENED_RAD + 0.05)
    add({"grasped", "mated"}, bolt=ratchet.TIGHTENED_RAD - 0.05)
    _tip_at(scene, seat + [0.0015, 0.0, 0.001], -0.3)
    add({"grasped", "mated"})  # within the clearance
    _tip_at(scene, seat + [0.003, 0.0, 0.0], -0.3)
    add({"grasped"})  # 3 mm off the axis: not seated
    _tip_at(scene, seat + [0.0, 0.0, 0.01], -0.3)
    add({"grasped"})  # 10 mm up the bolt: neither seated nor clear of it
    _tip_at(scene, scene.site("bolt_top") + [0.0, 0.0, 0.006], -0.3)
    add({"grasped", "removed"})  # lifted above the bolt top
    _tip_at(scene, seat + [0.0, -0.03, 0.0], -0.3)
    add({"grasped", "removed"})  # beside the bolt on the plate
    return scene.model, states


def test_predicates_on_hand_built_states():
    model, states = _predicate_states()
    for i, (data, expect) in enumerate(states):
        got = {k for k, v in ratchet.subtask_status(model, data).items() if k in ratchet.SUBTASKS and bool(v)}
        assert got == expect, (i, got, expect)
    # resting needs the ratchet at rest: the first state, moving at 5 cm/s, is not "replaced"
    moving = states[0][0]
    moving.qvel[model.joint("ratchet_free").dofadr[0]] = 0.05
    assert not bool(ratchet.replaced(model, moving)) and bool(ratchet.in_holder_slot(model, moving))


def test_predicates_jit_and_batch_on_mjx_data():
    # The same states as mjx.Data, stacked: jit(vmap(subtask_status)) and the batched call equal the C-data results.
    model, states = _predicate_states()
    mjx_model = mjx.put_model(model)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[mjx.put_data(model, d) for d, _ in states])
    expect = {k: np.array([bool(ratchet.subtask_status(model, d)[k]) for d, _ in states]) for k in ratchet.SUBTASKS}
    vmapped = jax.jit(jax.vmap(lambda d: ratchet.subtask_status(mjx_model, d)))(batch)
    batched = ratchet.subtask_status(mjx_model, batch)
    for k in ratchet.SUBTASKS:
        np.testing.assert_array_equal(np.asarray(vmapped[k]), expect[k], err_msg=k)
        np.testing.assert_array_equal(np.asarray(batched[k]), expect[k], err_msg=k)
    assert expect["replaced"].any() and not expect["replaced"].all()  # both outcomes present


def test_turn_waypoints_circle_and_yaw():
    # A palm 0.13 m on the -x side of the axis turned +90° (counter-clockwise) ends 0.13 m on the -y side, yaw + 90°.
    pos, yaw = ratchet.turn_waypoints([0.49, -0.05, 0.82], 0.1, [0.62, -0.05], math.pi / 2, 4)
    assert pos.shape == (4, 3) and yaw.shape == (4,)
    np.testing.assert_allclose(pos[-1], [0.62, -0.05 - 0.13, 0.82], atol=1e-12)
    np.testing.assert_allclose(yaw, 0.1 + np.array([1, 2, 3, 4]) * math.pi / 8, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pos[:, :2] - [0.62, -0.05], axis=1), 0.13, atol=1e-12)
    with pytest.raises(ValueError, match="n_steps"):
        ratchet.turn_waypoints([0.0, 0.0, 0.0], 0.0, [0.0, 0.0], 0.1, 0)
    with pytest.raises(ValueError, match="palm_pos"):
        ratchet.turn_waypoints([0.0, 0.0], 0.0, [0.0, 0.0], 0.1, 3)
