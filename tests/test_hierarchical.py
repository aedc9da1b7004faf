"""Hierarchical CNN features (ICRA'17 §III-A) against a slow reference, and their invariances.

The reference is written the obvious way and shares no code with the fast path except the per-layer masks
(`layer_masks`, tested by hand here): the preprocessed image times the (dilated) mask as the network input,
its own masked conv stack, one `jax.grad` per traced unit through it (with the trace partials taken as
gradients w.r.t. perturbations added to conv4 / conv3), a from-scratch guided-ReLU network for localization
(gradients w.r.t. that masked input), Python loops and NumPy for selection and nearest points.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from _boxes_scene import render_boxes
from atgjax.geometry import Camera, cluster_masks, depth_to_points, segment_objects
from atgjax.vision import ARCH_SPECS, init_params, lrn, max_pool, preprocess
from atgjax.vision.guided import guided_relu
from atgjax._reference.localisation import hierarchical_features_variant
from atgjax.vision.hierarchical import hierarchical_features, layer_masks, num_features

# One jitted entry point for every test: shapes and static options repeat, so compiles are shared.
features = jax.jit(hierarchical_features, static_argnames=("n_per_layer", "arch"))
variant = jax.jit(hierarchical_features_variant, static_argnames=("n_per_layer", "arch", "backprop"))


def _over_clusters(params, rgb, depth, masks, camera, point_masks, n_per_layer=(3, 3, 3), arch="caffenet"):
    return jax.vmap(lambda m, pm: hierarchical_features(params, rgb, depth, m, camera, n_per_layer, arch,
                                                        point_mask=pm))(masks, point_masks)


features_vmap = jax.jit(_over_clusters, static_argnames=("n_per_layer", "arch"))


@pytest.fixture(scope="module")
def caffenet():
    return init_params(jax.random.key(0), "caffenet", include_fc=False)


def _scene(size, cluster=0):
    rgb, depth, seg, model = render_boxes(size)
    camera = Camera.from_mujoco(model, "cam", size, size)
    s = jax.jit(lambda d, k: segment_objects(d, camera, k, max_clusters=3, min_size=5, dilate_px=4))(
        jnp.asarray(depth), jax.random.key(0))
    labels = np.asarray(s.labels)
    return rgb, depth, np.asarray(s.masks[cluster]), (labels == cluster).astype(np.float32), camera, seg, labels


# ----------------------------------------------------------------------------------------------------- reference
def _reference(params, rgb, depth, mask, point_mask, camera, n_per_layer, arch):
    n5, n4, n3 = n_per_layer
    spec = ARCH_SPECS[arch]
    x = preprocess(rgb, arch) * np.asarray(mask, np.float32)[None, :, :, None]  # (1, H, W, 3), 0 off the mask
    shapes, h = {}, x.shape[1:3]
    for j in range(1, 6):  # grid sizes by the textbook formulas
        c = spec.convs[f"conv{j}"]
        if "pool" in c.pool_lrn_before:
            h = tuple((-(-(n - 3) // 2) if spec.ceil_pool else (n - 3) // 2) + 1 for n in h)
        h = tuple((n + 2 * c.pad - c.kernel) // c.stride + 1 for n in h)
        shapes[f"conv{j}"] = h
    lm = layer_masks(jnp.asarray(mask), shapes, arch)

    def net(image, eps3, eps4, relu):
        """The masked conv stack from the image, with perturbations added to conv3 and conv4."""
        out, h = {}, image
        for j in range(1, 6):
            c = spec.convs[f"conv{j}"]
            if "pool" in c.pool_lrn_before:
                h = max_pool(h, spec.ceil_pool)
            if "lrn" in c.pool_lrn_before:
                h = lrn(h)
            p = params[f"conv{j}"]
            z = lax.conv_general_dilated(h, p["w"], (c.stride,) * 2, [(c.pad, c.pad)] * 2,
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"), feature_group_count=c.groups)
            h = relu(z + p["b"][None, None, None, :]) * lm[f"conv{j}"][None, :, :, None]
            h = h + {3: eps3, 4: eps4}.get(j, 0.0)
            out[j] = h
        return out

    zeros3 = jnp.zeros((1,) + shapes["conv3"] + (spec.convs["conv3"].out,))
    zeros4 = jnp.zeros((1,) + shapes["conv4"] + (spec.convs["conv4"].out,))
    a = {j: np.asarray(v[0]) for j, v in net(x, zeros3, zeros4, jax.nn.relu).items()}

    def top(score, n):
        return [int(i) for i in np.argsort(-score, kind="stable")[:n]]

    def argmax2(x2):
        i = int(np.argmax(x2))
        return (i // x2.shape[1], i % x2.shape[1]), float(x2.reshape(-1)[i])

    @jax.jit
    def grad5(y, x_, ch):  # d a5[y, x, ch] / d a4, through the whole network
        return jax.grad(lambda e: net(x, zeros3, e, jax.nn.relu)[5][0, y, x_, ch])(zeros4)

    @jax.jit
    def grad4(y, x_, ch):  # d a4[y, x, ch] / d a3
        return jax.grad(lambda e: net(x, e, zeros4, jax.nn.relu)[4][0, y, x_, ch])(zeros3)

    def partials(layer, yx, ch, value):
        """value * d(unit)/d(layer below), gated by the lower layer firing: one jax.grad per unit."""
        g = np.asarray((grad5 if layer == 5 else grad4)(yx[0], yx[1], ch))[0] * value
        return np.where(a[layer - 1] > 0, g, 0.0)

    feats = []  # (ids, level, response, layer, yx, ch)
    level4, level3 = [], []
    for f5 in top(np.log1p(a[5]).sum((0, 1)), n5):
        yx5, r5 = argmax2(a[5][:, :, f5])
        feats.append(((f5, -1, -1), 5, r5, 5, yx5, f5))
        if n4:
            g4 = partials(5, yx5, f5, r5)
            for f4 in top(np.log1p(np.maximum(g4, 0)).sum((0, 1)), n4):
                yx4, r4 = argmax2(g4[:, :, f4])
                level4.append(((f5, f4, -1), 4, r4, 4, yx4, f4))
                if n3:
                    g3 = partials(4, yx4, f4, r4)
                    for f3 in top(np.log1p(np.maximum(g3, 0)).sum((0, 1)), n3):
                        yx3, r3 = argmax2(g3[:, :, f3])
                        level3.append(((f5, f4, f3), 3, r3, 3, yx3, f3))
    feats += level4 + level3  # breadth-first slot order

    guided = {layer: jax.jit(lambda y, x_, ch, layer=layer: jax.grad(
        lambda img: net(img, zeros3, zeros4, guided_relu)[layer][0, y, x_, ch])(x)) for layer in (3, 4, 5)}
    points, ok = (np.asarray(v) for v in depth_to_points(jnp.asarray(depth), camera))
    cand = ok & (point_mask > 0.5)
    rows, cols = np.nonzero(cand)
    out = []
    for ids, level, resp, layer, yx, ch in feats:
        grad = guided[layer](yx[0], yx[1], ch)
        w = np.abs(np.asarray(grad[0])).sum(-1)
        vv, uu = np.meshgrid(np.arange(w.shape[0]) + 0.5, np.arange(w.shape[1]) + 0.5, indexing="ij")
        uv = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        k = np.argmin((rows + 0.5 - uv[1]) ** 2 + (cols + 0.5 - uv[0]) ** 2)
        out.append((ids, level, resp, uv, points[rows[k], cols[k]]))
    return out


def test_layer_masks_hand_worked():
    # caffenet conv1: unit i has its receptive field [4i, 4i + 11), centre 4i + 5.5, cell [4i + 3.5, 4i + 7.5).
    # A mask of image columns 8..11 (1-D, 1 row): unit 1 -> cell [7.5, 11.5): overlap 0.5 (col 7 excluded,
    # col 8..10 full = 3, col 11 half = 0.5) -> 3.5 / 4 = 0.875; unit 2 -> [11.5, 15.5): col 11 half -> 0.125.
    mask = jnp.zeros((67, 67)).at[:, 8:12].set(1.0)  # the same in every row
    out = layer_masks(mask, {f"conv{j}": (n, n) for j, n in zip(range(1, 6), (15, 7, 3, 3, 3))}, "caffenet")
    m1 = np.asarray(out["conv1"])[5]
    np.testing.assert_allclose(m1[:4], [0.0, 0.875, 0.125, 0.0], atol=1e-6)
    # conv3 unit 0: centre 17.5, cell [9.5, 25.5): cols 10, 11 full, col 9 half -> 2.5 / 16.
    np.testing.assert_allclose(np.asarray(out["conv3"])[1, 0], 2.5 / 16, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("arch,size,n_per_layer", [("caffenet", 99, (2, 2, 2)), ("torchvision", 67, (3, 2, 0))])
def test_matches_slow_reference(arch, size, n_per_layer):
    params = init_params(jax.random.key(1), arch, include_fc=False)
    rgb, depth, mask, pmask, camera, _, _ = _scene(size)
    hf = features(params, rgb, depth, mask, camera, n_per_layer, arch, point_mask=pmask)
    ref = _reference(params, rgb, depth, mask, pmask, camera, n_per_layer, arch)
    assert hf.ids.shape == (num_features(n_per_layer), 3) == (len(ref), 3)
    np.testing.assert_array_equal(np.asarray(hf.ids), np.array([r[0] for r in ref]))
    np.testing.assert_array_equal(np.asarray(hf.level), np.array([r[1] for r in ref]))
    np.testing.assert_allclose(np.asarray(hf.response), np.array([r[2] for r in ref]), rtol=1e-4, atol=1e-6)
    assert np.asarray(hf.valid).all()
    np.testing.assert_allclose(np.asarray(hf.uv), np.array([r[3] for r in ref]), atol=0.02)
    np.testing.assert_allclose(np.asarray(hf.xyz), np.array([r[4] for r in ref]), atol=1e-6)


@pytest.mark.slow
def test_crop_equals_whole_grid_vmap_and_features_on_boxes(caffenet):
    # 131 px: level-3 units back-propagate through a 99-px image window, level 4 through 131 of 131.
    size = 131
    rgb, depth, _, _, camera, seg, labels = _scene(size)
    masks = cluster_masks(jnp.asarray(labels), 3, dilate_px=4)
    pmasks = (labels[None] == np.arange(3)[:, None, None]).astype(np.float32)
    batched = features_vmap(caffenet, rgb, depth, masks, camera, pmasks)
    whole = variant(caffenet, rgb, depth, masks[0], camera, point_mask=pmasks[0], backprop="whole")
    one = jax.tree_util.tree_map(lambda v: v[0], batched)
    for name in ("ids", "level", "valid"):
        np.testing.assert_array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(whole, name)))
    for name in ("response", "uv", "xyz"):
        np.testing.assert_allclose(np.asarray(getattr(one, name)), np.asarray(getattr(whole, name)),
                                   rtol=1e-5, atol=1e-4)
    # On the rendered scene, valid features lie on the box surfaces (within 5 mm of the box's points).
    points = np.asarray(depth_to_points(jnp.asarray(depth), camera)[0])
    for c in range(3):
        geom = np.bincount(seg[labels == c]).argmax()
        assert geom >= 1  # a box, not the table
        obj = points[seg == geom]
        valid = np.asarray(batched.valid[c])
        assert valid.sum() >= 30
        xyz = np.asarray(batched.xyz[c])[valid]
        dist = np.sqrt(((xyz[:, None, :] - obj[None, :, :]) ** 2).sum(-1)).min(1)
        assert dist.max() < 0.005, dist.max()


def test_pre_activation_mirrors_conv_layer():
    from atgjax.vision import conv_layer
    from atgjax.vision.guided import pre_activation

    for arch in ("caffenet", "torchvision"):
        params = init_params(jax.random.key(2), arch, include_fc=False)
        x = jax.random.normal(jax.random.key(3), (1, 67, 67, 3))
        for name in ("conv1", "conv2", "conv3", "conv4", "conv5"):
            ref = conv_layer(params, name, x, arch)
            np.testing.assert_allclose(np.asarray(jax.nn.relu(pre_activation(params, arch, name, x))),
                                       np.asarray(ref), rtol=1e-5, atol=1e-5)
            x = ref


def _paste(canvas_hw, patch, top, left, fill):
    out = np.full(canvas_hw + patch.shape[2:], fill, patch.dtype)
    out[top:top + patch.shape[0], left:left + patch.shape[1]] = patch
    return out


def test_translation_by_16_px(caffenet):
    # The 99-px scene pasted on a 131 x 163 canvas at columns 16 and 32: the conv3-conv5 stride is 16 px.
    rgb, depth, mask, pmask, _, _, _ = _scene(99)
    camera = Camera.from_fovy(45.0, 163, 131)
    out = []
    for left in (16, 32):
        r, d, m, pm = (_paste((131, 163), a, 16, left, v) for a, v in
                       ((rgb, 0.5), (depth, 0.0), (mask, 0.0), (pmask, 0.0)))
        out.append(features(caffenet, r, d, m, camera, point_mask=pm))
    a, b = out
    np.testing.assert_array_equal(np.asarray(a.ids), np.asarray(b.ids))
    both = np.asarray(a.valid) & np.asarray(b.valid)
    assert both.sum() >= 30
    shift = np.asarray(b.uv)[both] - np.asarray(a.uv)[both]
    np.testing.assert_allclose(shift[:, 0], 16.0, atol=1.0)
    np.testing.assert_allclose(shift[:, 1], 0.0, atol=1.0)


def test_pixels_outside_dilated_mask_change_nothing(caffenet):
    rgb, depth, mask, pmask, camera, _, _ = _scene(99)
    # Every pixel not in the dilated mask (0 px margin: its ring of direct neighbours included) gets noise.
    outside = mask == 0
    assert 0.3 < outside.mean() < 0.95 and set(np.unique(mask)) == {0.0, 1.0}
    rng = np.random.default_rng(0)
    rgb2 = np.where(outside[..., None], rng.uniform(size=rgb.shape), rgb).astype(np.float32)
    depth2 = np.where(outside, rng.uniform(0.2, 2.0, depth.shape), depth).astype(np.float32)
    a = features(caffenet, rgb, depth, mask, camera, point_mask=pmask)
    b = features(caffenet, rgb2, depth2, mask, camera, point_mask=pmask)
    assert np.asarray(a.valid).sum() >= 30
    for name in ("ids", "level", "valid", "response", "uv", "xyz"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)
    # The same for the crop path and whole grids (the masked input feeds every path; N = 1: small compiles).
    for kw in (dict(backprop="crops"), dict(backprop="whole")):
        fn = jax.jit(lambda r, d, kw=kw: hierarchical_features_variant(caffenet, r, d, mask, camera, (1, 1, 1),
                                                                       point_mask=pmask, **kw))
        a, b = fn(rgb, depth), fn(rgb2, depth2)
        for name in ("ids", "response", "uv", "xyz", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)


def test_vmap_over_images_equals_single_calls(caffenet):
    rgb, depth, mask, pmask, camera, _, _ = _scene(99)
    # A second, different view: the scene mirrored left-right.
    views = [(rgb, depth, mask, pmask), tuple(np.ascontiguousarray(v[:, ::-1]) for v in (rgb, depth, mask, pmask))]
    stacked = [np.stack(v) for v in zip(*views)]
    batched = jax.jit(jax.vmap(lambda p, r, d, m, pm: hierarchical_features(p, r, d, m, camera, point_mask=pm),
                               in_axes=(None, 0, 0, 0, 0)))(caffenet, *stacked)
    singles = [features(caffenet, r, d, m, camera, point_mask=pm) for r, d, m, pm in views]
    assert not np.array_equal(np.asarray(singles[0].ids), np.asarray(singles[1].ids))  # two different views
    for i, one in enumerate(singles):
        assert np.asarray(one.valid).sum() >= 30
        for name in ("ids", "level", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(batched, name)[i]), np.asarray(getattr(one, name)))
        # Measured on the CPU: responses identical, pixels within 1e-5 px (batched vs unbatched rounding).
        np.testing.assert_allclose(np.asarray(batched.response[i]), np.asarray(one.response), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(np.asarray(batched.uv[i]), np.asarray(one.uv), rtol=0, atol=1e-4)
        np.testing.assert_allclose(np.asarray(batched.xyz[i]), np.asarray(one.xyz), rtol=0, atol=1e-6)


def test_pictures_and_guided_map_centroid(caffenet, tmp_path):
    from PIL import Image

    from atgjax.vision.draw import draw_features, draw_guided_map, draw_points_3d
    from atgjax.vision.hierarchical import guided_map

    rgb, depth, mask, pmask, camera, _, _ = _scene(99)
    hf = features(caffenet, rgb, depth, mask, camera, point_mask=pmask)
    valid, level = np.asarray(hf.valid), np.asarray(hf.level)
    slot = int(np.nonzero(valid & (level == 3))[0][0])  # a conv3 feature: the longest chain to the image
    gmap = np.asarray(jax.jit(guided_map, static_argnames=("slot", "n_per_layer", "arch"))(
        caffenet, rgb, mask, slot=slot))
    assert gmap.shape == mask.shape and gmap.min() >= 0 and gmap.sum() > 0
    vv, uu = np.meshgrid(np.arange(99) + 0.5, np.arange(99) + 0.5, indexing="ij")
    centroid = np.array([(gmap * uu).sum(), (gmap * vv).sum()]) / gmap.sum()
    np.testing.assert_allclose(centroid, np.asarray(hf.uv[slot]), atol=1e-3)  # the feature's pixel, by definition
    points, ok = depth_to_points(jnp.asarray(depth), camera)
    paths = [draw_features(rgb, hf, tmp_path / "features.png"),
             draw_guided_map(rgb, gmap, tmp_path / "guided.png", feature_ids=np.asarray(hf.ids[slot])),
             draw_points_3d(points, ok, hf, tmp_path / "points.png", rgb=rgb)]
    for path in paths:
        assert path.stat().st_size > 0
        with Image.open(path) as im:
            im.load()
            pix = np.asarray(im.convert("RGB"))
        assert im.format == "PNG" and min(pix.shape[:2]) > 50 and len(np.unique(pix.reshape(-1, 3), axis=0)) > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features.png", "guided.png", "points.png"]  # atomic


def test_bad_inputs_and_empty_mask(caffenet):
    rgb, depth, mask, pmask, camera, _, _ = _scene(99)
    # A mask over pixels with no valid depth: every feature invalid, nothing NaN.
    hole = np.where(mask > 0, 0.0, depth).astype(np.float32)
    hf = features(caffenet, rgb, hole, mask, camera, (2, 2, 0))
    assert hf.ids.shape == (6, 3) and not np.asarray(hf.valid).any()
    for leaf in jax.tree_util.tree_leaves(hf):
        assert np.all(np.isfinite(np.asarray(leaf, np.float32)))
    # An empty mask: all invalid too.
    hf = features(caffenet, rgb, depth, np.zeros_like(mask), camera, (2, 2, 0))
    assert not np.asarray(hf.valid).any()
    bad = [
        ("rgb", dict(rgb=rgb[..., 0])),
        ("rgb", dict(rgb=rgb.astype(np.int32))),
        ("depth", dict(depth=depth[:-1])),
        ("mask", dict(mask=mask.astype(np.int32))),
        ("mask", dict(mask=mask[None])),
        ("camera", dict(camera=Camera.from_fovy(45.0, 67, 67))),
        ("n_per_layer", dict(n_per_layer=(3, 0, 3))),
        ("n_per_layer", dict(n_per_layer=(0, 3, 3))),
    ]
    for name, kw in bad:
        args = dict(params=caffenet, rgb=rgb, depth=depth, mask=mask, camera=camera) | kw
        with pytest.raises(ValueError, match=name):
            hierarchical_features(**args)


# ------------------------------------------------------------------------------------------- PyTorch reference
def _torch_trace(params, rgb, mask, n_per_layer, arch):
    """The trace by benchmarks/_torch_trace.py (torch.nn.functional pooling, LRN and convolutions, autograd,
    a guided-ReLU `autograd.Function`), fed the same masked network input and per-layer masks (`layer_masks`,
    hand-checked above) as ours. Returns its dict for the one image (ids, response, uv, guided_map)."""
    import importlib.util
    from pathlib import Path

    import torch

    from atgjax.vision.hierarchical import masked_activations, masked_input

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "_torch_trace.py"
    spec = importlib.util.spec_from_file_location("_torch_trace", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    x = preprocess(jnp.asarray(rgb), arch)[0]
    _, masks = masked_activations(params, x, jnp.asarray(mask), arch)
    image = torch.from_numpy(np.asarray(masked_input(x, jnp.asarray(mask))).transpose(2, 0, 1)[None].copy())
    layer_masks_t = [torch.from_numpy(np.array(masks[f"conv{j}"])[None]) for j in range(1, 6)]
    with torch.enable_grad():
        out = module.build(params, arch, "cpu")(image, layer_masks_t, n_per_layer, guided_maps=True)
    return {k: v[0] for k, v in out.items()}


# Measured 2026-12-19 (CPU, float32 on both sides, PyTorch 2.13): all ids equal; responses within 8.5e-7
# (caffenet) and 1.5e-6 (torchvision) relative; pixels within 1.1e-5 px; the conv3 guided map within 3.3e-7 of its
# peak, with the same 1849 non-zero pixels. Tolerances ~10x those.
@pytest.mark.parametrize("arch,size,n_per_layer,key", [("caffenet", 99, (3, 3, 3), 0),
                                                       ("torchvision", 67, (3, 2, 0), 1)])
def test_matches_pytorch_trace(caffenet, arch, size, n_per_layer, key):
    # The same programs as test_pictures_and_guided_map_centroid (caffenet, 99 px, N = (3, 3, 3), its conv3 slot's
    # guided map) and test_matches_slow_reference (torchvision, 67 px): no compile of their own.
    params = caffenet if arch == "caffenet" else init_params(jax.random.key(key), arch, include_fc=False)
    rgb, depth, mask, pmask, camera, _, _ = _scene(size)
    hf = features(params, rgb, depth, mask, camera, n_per_layer, arch, point_mask=pmask)
    ref = _torch_trace(params, rgb, mask, n_per_layer, arch)
    assert np.asarray(hf.valid).all()
    np.testing.assert_array_equal(np.asarray(hf.ids), ref["ids"])  # every traced filter tuple
    np.testing.assert_allclose(np.asarray(hf.response), ref["response"], rtol=2e-5, atol=0)
    np.testing.assert_allclose(np.asarray(hf.uv), ref["uv"], rtol=0, atol=1e-4)  # px
    if arch == "caffenet":
        from atgjax.vision.hierarchical import guided_map

        level = np.asarray(hf.level)
        slot = int(np.nonzero(level == 3)[0][0])
        gmap = np.asarray(jax.jit(guided_map, static_argnames=("slot", "n_per_layer", "arch"))(
            params, rgb, mask, slot=slot))
        tmap = ref["guided_map"][slot]
        assert (tmap > 0).sum() > 100
        np.testing.assert_array_equal(gmap > 0, tmap > 0)  # the same receptive field, the same guided zeros
        np.testing.assert_allclose(gmap, tmap, rtol=0, atol=3e-6 * tmap.max())
