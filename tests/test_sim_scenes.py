"""Scenes build, load into MJX, match their documented dimensions; batch worlds start at the welded pose."""

import math

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.sim.scenes import DIMENSIONS


@pytest.mark.parametrize("name", sim.SCENES)
def test_scene_builds_and_steps(name):
    model = sim.build_model(name)
    mjx.put_model(model)  # must not raise (no cylinders, a material present)
    data = mujoco.MjData(model)
    for _ in range(20):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    assert np.abs(data.qvel).max() < 1.0  # scenes start at rest (objects resting, hands holding)
    for frame in sim.ROBOT_FRAMES:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame) >= 0
    assert model.nmat >= 1
    assert not np.any(model.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER)


def test_socket_dimensions_match_documentation():
    model = sim.build_model("socket_placement")
    ring = [model.geom(f"socket_ring{k}") for k in range(6)]
    socket_axis = np.array([0.13, 0.0])
    # each ring capsule's axis sits at the documented radius from the socket axis
    for g in ring:
        assert math.isclose(np.linalg.norm(g.pos[:2] - socket_axis), DIMENSIONS["socket_ring_radius"], abs_tol=1e-6)
        assert math.isclose(g.size[0], DIMENSIONS["socket_ring_capsule_radius"], abs_tol=1e-9)
    inner = DIMENSIONS["socket_ring_radius"] - DIMENSIONS["socket_ring_capsule_radius"]
    assert math.isclose(inner, DIMENSIONS["socket_inner_radius"], abs_tol=1e-9)
    bolt = model.geom("bolt")
    assert math.isclose(bolt.size[0], DIMENSIONS["bolt_radius"], abs_tol=1e-9)
    # 11.5 - 4.5 - 6.0 = 1.0 mm radial clearance
    assert math.isclose(inner - bolt.size[0], DIMENSIONS["socket_radial_clearance"], abs_tol=1e-9)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    plate_top = data.geom("bolt_plate").xpos[2] + model.geom("bolt_plate").size[2]
    assert math.isclose(plate_top, DIMENSIONS["plate_top_z"], abs_tol=1e-9)
    assert math.isclose(data.site("bolt_top").xpos[2] - plate_top, DIMENSIONS["bolt_height_above_plate"], abs_tol=1e-9)
    # socket depth: ring bottom (tip) to the cap sphere's bottom
    cap_bottom = model.geom("socket_cap").pos[2] - model.geom("socket_cap").size[0]
    tip = model.site("socket_tip").pos
    assert np.allclose(tip, DIMENSIONS["socket_tip_in_ratchet"], atol=1e-9)
    assert math.isclose(cap_bottom - tip[2], DIMENSIONS["socket_depth"], abs_tol=1e-9)
    # only socket geoms (contype 1) and supports (conaffinity 1) can touch
    colliding = [model.geom(i).name for i in range(model.ngeom) if model.geom_contype[i] or model.geom_conaffinity[i]]
    fingers = {"right_index", "right_middle", "right_thumb", "left_index", "left_middle", "left_thumb"}
    assert set(colliding) - fingers == {"plate_plane", "bolt", "socket_cap"} | {f"socket_ring{k}" for k in range(6)}


@pytest.mark.parametrize("name", sim.SCENES)
def test_hand_and_handle_dimensions_match_documentation(name):
    model = sim.build_model(name)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # home pose, fingers open (0 rad)
    for side in ("right", "left"):
        palm = data.body(f"{side}_palm")
        rot = palm.xmat.reshape(3, 3)
        # the fingers' capsules across the palm's y axis: their inner surfaces bound the open gap
        y = {f: (rot.T @ (data.geom(f"{side}_{f}").xpos - palm.xpos))[1] for f in ("index", "middle", "thumb")}
        r = {f: model.geom(f"{side}_{f}").size[0] for f in ("index", "middle", "thumb")}
        sign = 1.0 if side == "right" else -1.0  # the left hand is the right one mirrored in y
        for f in ("index", "middle"):
            gap = sign * (y[f] - y["thumb"]) - r[f] - r["thumb"]
            assert math.isclose(gap, DIMENSIONS["finger_opening"], abs_tol=1e-9), (side, f, gap)
        assert np.allclose(model.geom(f"{side}_palm").size, DIMENSIONS["palm_half_size"], atol=1e-12)
    table = model.geom("table")
    assert math.isclose(table.pos[2] + table.size[2], DIMENSIONS["table_top_z"], abs_tol=1e-12)
    if name in ("socket_placement", "ratchet_task"):
        handle = model.geom("ratchet_handle")
        assert np.allclose(handle.size, DIMENSIONS["ratchet_handle_half_size"], atol=1e-12)
        assert np.allclose(model.geom("ratchet_head").size, DIMENSIONS["ratchet_head_half_size"], atol=1e-12)
        # the fingers close across the handle's y axis (the grasp holds it along the palm's x)
        assert math.isclose(2 * handle.size[1], DIMENSIONS["handle_width"], abs_tol=1e-12)
        assert DIMENSIONS["handle_width"] < DIMENSIONS["finger_opening"]  # the open hand fits over it
        assert math.isclose(model.geom("bolt_plate").size[0], DIMENSIONS["plate_half_size_xy"], abs_tol=1e-12)
        grasp = model.equality("grasp").id
        assert np.allclose(model.eq_data[grasp, 3:6], DIMENSIONS["grasp_nominal_pos_in_palm"], atol=1e-12)
    if name == "drill":
        handle = model.geom("drill_handle")
        assert math.isclose(2 * max(handle.size[0], handle.size[1]), DIMENSIONS["drill_handle_width"], abs_tol=1e-12)
        assert DIMENSIONS["drill_handle_width"] < DIMENSIONS["finger_opening"]


