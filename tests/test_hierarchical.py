"""Hierarchical CNN features (ICRA'17 §III-A) against a slow reference, and their invariances.

The reference is written the obvious way and shares no code with the fast path except the masked forward
(`conv_activations`, tested by the AlexNet tests): one `jax.grad` per traced unit through the whole network
(with the trace partials taken as gradients w.r.t. perturbations added to conv4 / conv3), a from-scratch
guided-ReLU network for localization, Python loops and NumPy for selection and nearest points.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from _boxes_scene import render_boxes
from atgjax.geometry import Camera, cluster_masks, depth_to_points, segment_objects
from atgjax.vision import ARCH_SPECS, conv_activations, init_params, lrn, max_pool, preprocess, resize_mask
from atgjax.vision.guided import guided_relu
from atgjax.vision.hierarchical import hierarchical_features, num_features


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
    x = preprocess(rgb, arch)  # (1, H, W, 3)
    m = jnp.asarray(mask)[None]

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
            h = relu(z + p["b"][None, None, None, :]) * resize_mask(m, z.shape[1:3])[..., None]
            h = h + {3: eps3, 4: eps4}.get(j, 0.0)
            out[j] = h
        return out

    acts = conv_activations(params, x, arch, mask=m)
    a = {j: np.asarray(acts[f"conv{j}"][0]) for j in range(1, 6)}
    zeros3, zeros4 = jnp.zeros((1,) + a[3].shape), jnp.zeros((1,) + a[4].shape)

    def top(score, n):
        return [int(i) for i in np.argsort(-score, kind="stable")[:n]]

    def argmax2(x2):
        i = int(np.argmax(x2))
        return (i // x2.shape[1], i % x2.shape[1]), float(x2.reshape(-1)[i])

    def partials(layer, yx, ch, value):
        """value * d(unit)/d(layer below), gated by the lower layer firing: one jax.grad, whole network."""
        def unit(eps):
            e3, e4 = (eps, zeros4) if layer == 4 else (zeros3, eps)
            return net(x, e3, e4, jax.nn.relu)[layer][0, yx[0], yx[1], ch]
        g = np.asarray(jax.grad(unit)(zeros4 if layer == 5 else zeros3))[0] * value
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

    points, ok = (np.asarray(v) for v in depth_to_points(jnp.asarray(depth), camera))
    cand = ok & (point_mask > 0.5)
    rows, cols = np.nonzero(cand)
    out = []
    for ids, level, resp, layer, yx, ch in feats:
        grad = jax.grad(lambda img: net(img, zeros3, zeros4, guided_relu)[layer][0, yx[0], yx[1], ch])(x)
        w = np.abs(np.asarray(grad[0])).sum(-1)
        vv, uu = np.meshgrid(np.arange(w.shape[0]) + 0.5, np.arange(w.shape[1]) + 0.5, indexing="ij")
        uv = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        k = np.argmin((rows + 0.5 - uv[1]) ** 2 + (cols + 0.5 - uv[0]) ** 2)
        out.append((ids, level, resp, uv, points[rows[k], cols[k]]))
    return out


@pytest.mark.parametrize("arch,size,n_per_layer", [("caffenet", 131, (2, 2, 2)), ("torchvision", 99, (3, 2, 0))])
def test_matches_slow_reference(arch, size, n_per_layer):
    params = init_params(jax.random.key(1), arch, include_fc=False)
    rgb, depth, mask, pmask, camera, _, _ = _scene(size)
    hf = jax.jit(lambda p, r, d, m, pm: hierarchical_features(p, r, d, m, camera, n_per_layer, arch, point_mask=pm))(
        params, rgb, depth, mask, pmask)
    ref = _reference(params, rgb, depth, mask, pmask, camera, n_per_layer, arch)
    assert hf.ids.shape == (num_features(n_per_layer), 3) == (len(ref), 3)
    np.testing.assert_array_equal(np.asarray(hf.ids), np.array([r[0] for r in ref]))
    np.testing.assert_array_equal(np.asarray(hf.level), np.array([r[1] for r in ref]))
    np.testing.assert_allclose(np.asarray(hf.response), np.array([r[2] for r in ref]), rtol=1e-4, atol=1e-6)
    assert np.asarray(hf.valid).all()
    np.testing.assert_allclose(np.asarray(hf.uv), np.array([r[3] for r in ref]), atol=0.02)
    np.testing.assert_allclose(np.asarray(hf.xyz), np.array([r[4] for r in ref]), atol=1e-6)


def test_crop_equals_whole_grid_and_vmap_over_clusters(caffenet):
    # 131 px: level-3 units back-propagate through a 99-px image window instead of the whole image.
    rgb, depth, _, _, camera, _, labels = _scene(131)
    masks = cluster_masks(jnp.asarray(labels), 3, dilate_px=4)
    f = jax.jit(lambda m: hierarchical_features(caffenet, rgb, depth, m, camera))
    batched = jax.jit(jax.vmap(lambda m: hierarchical_features(caffenet, rgb, depth, m, camera)))(masks)
    whole = jax.jit(lambda m: hierarchical_features(caffenet, rgb, depth, m, camera, crop=False))
    for c in range(3):
        one = f(masks[c])
        ref = whole(masks[c])
        for name in ("ids", "level", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(ref, name)))
            np.testing.assert_array_equal(np.asarray(getattr(batched, name)[c]), np.asarray(getattr(one, name)))
        for name in ("response", "uv", "xyz"):
            np.testing.assert_allclose(np.asarray(getattr(one, name)), np.asarray(getattr(ref, name)),
                                       rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(np.asarray(getattr(batched, name)[c]), np.asarray(getattr(one, name)),
                                       rtol=1e-5, atol=1e-4)
