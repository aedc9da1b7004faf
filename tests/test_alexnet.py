"""AlexNet port: CaffeNet golden test against an independent NumPy network, jit/vmap/mask properties, bfloat16.

The torchvision golden test against PyTorch's own activations is in test_weights.py (it goes through the loader).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax import vision

# float32 through five conv layers with ~10^3-term dot products: relative error a few 1e-7 per layer.
RTOL_F32 = 1e-5
# bfloat16 has an 8-bit mantissa (relative step 2^-8 = 0.4%); errors compound over five layers.
RTOL_BF16 = 5e-2

SIZE = {"caffenet": 71, "torchvision": 67}  # 71: CaffeNet's ceil-mode pooling differs from floor mode here


def _params_with_bias(arch, seed=0):
    """Seeded He weights plus non-zero biases (the default init has zero biases, which would hide bias bugs)."""
    params = vision.init_params(jax.random.PRNGKey(seed), arch, include_fc=False)
    keys = jax.random.split(jax.random.PRNGKey(seed + 100), len(params))
    return {name: {"w": p["w"], "b": 0.1 * jax.random.normal(k, p["b"].shape) + 0.05}
            for (name, p), k in zip(params.items(), keys)}


def _images(arch, batch=2, seed=1):
    s = SIZE[arch]
    return vision.preprocess(jax.random.uniform(jax.random.PRNGKey(seed), (batch, s, s, 3)), arch)


@pytest.fixture(scope="module", params=vision.ARCHS)
def setup(request):
    arch = request.param
    params = _params_with_bias(arch)
    images = _images(arch)
    return arch, params, images, vision.conv_activations(params, images, arch)


def _rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


# ----------------------------------------------------------------------------------------------------------------
# Independent NumPy CaffeNet (float64): grouped convolution, across-channel LRN, ceil-mode max pooling.
# Weights in Caffe's own layout (out, in/groups, kh, kw) straight from the .npz file, images NHWC.


def np_conv(x, w_oihw, b, stride, pad, groups):
    n, h, w_in, c = x.shape
    n_out, c_per_group, kh, kw = w_oihw.shape
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    oh = (h + 2 * pad - kh) // stride + 1
    ow = (w_in + 2 * pad - kw) // stride + 1
    out = np.zeros((n, oh, ow, n_out))
    o_per_group = n_out // groups
    for g in range(groups):
        xs = xp[..., g * c_per_group:(g + 1) * c_per_group]
        wg = w_oihw[g * o_per_group:(g + 1) * o_per_group]
        for dy in range(kh):
            for dx in range(kw):
                patch = xs[:, dy:dy + stride * (oh - 1) + 1:stride, dx:dx + stride * (ow - 1) + 1:stride, :]
                out[..., g * o_per_group:(g + 1) * o_per_group] += patch @ wg[:, :, dy, dx].T
    return np.maximum(out + b, 0.0)


def np_pool_ceil(x, k=3, s=2):
    n, h, w, c = x.shape
    oh, ow = int(np.ceil((h - k) / s)) + 1, int(np.ceil((w - k) / s)) + 1
    out = np.empty((n, oh, ow, c))
    for i in range(oh):
        for j in range(ow):
            out[:, i, j] = x[:, i * s:min(i * s + k, h), j * s:min(j * s + k, w)].max(axis=(1, 2))
    return out


def np_lrn(x, size=5, alpha=1e-4, beta=0.75, k=1.0):
    c = x.shape[-1]
    out = np.empty_like(x)
    for ch in range(c):
        lo, hi = max(0, ch - size // 2), min(c, ch + size // 2 + 1)
        out[..., ch] = x[..., ch] / (k + alpha / size * np.sum(x[..., lo:hi] ** 2, axis=-1)) ** beta
    return out


def np_caffenet(caffe, x):
    acts = {}
    x = np_conv(x, caffe["conv1.weight"], caffe["conv1.bias"], 4, 0, 1)
    acts["conv1"] = x
    x = np_conv(np_lrn(np_pool_ceil(x)), caffe["conv2.weight"], caffe["conv2.bias"], 1, 2, 2)
    acts["conv2"] = x
    x = np_conv(np_lrn(np_pool_ceil(x)), caffe["conv3.weight"], caffe["conv3.bias"], 1, 1, 1)
    acts["conv3"] = x
    x = np_conv(x, caffe["conv4.weight"], caffe["conv4.bias"], 1, 1, 2)
    acts["conv4"] = x
    acts["conv5"] = np_conv(x, caffe["conv5.weight"], caffe["conv5.bias"], 1, 1, 2)
    return acts


def test_caffenet_golden_vs_numpy(tmp_path):
    params = _params_with_bias("caffenet", seed=3)
    # Write the weights as a Caffe-layout .npz (what a converted .caffemodel looks like) and load them back.
    caffe = {}
    for name, p in params.items():
        caffe[f"{name}.weight"] = np.asarray(p["w"]).transpose(3, 2, 0, 1)  # HWIO -> OIHW
        caffe[f"{name}.bias"] = np.asarray(p["b"])
    assert caffe["conv2.weight"].shape == (256, 48, 5, 5)
    np.savez(tmp_path / "caffenet.npz", **caffe)
    loaded = vision.load_caffenet(tmp_path / "caffenet.npz")

    rgb = np.asarray(jax.random.uniform(jax.random.PRNGKey(5), (2, 71, 71, 3)))
    images = vision.preprocess(rgb, "caffenet")
    # Independent preprocessing: x255, RGB -> BGR, minus the mean pixel.
    bgr = rgb[..., ::-1].astype(np.float64) * 255.0 - np.array([104.00699, 116.66877, 122.67892])
    np.testing.assert_allclose(np.asarray(images), bgr, rtol=1e-6, atol=1e-4)

    ours = vision.conv_activations(loaded, images, "caffenet")
    ref = np_caffenet({k: v.astype(np.float64) for k, v in caffe.items()}, bgr)
    for name in vision.CONV_LAYERS:
        assert ours[name].shape == ref[name].shape, name
        assert _rel_err(ours[name], ref[name]) <= RTOL_F32, name
    assert ours["conv2"].shape == (2, 8, 8, 256)  # ceil mode: floor would give 7x7


# ----------------------------------------------------------------------------------------------------------------


def test_shapes_at_native_size():
    params = vision.init_params(jax.random.PRNGKey(0), "caffenet", include_fc=False)
    out = jax.eval_shape(lambda p, x: vision.conv_activations(p, x, "caffenet"), params,
                         jax.ShapeDtypeStruct((1, 227, 227, 3), jnp.float32))
    assert {k: v.shape[1:] for k, v in out.items()} == {
        "conv1": (55, 55, 96), "conv2": (27, 27, 256), "conv3": (13, 13, 384),
        "conv4": (13, 13, 384), "conv5": (13, 13, 256)}
    params = vision.init_params(jax.random.PRNGKey(0), "torchvision", include_fc=False)
    out = jax.eval_shape(lambda p, x: vision.conv_activations(p, x, "torchvision"), params,
                         jax.ShapeDtypeStruct((1, 224, 224, 3), jnp.float32))
    assert {k: v.shape[1:] for k, v in out.items()} == {
        "conv1": (55, 55, 64), "conv2": (27, 27, 192), "conv3": (13, 13, 384),
        "conv4": (13, 13, 256), "conv5": (13, 13, 256)}


def test_jit_equals_eager(setup):
    arch, params, images, eager = setup
    jitted = jax.jit(vision.conv_activations, static_argnames=("arch", "dtype"))(params, images, arch=arch)
    for name in vision.CONV_LAYERS:
        assert _rel_err(jitted[name], eager[name]) <= RTOL_F32, name


def test_vmap_equals_loop(setup):
    arch, params, images, _ = setup
    stacked = images[:, None]  # (N, 1, H, W, 3): vmap over N single-image batches
    vmapped = jax.vmap(lambda x: vision.conv_activations(params, x, arch))(stacked)
    for i in range(images.shape[0]):
        single = vision.conv_activations(params, images[i:i + 1], arch)
        for name in vision.CONV_LAYERS:
            assert _rel_err(vmapped[name][i], single[name]) <= RTOL_F32, (i, name)


def test_conv_layer_chain_equals_conv_activations(setup):
    arch, params, images, full = setup
    x = images
    for name in vision.CONV_LAYERS:
        x = vision.conv_layer(params, name, x, arch)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(full[name]))


def test_all_ones_mask_equals_unmasked(setup):
    arch, params, images, unmasked = setup
    ones = jnp.ones(images.shape[:3], jnp.float32)
    masked = vision.conv_activations(params, images, arch, mask=ones)
    for name in vision.CONV_LAYERS:
        np.testing.assert_array_equal(np.asarray(masked[name]), np.asarray(unmasked[name]))


def _receptive_fields(arch, n_cells):
    """Per layer: for each cell index along one axis, the inclusive pixel range [lo, hi] it can see.

    Composes (kernel, stride, pad) backwards: a cell i of a layer sees inputs [i*s - p, i*s - p + k - 1].
    """
    spec = vision.arch_spec(arch)
    chain, out = [], {}
    for name in vision.CONV_LAYERS:
        conv = spec.convs[name]
        if "pool" in conv.pool_lrn_before:
            chain.append((3, 2, 0))
        chain.append((conv.kernel, conv.stride, conv.pad))
        lo = hi = np.arange(n_cells[name])
        for k, s, p in reversed(chain):
            lo, hi = lo * s - p, hi * s - p + k - 1
        out[name] = (lo, hi)
    return out


def test_box_mask_zeroes_outside_receptive_field(setup):
    arch, params, images, unmasked = setup
    size = images.shape[1]
    r0, r1, c0, c1 = 20, 36, 8, 30  # box rows [20, 36), cols [8, 30)
    mask = np.zeros(images.shape[:3], np.float32)
    mask[:, r0:r1, c0:c1] = 1.0
    masked = vision.conv_activations(params, images, arch, mask=jnp.asarray(mask))
    rf = _receptive_fields(arch, {k: v.shape[1] for k, v in masked.items()})
    for name in vision.CONV_LAYERS:
        lo, hi = rf[name]
        rows_out = (hi < r0) | (lo > r1 - 1)
        cols_out = (hi < c0) | (lo > c1 - 1)
        act = np.asarray(masked[name])
        outside = rows_out[:, None] | cols_out[None, :]
        if outside.any():
            assert np.all(act[:, outside] == 0.0), name
        # The unmasked network is not zero there (so the test can fail), and the masked one is alive inside.
        if name == "conv1":
            assert np.any(np.asarray(unmasked[name])[:, outside] > 0)
        assert np.any(act[:, ~outside] > 0), name
    assert size >= r1 and size >= c1


def test_resize_mask_hand_cases():
    # 4 -> 2: each cell averages two pixels: [1, 0 | 0, 1] -> [0.5, 0.5].
    m = jnp.asarray(np.array([[1, 0, 0, 1]] * 4, np.float32))[None]
    np.testing.assert_allclose(np.asarray(vision.resize_mask(m, (2, 2)))[0], [[0.5, 0.5], [0.5, 0.5]])
    # 3 -> 2 along columns: cell 0 covers [0, 1.5): (m0 + 0.5 m1) / 1.5 = (1 + 0.5 * 0) / 1.5 = 2/3.
    m = jnp.asarray(np.array([[1, 0, 0]], np.float32))[None]
    np.testing.assert_allclose(np.asarray(vision.resize_mask(m, (1, 2)))[0], [[2 / 3, 0.0]], rtol=1e-6)
    # Same size: identity.
    m = jax.random.uniform(jax.random.PRNGKey(0), (2, 5, 7))
    np.testing.assert_array_equal(np.asarray(vision.resize_mask(m, (5, 7))), np.asarray(m))


def test_bfloat16_path_close_to_float32(setup):
    arch, params, images, f32 = setup
    bf16 = vision.conv_activations(params, images, arch, dtype=jnp.bfloat16)
    for name in vision.CONV_LAYERS:
        assert bf16[name].dtype == jnp.float32
        err = _rel_err(bf16[name], f32[name])
        assert 0.0 < err <= RTOL_BF16, (name, err)  # > 0: the lower precision really is used


def test_fc_features_matches_plain_matmuls(monkeypatch):
    import dataclasses

    from atgjax.vision import alexnet

    # fc widths narrowed to 8 to keep the test small (fc6 keeps its 9216 inputs); the PyTorch check is in
    # test_weights.py.
    monkeypatch.setitem(alexnet.ARCH_SPECS, "torchvision",
                        dataclasses.replace(alexnet.ARCH_SPECS["torchvision"], fc_sizes=(8, 8, 4)))
    params = vision.init_params(jax.random.PRNGKey(0), "torchvision")
    params = {k: {"w": v["w"], "b": v["b"] + 0.01} for k, v in params.items()}
    images = vision.preprocess(jax.random.uniform(jax.random.PRNGKey(2), (1, 67, 67, 3)), "torchvision")
    fc7 = vision.fc_features(params, images, "torchvision")
    assert fc7.shape == (1, 8)
    # Reference: pool5 1x1 at 67 px -> adaptive average pool replicates it to 6x6, flattened (C, H, W).
    conv5 = np.asarray(vision.conv_activations(params, images, "torchvision")["conv5"], np.float64)
    p5 = conv5[:, :3, :3].max(axis=(1, 2))  # (1, 256): the single 3x3/2 pooling window
    flat = np.repeat(p5[:, :, None], 36, axis=2).reshape(1, -1)
    w6, b6 = np.asarray(params["fc6"]["w"], np.float64), np.asarray(params["fc6"]["b"], np.float64)
    w7, b7 = np.asarray(params["fc7"]["w"], np.float64), np.asarray(params["fc7"]["b"], np.float64)
    ref = np.maximum(np.maximum(flat @ w6 + b6, 0) @ w7 + b7, 0)
    assert _rel_err(fc7, ref) <= RTOL_F32


def test_input_errors():
    params = vision.init_params(jax.random.PRNGKey(0), "torchvision", include_fc=False)
    with pytest.raises(ValueError, match="images"):
        vision.conv_activations(params, jnp.zeros((1, 67, 67)), "torchvision")
    with pytest.raises(ValueError, match="63"):
        vision.conv_activations(params, jnp.zeros((1, 50, 50, 3)), "torchvision")
    with pytest.raises(ValueError, match="mask"):
        vision.conv_activations(params, jnp.zeros((1, 67, 67, 3)), "torchvision", mask=jnp.ones((2, 67, 67)))
    with pytest.raises(ValueError, match="arch"):
        vision.init_params(jax.random.PRNGKey(0), "vgg")
    with pytest.raises(KeyError, match="fc6"):
        vision.fc_features(params, jnp.zeros((1, 67, 67, 3)), "torchvision")


def test_demo_smoke(tmp_path, monkeypatch):
    from atgjax.studies import demo

    monkeypatch.delenv("ATGJAX_WEIGHTS", raising=False)
    config = {"experiment": "demo", "arch": "torchvision", "image_size_px": 67, "mask_box_px": [10, 40, 10, 40],
              "n_channels_shown": 2, "dpi": 40}
    summary = demo.run_from_config(config, tmp_path)
    assert (tmp_path / "activations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["picture"] == str(tmp_path / "activations.png")
    assert summary["weights"]["trained"] is False and "UNTRAINED" in summary["headline"]
    assert summary["layers"]["conv5"] == [1, 3, 3, 256]
    with pytest.raises(KeyError, match="image_size"):
        demo.run_from_config({"image_size": 67}, tmp_path)  # typo'd keys fail loudly


def test_flax_module_matches_functional_core(setup):
    arch, params, images, expected = setup
    model = vision.AlexNet(arch)
    variables = jax.eval_shape(model.init, jax.random.PRNGKey(0), images)
    # The module's variable tree is exactly the functional parameter dict (so loaded weights plug in).
    assert jax.tree.map(lambda x: x.shape, variables["params"]) == jax.tree.map(lambda x: x.shape, params)
    got = model.apply({"params": params}, images)
    for name in vision.CONV_LAYERS:
        np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(expected[name]))