def test_ratchet_task_dimensions_match_documentation():
    model = sim.build_model("ratchet_task")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # the socket and bolt are the socket study's (same ring, same 1.0 mm clearance)
    study = sim.build_model("socket_placement")
    for name in ["bolt"] + [f"socket_ring{k}" for k in range(6)] + ["socket_cap"]:
        np.testing.assert_allclose(model.geom(name).size, study.geom(name).size, atol=1e-12)
        np.testing.assert_allclose(model.geom(name).pos, study.geom(name).pos, atol=1e-12)
    # tool holder: base, posts, the slot between them, the ratchet resting in it
    holder = model.body("tool_holder").id
    np.testing.assert_allclose(model.geom("holder_base").size, DIMENSIONS["holder_base_half_size"], atol=1e-12)
    post = model.geom("holder_post_l")
    np.testing.assert_allclose(post.size, DIMENSIONS["holder_post_half_size"], atol=1e-12)
    assert math.isclose(post.pos[2] + post.size[2], DIMENSIONS["holder_post_top_z"], abs_tol=1e-12)
    for name in ("holder_post_l", "holder_post_r"):
        g = model.geom(name)
        assert math.isclose(abs(g.pos[1]) - g.size[1], DIMENSIONS["holder_slot_half_width"], abs_tol=1e-12)
    base = model.geom("holder_base")
    handle = model.geom("ratchet_handle")
    rest = base.pos[2] + base.size[2] + handle.size[2]  # handle flat on the base
    assert math.isclose(rest, DIMENSIONS["ratchet_rest_z_in_holder"], abs_tol=1e-12)
    np.testing.assert_allclose(data.xpos[model.body("ratchet").id] - data.xpos[holder],
                               [0.0, 0.0, DIMENSIONS["ratchet_rest_z_in_holder"]], atol=1e-12)  # the XML's start pose
    np.testing.assert_allclose(handle.pos, DIMENSIONS["ratchet_handle_center_in_ratchet"], atol=1e-12)
    assert 2 * DIMENSIONS["holder_slot_half_width"] > DIMENSIONS["handle_width"]  # the handle fits the slot
    # the plate's collision box is the visible plate
    np.testing.assert_allclose(model.geom("plate_collide").size, model.geom("bolt_plate").size, atol=1e-12)
    np.testing.assert_allclose(model.geom("plate_collide").pos, model.geom("bolt_plate").pos, atol=1e-12)
    # the nut's lugs: on the ring's circle around the bolt axis, standing on the plate top, sliding their travel
    axis = data.site_xpos[model.site("bolt_base").id]
    for k in range(6):
        lug = model.geom(f"bolt_lug{k}")
        assert math.isclose(lug.size[0], DIMENSIONS["nut_lug_radius"], abs_tol=1e-12)
        centre = data.geom_xpos[lug.id]
        # (positions written to 1 um in the XML)
        assert math.isclose(np.linalg.norm(centre[:2] - axis[:2]), DIMENSIONS["nut_lug_circle_radius"], abs_tol=2e-6)
        top = centre[2] + lug.size[1] + lug.size[0]  # vertical capsule: half-length + radius above its centre
        assert math.isclose(top - DIMENSIONS["plate_top_z"], DIMENSIONS["nut_lug_height"], abs_tol=1e-9)
        assert math.isclose(centre[2] - lug.size[1] - lug.size[0], DIMENSIONS["plate_top_z"], abs_tol=1e-9)
        slide = model.joint(f"bolt_lug{k}_slide")
        np.testing.assert_allclose(slide.range, [-DIMENSIONS["nut_lug_travel"], 0.0], atol=1e-12)
        # travel along the axis tilted 15 deg from vertical: fully down, the lug top is 1.4 mm (its radius + 1 mm)
        # below the plate top, so a ring capsule resting on the plate clears it
        down = DIMENSIONS["nut_lug_travel"] * slide.axis[2]
        assert math.isclose(DIMENSIONS["nut_lug_height"] - down, -(DIMENSIONS["nut_lug_radius"] + 1e-3), abs_tol=2e-5)


