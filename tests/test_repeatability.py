"""The feature-repeatability metric (`atgjax.vision.repeatability`, issue 14) on hand-built feature sets, and the
alternative localisations it is used to compare (`atgjax._reference.localisation.hierarchical_features_variant(
localize="cell" | "peak")`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.vision import repeatability as rp

TOL = (0.005, 0.01)
IDENTITY = np.eye(4, dtype=np.float32)


def _tree_ids(n5=3, n4=3, n3=3, seed=0):
    """ids (K, 3), level (K,) of an N = (n5, n4, n3) tree in breadth-first order, with distinct random filters."""
    rng = np.random.default_rng(seed)
    f5 = rng.choice(256, n5, replace=False)
    ids, level = [[f, -1, -1] for f in f5], [5] * n5
    f4 = {f: rng.choice(384, n4, replace=False) for f in f5}
    ids += [[a, b, -1] for a in f5 for b in f4[a]]
    level += [4] * (n5 * n4)
    ids += [[a, b, c] for a in f5 for b in f4[a] for c in rng.choice(384, n3, replace=False)]
    level += [3] * (n5 * n4 * n3)
    return np.array(ids, np.int32), np.array(level, np.int32)


def _summary(ids_a, level_a, xyz_a, valid_a, ids_b, xyz_b, valid_b, motion=IDENTITY):
    return rp.as_dict(rp.summarize(rp.match_features(ids_a, level_a, xyz_a, valid_a, ids_b, xyz_b, valid_b, motion),
                                   TOL))


def test_identical_views_are_all_refound():
    ids, level = _tree_ids()
    xyz = np.random.default_rng(1).uniform(-0.1, 0.1, (len(ids), 3)).astype(np.float32)
    valid = np.ones(len(ids), bool)
    valid[[1, 5, 20]] = False  # one invalid feature per level: not counted
    s = _summary(ids, level, xyz, valid, ids, xyz, valid)
    assert s["n_valid"] == {"conv5": 2, "conv4": 8, "conv3": 26, "all": 36}
    for key in ("id_found", "refound_5mm", "refound_10mm"):
        assert s[key] == {"conv5": 1.0, "conv4": 1.0, "conv3": 1.0, "all": 1.0}, key
    assert s["median_error_mm"]["all"] == 0.0


def test_same_ids_on_a_different_object_are_id_found_but_not_refound():
    # View B: the same tuples, but on another object 0.2 m away (the motion says the object did not move):
    # identity holds, localisation fails; the median error is the 0.2 m offset.
    ids, level = _tree_ids()
    xyz = np.random.default_rng(2).uniform(-0.05, 0.05, (len(ids), 3)).astype(np.float32)
    valid = np.ones(len(ids), bool)
    s = _summary(ids, level, xyz, valid, ids, xyz + np.array([0.2, 0.0, 0.0], np.float32), valid)
    assert s["id_found"]["all"] == 1.0 and s["refound_10mm"]["all"] == 0.0
    np.testing.assert_allclose(s["median_error_mm"]["all"], 200.0, rtol=1e-5)


def test_random_features_are_almost_never_refound():
    # Random ids at random pixels of the same object: chance. Expected id matches per pair ≈ 3 · 3/256 at
    # conv5 (≈ 0.035 of 39 features) and ~1e-4 below, and the distance test cuts further.
    h = w = 40
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    points = np.stack([xx * 0.002, yy * 0.002, np.full((h, w), 0.5)], -1).astype(np.float32)  # 8 cm square
    mask = np.zeros((h, w), bool)
    mask[5:35, 5:35] = True
    draw = jax.jit(lambda k: rp.random_features(k, mask, points, (3, 3, 3)))
    feats = [draw(jax.random.PRNGKey(i)) for i in range(40)]
    matches = [rp.match_hierarchical(feats[i], feats[i].xyz, feats[i + 1], feats[i + 1].xyz, IDENTITY)
               for i in range(0, 40, 2)]
    pooled = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *matches)
    s = rp.as_dict(rp.summarize(pooled, TOL))
    assert s["n_valid"]["all"] == 20 * 39
    assert s["refound_10mm"]["all"] <= 0.01 and s["id_found"]["all"] <= 0.05
    # ... while each random set re-finds itself.
    self_match = rp.summarize(rp.match_hierarchical(feats[0], feats[0].xyz, feats[0], feats[0].xyz, IDENTITY), TOL)
    assert float(self_match.refound_fraction[1, 3]) == 1.0


def test_random_features_tree_and_pixels():
    h, w = 30, 20
    points = np.random.default_rng(0).uniform(size=(h, w, 3)).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[10:13, 4:6] = True
    f = rp.random_features(jax.random.PRNGKey(3), mask, points, (2, 3, 2))
    ids, level, uv, xyz = (np.asarray(x) for x in (f.ids, f.level, f.uv, f.xyz))
    assert ids.shape == (2 + 6 + 12, 3) and np.asarray(f.valid).all()
    np.testing.assert_array_equal(level, [5] * 2 + [4] * 6 + [3] * 12)
    np.testing.assert_array_equal(ids[2:8, 0], np.repeat(ids[:2, 0], 3))  # conv4 children under their parent
    np.testing.assert_array_equal(ids[8:, :2], np.repeat(ids[2:8, :2], 2, axis=0))
    assert (ids[:2, 1:] == -1).all() and (ids[2:8, 2] == -1).all() and (ids[8:] >= 0).all()
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    assert mask[row, col].all()  # on the mask, and each point is that pixel's point
    np.testing.assert_array_equal(xyz, points[row, col])
    empty = rp.random_features(jax.random.PRNGKey(3), np.zeros((h, w), bool), points, (2, 0, 0))
    assert not np.asarray(empty.valid).any() and np.isfinite(np.asarray(empty.xyz)).all()


def test_seven_mm_counts_at_10_mm_not_at_5_mm():
    ids, level = _tree_ids(2, 1, 1)  # slots: conv5 0-1, conv4 2-3, conv3 4-5
    xyz = np.zeros((6, 3), np.float32) + np.arange(6, dtype=np.float32)[:, None] * 0.05  # features 5 cm apart
    xyz_b = xyz.copy()
    xyz_b[2] += np.array([0.0, 0.007, 0.0], np.float32)  # one conv4 feature moved by 7 mm
    valid = np.ones(6, bool)
    s = _summary(ids, level, xyz, valid, ids, xyz_b, valid)
    assert s["n_refound_5mm"] == {"conv5": 2, "conv4": 1, "conv3": 2, "all": 5}
    assert s["n_refound_10mm"] == {"conv5": 2, "conv4": 2, "conv3": 2, "all": 6}
    assert s["refound_5mm"]["conv4"] == 0.5 and s["refound_10mm"]["conv4"] == 1.0
    # Median error of the id-found conv4 features: (0 + 7) / 2 mm; over all six: (0 + 0) / 2.
    np.testing.assert_allclose(s["median_error_mm"]["conv4"], 3.5, rtol=1e-4)
    assert s["median_error_mm"]["all"] == 0.0


def test_motion_is_applied():
    ids, level = _tree_ids(3, 0, 0)
    xyz_a = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.02]], np.float32)
    valid = np.ones(3, bool)
    t = np.array([0.03, -0.02, 0.0], np.float32)  # the object translated by 3.6 cm
    motion = np.eye(4, dtype=np.float32)
    motion[:3, 3] = t
    assert _summary(ids, level, xyz_a, valid, ids, xyz_a + t, valid, motion)["refound_5mm"]["all"] == 1.0
    assert _summary(ids, level, xyz_a, valid, ids, xyz_a + t, valid, IDENTITY)["refound_10mm"]["all"] == 0.0
    assert _summary(ids, level, xyz_a, valid, ids, xyz_a, valid, motion)["refound_10mm"]["all"] == 0.0
    # A rotation of 90° about z then the shift: p_B = R p_A + t; (R, t) and the 4x4 give the same.
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], np.float32)
    xyz_b = xyz_a @ rot.T + t  # e.g. (0.1, 0, 0) -> (0, 0.1, 0) + t
    motion[:3, :3] = rot
    for m in (motion, (rot, t)):
        assert _summary(ids, level, xyz_a, valid, ids, xyz_b, valid, m)["refound_5mm"]["all"] == 1.0
    # The motion of a body between two world poses maps its points: p_B = T p_A.
    pos_a, pos_b = np.array([0.5, 0.0, 0.8], np.float32), np.array([0.55, 0.1, 0.8], np.float32)
    rot_b = rot @ np.eye(3, dtype=np.float32)
    local = np.array([0.02, 0.01, -0.03], np.float32)  # a point in the body frame
    T = np.asarray(rp.motion_between(pos_a, np.eye(3), pos_b, rot_b))
    np.testing.assert_allclose(T[:3, :3] @ (pos_a + local) + T[:3, 3], pos_b + rot_b @ local, atol=1e-6)
    with pytest.raises(ValueError, match="motion"):
        rp.rigid_motion(np.eye(3))


def test_per_level_fractions_on_a_hand_built_tuple_set():
    ids, level = _tree_ids(2, 2, 2)  # 2 conv5, 4 conv4, 8 conv3
    xyz = np.random.default_rng(4).uniform(-0.05, 0.05, (len(ids), 3)).astype(np.float32)
    valid = np.ones(len(ids), bool)
    # B traces conv5 slot 0; conv4 slots 2, 3, 5; conv3 slots 6, 13 (only those tuples, in another order) ...
    keep = [0, 2, 3, 5, 6, 13]
    ids_b, xyz_b = ids[keep][::-1].copy(), xyz[keep][::-1].copy()
    valid_b = np.ones(len(keep), bool)
    # ... plus conv4 slot 4's tuple but invalid (must not count), and conv3 slot 13's tuple a second time 3 cm
    # off (the nearest occurrence counts).
    ids_b = np.concatenate([ids_b, ids[[4, 13]]])
    xyz_b = np.concatenate([xyz_b, xyz[[4, 13]] + 0.03])
    valid_b = np.concatenate([valid_b, [False, True]])
    s = _summary(ids, level, xyz, valid, ids_b, xyz_b, valid_b)
    expect = {"conv5": 1 / 2, "conv4": 3 / 4, "conv3": 2 / 8, "all": 6 / 14}
    for key in ("id_found", "refound_5mm", "refound_10mm"):
        for name, value in expect.items():
            assert s[key][name] == pytest.approx(value), (key, name)
    assert s["n_id_found"] == {"conv5": 1, "conv4": 3, "conv3": 2, "all": 6}


def test_pairs_pool_and_jit_equals_eager():
    ids, level = _tree_ids(3, 2, 0)
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-0.05, 0.05, (4, len(ids), 3)).astype(np.float32)
    valid = rng.uniform(size=(4, len(ids))) > 0.2
    shifted = xyz + np.array([0.0, 0.0, 0.006], np.float32)  # B = A moved 6 mm: refound at 10 mm only
    motions = np.broadcast_to(IDENTITY, (4, 4, 4))
    ids4, level4 = np.broadcast_to(ids, (4,) + ids.shape), np.broadcast_to(level, (4,) + level.shape)
    m = jax.vmap(rp.match_features)(ids4, level4, xyz, valid, ids4, shifted, valid, motions)
    eager = rp.summarize(m, TOL)
    jitted = jax.jit(lambda mm: rp.summarize(mm, TOL))(m)
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    assert int(eager.n_valid[3]) == int(valid.sum())
    assert int(eager.n_refound[0, 3]) == 0 and int(eager.n_refound[1, 3]) == int(valid.sum())
    # Pooled counts are the sums of the single pairs' counts.
    singles = [rp.summarize(jax.tree_util.tree_map(lambda x, i=i: x[i], m), TOL) for i in range(4)]
    np.testing.assert_array_equal(np.asarray(eager.n_valid), sum(np.asarray(s.n_valid) for s in singles))
    # No valid feature at a level: fraction and median 0 (no NaN), and the count says so.
    none = rp.summarize(jax.tree_util.tree_map(lambda x: x[:1], m), TOL)
    assert int(none.n_valid[2]) == 0 and float(none.refound_fraction[1, 2]) == 0.0
    assert np.isfinite(np.asarray(none.median_error_m)).all()


# ------------------------------------------- localize="cell" / "peak" (atgjax._reference.localisation)

@pytest.mark.slow
def test_cell_and_peak_localisation():
    import mujoco

    from _boxes_scene import render_boxes
    from atgjax.geometry import Camera, se3
    from atgjax.geometry.masks import dilate
    from atgjax.vision import init_params, preprocess, receptive_field_grid
    from atgjax._reference.localisation import hierarchical_features_variant
    from atgjax.vision.hierarchical import guided_map, masked_activations

    size, n = 67, (2, 2, 2)
    rgb, depth, seg, model = render_boxes(size)
    camera = Camera.from_mujoco(model, "cam", size, size)
    seg_boxes = np.asarray(seg) >= 1  # the three boxes (geom 0 is the table)
    mask = np.asarray(dilate(jnp.asarray(seg_boxes, jnp.float32), 2))
    params = init_params(jax.random.key(0), "caffenet", include_fc=False)
    trace = jax.jit(lambda p, r, d, m, pm, loc: hierarchical_features_variant(p, r, d, m, camera, n, point_mask=pm,
                                                                              localize=loc), static_argnames="loc")
    cell = trace(params, rgb, depth, mask, seg_boxes, loc="cell")
    guided = trace(params, rgb, depth, mask, seg_boxes, loc="guided")
    peak = trace(params, rgb, depth, mask, seg_boxes, loc="peak")
    for other in (cell, peak):  # the same trace; only the pixel differs
        for name in ("ids", "level", "response"):
            np.testing.assert_array_equal(np.asarray(getattr(other, name)), np.asarray(getattr(guided, name)))
    np.testing.assert_array_equal(np.asarray(peak.valid), np.asarray(guided.valid))
    # peak: the centre of the guided map's largest pixel (the map of `guided_map`, whose mean is guided's uv).
    pv = np.asarray(peak.valid)
    assert not np.allclose(np.asarray(peak.uv)[pv], np.asarray(guided.uv)[pv], atol=0.5)
    np.testing.assert_array_equal(np.asarray(peak.uv)[pv] % 1.0, 0.5)
    slot = int(np.nonzero(pv & (np.asarray(peak.level) == 4))[0][0])
    gmap = np.asarray(guided_map(params, rgb, mask, slot, n))
    row, col = np.unravel_index(np.argmax(gmap), gmap.shape)
    np.testing.assert_allclose(np.asarray(peak.uv)[slot], [col + 0.5, row + 0.5])
    valid = np.asarray(cell.valid)
    assert valid.sum() >= 10
    uv, level = np.asarray(cell.uv), np.asarray(cell.level)
    grid = receptive_field_grid("caffenet")
    for lv in (5, 4, 3):  # every pixel is a receptive-field centre offset + stride · index of its layer's grid
        stride, offset = grid[f"conv{lv}"]
        sel = valid & (level == lv)
        idx = (uv[sel] - offset) / stride
        np.testing.assert_allclose(idx, np.round(idx), atol=1e-5)
    # conv5: the centre of the filter's maximum unit on the masked conv5 map.
    acts, _ = masked_activations(params, preprocess(rgb, "caffenet")[0], jnp.asarray(mask), "caffenet")
    a5 = np.asarray(acts["conv5"])
    stride, offset = grid["conv5"]
    for k in np.nonzero(valid & (level == 5))[0]:
        row, col = np.unravel_index(np.argmax(a5[:, :, int(cell.ids[k, 0])]), a5.shape[:2])
        np.testing.assert_allclose(uv[k], [offset + stride * col, offset + stride * row], atol=1e-5)
    # Identical views re-find every feature, whichever localisation (points in the world frame).
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    cam = model.camera("cam").id
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    for hf in (cell, guided):
        xyz = se3.camera_to_world(hf.xyz, jnp.asarray(pos, jnp.float32), jnp.asarray(rot, jnp.float32))
        rep = rp.repeatability(hf, xyz, hf, xyz, IDENTITY)
        assert float(rep.refound_fraction[0, 3]) == 1.0 and int(rep.n_valid[3]) == int(np.asarray(hf.valid).sum())
    with pytest.raises(ValueError, match="localize"):
        hierarchical_features_variant(params, rgb, depth, mask, camera, n, localize="argmax")
    with pytest.raises(ValueError, match="localize"):
        hierarchical_features_variant(params, rgb, depth, mask, camera, n, localize="peak", backprop="crops")
