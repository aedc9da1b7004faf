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