def test_make_worlds_weld_pose_and_bolt_offset():
    model = sim.build_model("socket_placement")
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02]], [0.2, -0.1], [[0.03, 0.0], [0.0, -0.03]])
    worlds = sim.make_worlds(model, pert)
    data = worlds.data
    palm = model.body("right_palm").id
    ratchet = model.body("ratchet").id
    platform = model.body("bolt_platform").id
    for i in range(2):
        rot = np.asarray(data.xmat[i, palm])
        rel_pos = rot.T @ (np.asarray(data.xpos[i, ratchet]) - np.asarray(data.xpos[i, palm]))
        expect = np.array(DIMENSIONS["grasp_nominal_pos_in_palm"]) + np.array([*pert.r_xy[i], 0.0])
        assert np.allclose(rel_pos, expect, atol=1e-5)
        rel_rot = rot.T @ np.asarray(data.xmat[i, ratchet])
        assert math.isclose(math.atan2(rel_rot[1, 0], rel_rot[0, 0]), float(pert.r_theta[i]), abs_tol=1e-5)
        shift = np.asarray(data.xpos[i, platform]) - model.body("bolt_platform").pos
        assert np.allclose(shift, [*pert.b_xy[i], 0.0], atol=1e-6)
        # the weld's relpose equals that pose, so the ratchet starts without a constraint violation
        assert np.allclose(np.asarray(worlds.eq_data[i, 0, 3:6]), expect, atol=1e-6)


def test_paper_grid_is_the_125_combinations():
    grid = sim.paper_grid()
    rows = np.concatenate([np.asarray(grid.r_xy), np.asarray(grid.r_theta)[:, None], np.asarray(grid.b_xy)], 1)
    assert rows.shape == (125, 5)
    assert len({tuple(np.round(r, 4)) for r in rows}) == 125
    assert np.isclose(np.abs(rows[:, :2]).max(), 0.02) and np.isclose(np.abs(rows[:, 3:]).max(), 0.03)


def _rxyz(angles):
    """R = Rx(a)·Ry(b)·Rz(c) (the floating hand's hinge order, `atgjax.sim.scenes`)."""
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rx @ ry @ rz


