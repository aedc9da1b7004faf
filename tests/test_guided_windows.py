"""The exact-window guided backpropagation (`atgjax.vision.guided_windows`) against independent references.

- `transpose_conv` (every method) equals `jax.vjp` of the VALID strided / grouped convolution.
- `guided_windows` for units of every layer, at the grid corners (windows leave the grid) and inside, equals a
  whole-image `jax.grad` through a from-scratch masked network whose ReLUs are `guided_relu`, written here,
  at the masked network input (the preprocessed image times the mask).
- `hierarchical_features` (windows) equals the session-1 per-unit crop path (`atgjax._reference.localisation`,
  backprop "crops"), and so do the reference's other transposes and (within a pixel) its bfloat16 backward.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from atgjax.geometry import Camera
from atgjax.vision import ARCH_SPECS, init_params, lrn, max_pool, preprocess
from atgjax.vision import guided_windows as gw
from atgjax.vision.guided import guided_relu
from atgjax._reference.localisation import hierarchical_features_variant
from atgjax.vision.hierarchical import hierarchical_features, masked_activations


def test_guided_relu_backward_rule_hand_made():
    # Guided backpropagation (Springenberg et al.; paper 000 §III-A2): the backward pass lets g through only where
    # the forward input x > 0 AND g > 0. Every sign combination, with zeros on either side:
    #   x:   2   3  -1  -4   0   0   5   1.5
    #   g:   1  -2   3  -5   2  -1   0   0.25
    #   ->   1   0   0   0   0   0   0   0.25   (plain ReLU's vjp: 1  -2  0  0  0  0  0  0.25)
    x = jnp.array([2.0, 3.0, -1.0, -4.0, 0.0, 0.0, 5.0, 1.5])
    g = jnp.array([1.0, -2.0, 3.0, -5.0, 2.0, -1.0, 0.0, 0.25])
    y, vjp = jax.vjp(guided_relu, x)
    np.testing.assert_array_equal(np.asarray(y), [2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 5.0, 1.5])  # forward = max(x, 0)
    np.testing.assert_array_equal(np.asarray(vjp(g)[0]), [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25])
    _, relu_vjp = jax.vjp(jax.nn.relu, x)
    np.testing.assert_array_equal(np.asarray(relu_vjp(g)[0]), [1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25])
    # Chained: d/dx of sum(c * guided_relu(w * x)) with the gate on the incoming cotangent c·1 (not on w):
    # units 0, 1: x·w = 2·(-1) < 0 -> 0; 1·3 > 0 but c = -1 -> 0; unit 2: 0.5·2 > 0, c = 4 -> 4·w = 8.
    w, c = jnp.array([-1.0, 3.0, 2.0]), jnp.array([1.0, -1.0, 4.0])
    grad = jax.grad(lambda v: jnp.sum(c * guided_relu(w * v)))(jnp.array([2.0, 1.0, 0.5]))
    np.testing.assert_array_equal(np.asarray(grad), [0.0, 0.0, 8.0])
    # vmap and jit keep the rule (the custom_vjp batches elementwise)
    batched = jax.jit(jax.vmap(lambda xi, gi: jax.vjp(guided_relu, xi)[1](gi)[0]))(x[:, None], g[:, None])
    np.testing.assert_array_equal(np.asarray(batched[:, 0]), [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25])


@pytest.mark.parametrize("kernel,stride,groups,cin,cout", [(11, 4, 1, 3, 8), (5, 1, 2, 8, 6), (3, 1, 1, 4, 5)])
def test_transpose_conv_equals_vjp(kernel, stride, groups, cin, cout):
    w = jax.random.normal(jax.random.key(0), (kernel, kernel, cin // groups, cout))
    n = 3
    m = (n - 1) * stride + kernel
    cot = jax.random.normal(jax.random.key(1), (2, n, n, cout))

    def conv(x):
        return lax.conv_general_dilated(x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                        feature_group_count=groups)

    (ref,) = jax.vjp(conv, jnp.zeros((2, m, m, cin)))[1](cot)
    for method in gw.TRANSPOSES:
        if method == "s2d" and groups > 1:
            continue
        out = gw.transpose_conv(cot, w, stride, groups, method)
        assert out.shape == ref.shape
        np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-5, atol=1e-5 * float(jnp.abs(ref).max()))


def _image(size, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    rgb = np.full((size, size, 3), 0.4, np.float32)
    for _ in range(6):
        cy, cx, sig = rng.uniform(0, size), rng.uniform(0, size), rng.uniform(4, 12)
        rgb += (np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sig ** 2))[..., None] * rng.uniform(-0.5, 0.5, 3))
    mask = (((yy - size / 2) / (0.4 * size)) ** 2 + ((xx - size / 2) / (0.45 * size)) ** 2 < 1).astype(np.float32)
    return np.clip(rgb, 0, 1).astype(np.float32), mask


@pytest.mark.slow
@pytest.mark.parametrize("arch,size", [("caffenet", 99), ("torchvision", 67)])
def test_guided_windows_equal_whole_image_guided_grad(arch, size):
    params = init_params(jax.random.key(1), arch, include_fc=False)
    rgb, mask = _image(size)
    x = preprocess(jnp.asarray(rgb), arch)[0]
    acts, lm = masked_activations(params, x, jnp.asarray(mask), arch)  # masks the image before conv1 itself
    x = x * jnp.asarray(mask)[:, :, None]  # the network input: 0 off the mask
    outputs = [acts[f"conv{j}"] for j in range(1, 6)]
    masks = [lm[f"conv{j}"] for j in range(1, 6)]
    plan = gw.window_plan(arch, x.shape[:2])
    fwd = gw.window_inputs(plan, outputs, masks)
    spec = ARCH_SPECS[arch]

    def guided_net(img, layer):
        """From scratch: the masked conv stack with guided ReLUs, up to conv `layer`."""
        h = img[None]
        for j in range(1, layer + 1):
            c = spec.convs[f"conv{j}"]
            if "pool" in c.pool_lrn_before:
                h = max_pool(h, spec.ceil_pool)
            if "lrn" in c.pool_lrn_before:
                h = lrn(h)
            p = params[f"conv{j}"]
            z = lax.conv_general_dilated(h, p["w"], (c.stride,) * 2, [(c.pad, c.pad)] * 2,
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"), feature_group_count=c.groups)
            h = guided_relu(z + p["b"][None, None, None, :]) * masks[j - 1][None, :, :, None]
        return h[0]

    rng = np.random.default_rng(0)
    for layer in (3, 5):  # every chain runs through conv2's pool + LRN and conv1
        a = np.asarray(outputs[layer - 1])
        h, w = a.shape[:2]
        ys = np.array([0, h - 1, 0, h - 1, *rng.integers(0, h, 3)])
        xs = np.array([0, w - 1, w - 1, 0, *rng.integers(0, w, 3)])
        chs = np.array([int(np.argmax(a[y, x_])) for y, x_ in zip(ys, xs)])  # a firing filter where one fires
        yx = jnp.asarray(np.stack([ys, xs], 1), jnp.int32)
        grad_fn = jax.jit(lambda y, x_, ch, layer=layer: jax.grad(lambda img: guided_net(img, layer)[y, x_, ch])(x))
        refs = [np.asarray(grad_fn(int(y), int(x_), int(ch))) for y, x_, ch in zip(ys, xs, chs)]
        assert sum(float(np.abs(r).sum()) > 0 for r in refs) >= 3
        for method in ("auto", "conv"):  # auto: s2d conv1 and, on the CPU, matmul above
            start, grad = jax.jit(lambda f, yx, ch, layer=layer, method=method: gw.guided_windows(
                params, plan, f, layer, yx, ch, transpose=method))(fwd, yx, jnp.asarray(chs))
            start, grad = np.asarray(start), np.asarray(grad)
            m = grad.shape[1]
            for i, ref in enumerate(refs):
                full = np.zeros((size + 2 * m, size + 2 * m, 3), np.float32)
                full[start[i, 0] + m:start[i, 0] + 2 * m, start[i, 1] + m:start[i, 1] + 2 * m] = grad[i]
                inner = full[m:m + size, m:m + size]
                assert np.abs(full).sum() == pytest.approx(np.abs(inner).sum())  # nothing outside the image
                scale = max(float(np.abs(ref).max()), 1e-30)
                np.testing.assert_allclose(inner, ref, rtol=0, atol=2e-5 * scale, err_msg=f"{layer} {method} {i}")
            uv, mass = gw.window_centroids(jnp.asarray(start), jnp.asarray(grad))
            for i, ref in enumerate(refs):
                wgt = np.abs(ref).sum(-1)
                assert float(mass[i]) == pytest.approx(float(wgt.sum()), rel=1e-4, abs=1e-30)
                if wgt.sum() > 0:
                    vv, uu = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
                    expect = [(wgt * uu).sum() / wgt.sum(), (wgt * vv).sum() / wgt.sum()]
                    np.testing.assert_allclose(np.asarray(uv[i]), expect, atol=1e-3)


@pytest.mark.slow
def test_windows_path_equals_crops_path():
    size = 67
    params = init_params(jax.random.key(2), "caffenet", include_fc=False)
    rgb, mask = _image(size, seed=3)
    depth = np.full((size, size), 0.7, np.float32)
    camera = Camera.from_fovy(45.0, size, size)

    def run(**kw):
        fn = hierarchical_features_variant if kw else hierarchical_features  # no keywords: production
        return jax.jit(lambda r, d, m: fn(params, r, d, m, camera, (2, 2, 2), **kw))(rgb, depth, mask)

    crops = run(backprop="crops")
    assert np.asarray(crops.valid).sum() >= 6
    for kw in (dict(), dict(transpose=("conv", "matmul", "conv", "matmul", "conv"))):  # auto; mixed per layer
        new = run(**kw)
        for name in ("ids", "level", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(new, name)), np.asarray(getattr(crops, name)))
        np.testing.assert_array_equal(np.asarray(new.response), np.asarray(crops.response))  # the same trace
        np.testing.assert_allclose(np.asarray(new.uv), np.asarray(crops.uv), atol=1e-3)
        np.testing.assert_allclose(np.asarray(new.xyz), np.asarray(crops.xyz), atol=1e-6)
    # bfloat16 backward: same ids (the trace is float32), pixels within a pixel.
    bf = run(backward_dtype=jnp.bfloat16)
    np.testing.assert_array_equal(np.asarray(bf.ids), np.asarray(crops.ids))
    np.testing.assert_allclose(np.asarray(bf.uv), np.asarray(crops.uv), atol=1.0)
    with pytest.raises(ValueError, match="backprop"):
        hierarchical_features_variant(params, rgb, depth, mask, camera, backprop="nope")
