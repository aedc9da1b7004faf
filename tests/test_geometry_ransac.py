"""RANSAC supporting-plane segmentation against open3d's `segment_plane` and a synthetic plane."""

import jax
import jax.numpy as jnp
import numpy as np

from _boxes_scene import render_boxes
from atgjax.geometry import Camera, depth_to_points, ransac_plane

THRESHOLD = 0.005


def _scene_cloud(size=131, noise_m=0.001, seed=0):
    rgb, depth, seg, model = render_boxes(size)
    rng = np.random.default_rng(seed)
    depth = depth + rng.normal(0.0, noise_m, depth.shape).astype(np.float32)
    camera = Camera.from_mujoco(model, "cam", size, size)
    points, valid = depth_to_points(jnp.asarray(depth), camera)
    return np.asarray(points), np.asarray(valid), seg


def test_synthetic_plane_recovered_exactly():
    # z = 0.1 x - 0.2 y - 1 (camera looking down -z), plus 10 % outliers above it; 40 x 40 grid.
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.5, 0.5, (40, 40, 2)).astype(np.float32)
    z = 0.1 * xy[..., 0] - 0.2 * xy[..., 1] - 1.0
    outlier = rng.uniform(size=(40, 40)) < 0.1
    z = np.where(outlier, z + rng.uniform(0.05, 0.2, z.shape), z).astype(np.float32)
    points = np.concatenate([xy, z[..., None]], axis=-1)
    valid = np.ones((40, 40), bool)
    valid[0, :5] = False
    plane, inliers = jax.jit(ransac_plane, static_argnums=(3,))(points, valid, jax.random.key(0), 100, THRESHOLD)
    normal = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    # Orientation: d >= 0, so with the plane at z ~ -1 the normal points up (+z, towards the camera).
    normal = -normal
    np.testing.assert_allclose(np.asarray(plane[:3]), normal, atol=1e-4)
    assert float(plane[3]) > 0
    np.testing.assert_array_equal(np.asarray(inliers), valid & ~outlier)


def test_matches_open3d_segment_plane():
    import open3d as o3d

    points, valid, _ = _scene_cloud()
    plane, inliers = jax.jit(ransac_plane, static_argnums=(3,))(points, valid, jax.random.key(3), 200, THRESHOLD)
    plane, inliers = np.asarray(plane), np.asarray(inliers)

    pts = points[valid].astype(np.float64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.utility.random.seed(0)
    model, idx = cloud.segment_plane(distance_threshold=THRESHOLD, ransac_n=3, num_iterations=200)
    ref_normal = np.asarray(model[:3]) / np.linalg.norm(model[:3])
    angle = np.degrees(np.arccos(np.clip(abs(float(ref_normal @ plane[:3])), 0.0, 1.0)))
    assert angle < 1.0, angle
    ref_inliers = np.zeros(len(pts), bool)
    ref_inliers[np.asarray(idx)] = True
    agreement = np.mean(ref_inliers == inliers[valid])
    assert agreement >= 0.99, agreement


def test_vmap_over_keys_and_empty_cloud():
    points, valid, seg = _scene_cloud(size=67)
    keys = jax.random.split(jax.random.key(0), 3)
    one = jax.jit(lambda k: ransac_plane(points, valid, k, 64, THRESHOLD))
    planes, inliers = jax.vmap(one)(keys)
    for i in range(3):
        p_i, in_i = one(keys[i])
        np.testing.assert_allclose(np.asarray(planes[i]), np.asarray(p_i), atol=1e-5)
        np.testing.assert_array_equal(np.asarray(inliers[i]), np.asarray(in_i))
    # Table pixels (geom 0) are inliers; box pixels are not, except the bottom 5 mm of their sides
    # (boxes are 4-6 cm tall, about a tenth of their visible pixels at this resolution).
    in0 = np.asarray(inliers[0])
    assert in0[seg == 0].mean() > 0.97
    assert in0[seg > 0].mean() < 0.15
    # No valid point: zero plane, no inliers, no NaN.
    plane, inl = jax.jit(lambda v, k: ransac_plane(points, v, k, 64, THRESHOLD))(np.zeros_like(valid), keys[0])
    assert np.all(np.asarray(plane) == 0) and not np.any(np.asarray(inl))