def test_make_worlds_hand_start_pose_carries_the_welded_ratchet():
    model = sim.build_model("socket_placement")
    hand_q = np.zeros((3, 2, 6), np.float32)
    hand_q[:, 0] = [[0.02, -0.01, 0.03, 0.1, -0.05, 0.3], [-0.03, 0.02, 0.0, 0.0, 0.1, -0.2], [0, 0, 0, 0, 0, 0]]
    hand_q[:, 1] = [[0.01, 0.02, -0.01, -0.1, 0.0, 0.2], [0.0, -0.02, 0.02, 0.05, 0.05, 0.05], [0, 0, 0, 0, 0, 0]]
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02], [0.0, 0.0]], [0.2, -0.1, 0.0], np.zeros((3, 2)),
                                   hand_q=hand_q)
    worlds = sim.make_worlds(model, pert)
    plain = sim.make_worlds(model, sim.Perturbation.create(pert.r_xy, pert.r_theta, pert.b_xy))
    data = worlds.data
    ratchet = model.body("ratchet").id
    for i in range(3):
        for s, side in enumerate(("right", "left")):
            joints = sim.hand_joint_names(side)[:6]
            adr = [model.joint(j).qposadr[0] for j in joints]
            act = [model.actuator(j).id for j in joints]
            np.testing.assert_allclose(np.asarray(data.qpos[i, adr]), hand_q[i, s], atol=1e-7)
            np.testing.assert_allclose(np.asarray(data.ctrl[i, act]), hand_q[i, s], atol=1e-7)  # at rest there
            palm = model.body(f"{side}_palm").id
            home = np.array(sim.scenes.HAND_HOME_M[side])
            np.testing.assert_allclose(np.asarray(data.xpos[i, palm]), home + hand_q[i, s, :3], atol=1e-6)
            np.testing.assert_allclose(np.asarray(data.xmat[i, palm]), _rxyz(hand_q[i, s, 3:]), atol=1e-6)
        # the ratchet at the weld's relative pose to the moved palm
        palm = model.body("right_palm").id
        rot = np.asarray(data.xmat[i, palm])
        rel_pos = rot.T @ (np.asarray(data.xpos[i, ratchet]) - np.asarray(data.xpos[i, palm]))
        np.testing.assert_allclose(rel_pos, np.asarray(worlds.eq_data[i, 0, 3:6]), atol=1e-6)
        rel_rot = rot.T @ np.asarray(data.xmat[i, ratchet])
        assert math.isclose(math.atan2(rel_rot[1, 0], rel_rot[0, 0]), float(pert.r_theta[i]), abs_tol=1e-5)
    # world 2 (no hand offset) equals the worlds built without hand_q; so does every eq_data
    np.testing.assert_array_equal(np.asarray(data.qpos[2]), np.asarray(plain.data.qpos[2]))
    np.testing.assert_array_equal(np.asarray(worlds.eq_data), np.asarray(plain.eq_data))
    with pytest.raises(ValueError, match="hand_q"):
        sim.Perturbation.create(np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)), hand_q=np.zeros((3, 6)))


@pytest.mark.parametrize("name", ["ratchet_task", "drill"])
def test_make_worlds_moves_the_loose_object(name):
    # ratchet_task: the tool holder (mocap) and the ratchet resting in it, turned about the holder's origin;
    # drill: the drill's free joint about its own start position. Expected poses from the C model's start pose.
    model = sim.build_model(name)
    obj_xy = np.array([[0.02, -0.01], [0.0, 0.0], [-0.015, 0.02]], np.float32)
    obj_theta = np.array([0.3, 0.0, -0.5], np.float32)
    pert = sim.Perturbation.create(np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)), obj_xy=obj_xy, obj_theta=obj_theta)
    worlds = sim.make_worlds(model, pert)
    start = mujoco.MjData(model)
    mujoco.mj_kinematics(model, start)
    body = model.body("ratchet" if name == "ratchet_task" else "drill").id
    pivot = model.body("tool_holder").pos if name == "ratchet_task" else model.body("drill").pos
    for i in range(3):
        rz = _rxyz([0.0, 0.0, obj_theta[i]])
        shift = np.array([*obj_xy[i], 0.0])
        expect_pos = pivot + rz @ (start.xpos[body] - pivot) + shift
        np.testing.assert_allclose(np.asarray(worlds.data.xpos[i, body]), expect_pos, atol=1e-6)
        expect_rot = rz @ start.xmat[body].reshape(3, 3)
        np.testing.assert_allclose(np.asarray(worlds.data.xmat[i, body]), expect_rot, atol=1e-6)
        if name == "ratchet_task":
            holder = model.body("tool_holder").id
            np.testing.assert_allclose(np.asarray(worlds.data.xpos[i, holder]), pivot + shift, atol=1e-6)
            np.testing.assert_allclose(np.asarray(worlds.data.xmat[i, holder]), rz, atol=1e-6)
            # the bolt platform (b_xy, not obj_xy) stays
            platform = model.body("bolt_platform").id
            np.testing.assert_allclose(np.asarray(worlds.data.xpos[i, platform]), model.body("bolt_platform").pos,
                                       atol=1e-7)
    # world 1 (zero offsets) is the scene's start pose: in ratchet_task the ratchet rests in the holder (its
    # grasp weld is inactive at the start, so make_worlds does not put it in the hand)
    np.testing.assert_allclose(np.asarray(worlds.data.qpos[1]), model.qpos0, atol=1e-7)
    default = sim.make_worlds(model, n_worlds=1)
    np.testing.assert_allclose(np.asarray(default.data.qpos[0]), model.qpos0, atol=1e-7)


def test_make_worlds_object_offset_needs_a_loose_object():
    # socket_placement's only free body is the ratchet, held by the active grasp weld
    model = sim.build_model("socket_placement")
    pert = sim.Perturbation.create(np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), obj_theta=[0.1])
    with pytest.raises(ValueError, match="loose object"):
        sim.make_worlds(model, pert)
