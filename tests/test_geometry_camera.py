"""Camera ↔ world (`atgjax.geometry.se3.camera_to_world` / `world_to_camera`) with `atgjax.geometry.Camera`.

A `mujoco.Renderer` depth image of the boxes scene (tests/_boxes_scene.py) is back-projected with the
camera's intrinsics and moved to the world with the camera pose from MuJoCo (data.cam_xpos, data.cam_xmat):
the world points of each box's pixels (segmentation render) must lie on that box's surface, from the box's
own MuJoCo pose and size (signed distance to the box, NumPy), and the table's on the plane z = 0.
"""

import jax.numpy as jnp
import mujoco
import numpy as np

from _boxes_scene import BOX_NAMES, render_boxes
from atgjax.geometry import Camera, depth_to_points
from atgjax.geometry.camera import project_points
from atgjax.geometry.se3 import camera_to_world, world_to_camera

SIZE = 99
# Tolerances: measured 2026-12-19 (CPU, EGL) with a ~10x margin, never below float32 rounding (eps = 1.2e-7
# relative; 6e-8 m at the 0.3-0.7 m depths here).


def _camera_pose(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera("cam").id
    return data, data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy()


def _box_sdf(points, data, model, name):
    """Signed distance (m) of world points (N, 3) to the box geom `name` (NumPy, float64)."""
    g = model.geom(name).id
    half = model.geom_size[g]
    local = (points - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)  # R^T (p - t), row vectors
    q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)


def test_backprojected_box_pixels_lie_on_the_boxes_in_world():
    rgb, depth, seg, model = render_boxes(SIZE)
    data, cam_pos, cam_rot = _camera_pose(model)
    camera = Camera.from_mujoco(model, "cam", SIZE, SIZE)
    points_cam, ok = depth_to_points(jnp.asarray(depth), camera)
    world = np.asarray(camera_to_world(points_cam, jnp.asarray(cam_pos, jnp.float32), jnp.asarray(cam_rot,
                                                                                                  jnp.float32)))
    ok = np.asarray(ok)
    # The same transform by hand: w = R p + t with R's columns the camera axes in the world.
    np.testing.assert_allclose(world[ok], np.asarray(points_cam)[ok] @ cam_rot.T + cam_pos, atol=5e-7)  # 5.3e-8
    for name in BOX_NAMES:
        pix = (seg == model.geom(name).id) & ok
        assert pix.sum() >= 40, name
        sdf = _box_sdf(world[pix].astype(np.float64), data, model, name)
        assert np.abs(sdf).max() < 1e-6, (name, np.abs(sdf).max())  # measured ≤ 7.6e-8 m (float32 depth)
        assert np.median(np.abs(sdf)) < 2e-7, (name, np.median(np.abs(sdf)))  # measured ≤ 1.7e-8 m
    table = (seg == model.geom("table").id) & ok
    assert table.sum() > 1000
    assert np.abs(world[table, 2]).max() < 6e-7  # the table plane z = 0 (measured 6.0e-8 m)
    # A wrong pose (camera rotation transposed) puts the points off the boxes: the check can fail.
    wrong = np.asarray(camera_to_world(points_cam, jnp.asarray(cam_pos, jnp.float32),
                                       jnp.asarray(cam_rot.T, jnp.float32)))
    assert np.abs(wrong[table, 2]).max() > 0.05


def test_world_camera_round_trip():
    _, _, _, model = render_boxes(SIZE)
    _, cam_pos, cam_rot = _camera_pose(model)
    camera = Camera.from_mujoco(model, "cam", SIZE, SIZE)
    pos, rot = jnp.asarray(cam_pos, jnp.float32), jnp.asarray(cam_rot, jnp.float32)
    world = jnp.asarray(np.random.default_rng(0).uniform([-0.1, -0.08, 0.0], [0.1, 0.08, 0.06], (500, 3)), jnp.float32)
    cam = world_to_camera(world, pos, rot)
    # measured 6.7e-8 and 5.2e-8 m
    np.testing.assert_allclose(np.asarray(camera_to_world(cam, pos, rot)), np.asarray(world), rtol=0, atol=2e-7)
    np.testing.assert_allclose(np.asarray(cam), (np.asarray(world) - cam_pos) @ cam_rot, atol=5e-7)  # R^T (w − t)
    # Camera frame looks down −z: the scene is in front of the camera, and projects inside the image.
    uv, z = project_points(cam, camera)
    assert float(z.min()) > 0.2
    assert np.all((np.asarray(uv) > 0) & (np.asarray(uv) < SIZE))
    # Pixels → camera points → world → camera → pixels: the pixel centres come back.
    depth = jnp.full((SIZE, SIZE), 0.4, jnp.float32)
    pts, _ = depth_to_points(depth, camera)
    back, d = project_points(world_to_camera(camera_to_world(pts, pos, rot), pos, rot), camera)
    vv, uu = np.meshgrid(np.arange(SIZE) + 0.5, np.arange(SIZE) + 0.5, indexing="ij")
    np.testing.assert_allclose(np.asarray(back), np.stack([uu, vv], -1), atol=1e-4)  # px: 7.6e-6 (eps·99 = 1.2e-5)
    np.testing.assert_allclose(np.asarray(d), 0.4, atol=3e-7)  # 3.0e-8 m
