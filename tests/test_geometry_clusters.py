"""Euclidean clusters against open3d's `cluster_dbscan`, a hand-worked grid, and dilated masks."""

import jax
import jax.numpy as jnp
import numpy as np

from _boxes_scene import render_boxes
from atgjax.geometry import (Camera, cluster_masks, depth_to_points, euclidean_clusters, ransac_plane,
                             segment_objects)

DIST = 0.01


def test_hand_worked_grid():
    # 5 x 6 grid at z = -1, x = column * 1 cm, y = row * 1 cm. Valid pixels (#):
    #   # # . . # .      component A = {(0,0),(0,1),(1,1)}  (3 points)
    #   . # . . # .      component B = {(0,4),(1,4),(2,4),(3,4),(3,5)} (5 points)
    #   . . . . # .      component C = {(4,0)} (1 point)
    #   . . . . # #      (4,2) is valid but has no valid neighbour (and sits 5 cm deeper): component D.
    #   # . # . . .
    h, w = 5, 6
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    points = np.stack([xx * 0.01, -yy * 0.01, -np.ones((h, w))], -1).astype(np.float32)
    points[4, 2, 2] = -1.05
    valid = np.zeros((h, w), bool)
    for r, c in [(0, 0), (0, 1), (1, 1), (0, 4), (1, 4), (2, 4), (3, 4), (3, 5), (4, 0), (4, 2)]:
        valid[r, c] = True
    # distance 1.5 cm links grid neighbours (1 cm) and diagonals (1.41 cm).
    labels, cvalid, sizes = euclidean_clusters(points, valid, 3, 0.015)
    expected = np.full((h, w), -1)
    expected[[0, 1, 2, 3, 3], [4, 4, 4, 4, 5]] = 0  # B, largest
    expected[[0, 0, 1], [0, 1, 1]] = 1  # A
    expected[4, 0] = 2  # C and D both have 1 point; C's first pixel (row-major 24) precedes D's (26).
    np.testing.assert_array_equal(np.asarray(labels), expected)
    np.testing.assert_array_equal(np.asarray(sizes), [5, 3, 1])
    assert np.asarray(cvalid).all()
    # min_size drops the singletons; at 1.05 cm the diagonal links (1.41 cm) are cut, but A and B are
    # still chained by their 1 cm horizontal/vertical links, so they stay whole.
    labels, cvalid, sizes = euclidean_clusters(points, valid, 4, 0.0105, min_size=2)
    np.testing.assert_array_equal(np.asarray(sizes), [5, 3, 0, 0])
    np.testing.assert_array_equal(np.asarray(cvalid), [True, True, False, False])
    assert np.asarray(labels)[4, 0] == -1 and np.asarray(labels)[4, 2] == -1


def _rest_of_scene(size):
    rgb, depth, seg, model = render_boxes(size)
    camera = Camera.from_mujoco(model, "cam", size, size)
    points, valid = depth_to_points(jnp.asarray(depth), camera)
    _, inliers = jax.jit(ransac_plane, static_argnums=(3,))(points, valid, jax.random.key(0), 200, 0.005)
    return np.asarray(points), np.asarray(valid & ~inliers), seg


def test_matches_open3d_cluster_dbscan():
    import open3d as o3d

    points, rest, seg = _rest_of_scene(131)
    labels, cvalid, sizes = jax.jit(euclidean_clusters, static_argnums=(2,))(points, rest, 6, DIST)
    ours = np.asarray(labels)[rest]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[rest].astype(np.float64)))
    ref = np.asarray(cloud.cluster_dbscan(eps=DIST, min_points=1))  # min_points=1: connected components
    # One-to-one matching, greedily by overlap; agreement = matched points / all points.
    pairs = sorted(((np.sum((ours == a) & (ref == b)), a, b) for a in np.unique(ours) if a >= 0
                    for b in np.unique(ref)), reverse=True)
    used_a, used_b, matched = set(), set(), 0
    for n, a, b in pairs:
        if a not in used_a and b not in used_b:
            used_a.add(a), used_b.add(b)
            matched += n
    agreement = matched / len(ours)
    assert agreement >= 0.98, agreement
    # The three largest clusters are the three boxes (geom ids 1..3), each nearly pure.
    lab = np.asarray(labels)
    for slot in range(3):
        ids, counts = np.unique(seg[lab == slot], return_counts=True)
        assert ids[np.argmax(counts)] >= 1 and counts.max() / counts.sum() > 0.95


def test_vmap_jit_and_masks():
    points, rest, _ = _rest_of_scene(67)
    batch_p = np.stack([points, points[:, ::-1]])
    batch_v = np.stack([rest, rest[:, ::-1]])
    f = jax.jit(lambda p, v: euclidean_clusters(p, v, 4, DIST))
    labels_b, cvalid_b, sizes_b = jax.vmap(f)(batch_p, batch_v)
    for i in range(2):
        labels, cvalid, sizes = f(batch_p[i], batch_v[i])
        np.testing.assert_array_equal(np.asarray(labels_b[i]), np.asarray(labels))
        np.testing.assert_array_equal(np.asarray(sizes_b[i]), np.asarray(sizes))
    # Mirrored image: same cluster sizes.
    np.testing.assert_array_equal(np.asarray(sizes_b[0]), np.asarray(sizes_b[1]))
    masks = np.asarray(cluster_masks(labels_b[0], 4, dilate_px=2))
    lab = np.asarray(labels_b[0])
    assert masks.shape == (4,) + lab.shape and masks.dtype == np.float32
    for c in range(4):
        core = lab == c
        # Dilation by a 5x5 square: the mask is 1 exactly within Chebyshev distance 2 of the cluster.
        expect = np.zeros_like(core)
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                expect |= np.roll(np.pad(core, 2), (dy, dx), (0, 1))[2:-2, 2:-2]
        np.testing.assert_array_equal(masks[c] > 0, expect)


def test_segment_objects_pipeline():
    size = 67
    rgb, depth, seg, model = render_boxes(size)
    camera = Camera.from_mujoco(model, "cam", size, size)
    seg_fn = jax.jit(lambda d, k: segment_objects(d, camera, k, max_clusters=4, min_size=5))
    out = seg_fn(depth, jax.random.key(0))
    assert int(np.sum(np.asarray(out.cluster_valid))) == 3
    assert np.asarray(out.masks).shape == (4, size, size)
    # Missing depth everywhere: no plane, no clusters, no NaN.
    out = seg_fn(jnp.zeros((size, size), jnp.float32), jax.random.key(0))
    assert not np.any(np.asarray(out.cluster_valid)) and not np.any(np.asarray(out.masks))
    assert np.all(np.isfinite(np.asarray(out.plane)))
