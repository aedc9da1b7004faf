"""AlexNet in JAX: the CaffeNet variant the papers used and torchvision's `alexnet`, with a masked forward.

Parameters are a plain nested dict pytree::

    {"conv1": {"w": (kh, kw, in/groups, out) HWIO, "b": (out,)}, ..., "conv5": {...},
     "fc6": {"w": (9216, 4096), "b": (4096,)}, "fc7": {...}, "fc8": {...}}   # fc layers optional

`fc6.w` rows are in (C, H, W) order of pool5, as in Caffe and PyTorch (they flatten NCHW), so loaded
fully-connected weights need no permutation. Images are NHWC float32, already preprocessed
(`atgjax.vision.preprocess`).

The masked forward pass is ICRA'17 (paper 001) §III-A: "for each convolution layer we ... zero out the
responses that are not marked as part of the object according to the mask". Here the mask is resized to each
conv layer's grid (`resize_mask`) and multiplied into that layer's post-ReLU response, so masked-out responses
do not reach the next layer either.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from jax import lax

ARCHS = ("caffenet", "torchvision")
CONV_LAYERS = ("conv1", "conv2", "conv3", "conv4", "conv5")
FC_LAYERS = ("fc6", "fc7", "fc8")


@dataclasses.dataclass(frozen=True)
class ConvSpec:
    """One conv layer: `out` filters of `kernel`×`kernel` over `in_channels`/`groups` inputs.

    `pool_lrn_before` says what sits between the previous conv layer's post-ReLU output and this conv:
    "" (nothing), "pool" (max-pool 3/2) or "pool+lrn" (max-pool 3/2 then LRN, CaffeNet's order).
    """

    in_channels: int
    out: int
    kernel: int
    stride: int
    pad: int
    groups: int
    pool_lrn_before: str


@dataclasses.dataclass(frozen=True)
class ArchSpec:
    """An AlexNet variant: conv layers, pooling mode, input size and colour convention."""

    name: str
    convs: Mapping[str, ConvSpec]
    ceil_pool: bool  # Caffe rounds pooled sizes up, PyTorch (default) down
    input_size: tuple[int, int]  # the (H, W) the weights were trained at
    min_size: int  # smallest square input for which every layer has at least one cell
    fc_sizes: tuple[int, int, int] = (4096, 4096, 1000)

    def conv_shapes(self) -> dict[str, tuple[tuple[int, int, int, int], tuple[int]]]:
        """{layer: ((kh, kw, in/groups, out) HWIO, (out,))} for every conv layer."""
        return {
            name: ((c.kernel, c.kernel, c.in_channels // c.groups, c.out), (c.out,)) for name, c in self.convs.items()
        }

    def fc_shapes(self) -> dict[str, tuple[tuple[int, int], tuple[int]]]:
        """{layer: ((in, out), (out,))} for fc6..fc8 (fc6 input is pool5 6×6, flattened C, H, W)."""
        n_in = self.convs["conv5"].out * 36
        shapes = {}
        for name, n_out in zip(FC_LAYERS, self.fc_sizes):
            shapes[name] = ((n_in, n_out), (n_out,))
            n_in = n_out
        return shapes


ARCH_SPECS: dict[str, ArchSpec] = {
    # CaffeNet (bvlc_reference_caffenet / Yosinski's deep-visualization toolbox): pool then LRN.
    "caffenet": ArchSpec(
        name="caffenet",
        convs={
            "conv1": ConvSpec(3, 96, 11, 4, 0, 1, ""),
            "conv2": ConvSpec(96, 256, 5, 1, 2, 2, "pool+lrn"),
            "conv3": ConvSpec(256, 384, 3, 1, 1, 1, "pool+lrn"),
            "conv4": ConvSpec(384, 384, 3, 1, 1, 2, ""),
            "conv5": ConvSpec(384, 256, 3, 1, 1, 2, ""),
        },
        ceil_pool=True,
        input_size=(227, 227),
        min_size=63,
    ),
    # torchvision.models.alexnet (the "one weird trick" variant): no groups, no LRN.
    "torchvision": ArchSpec(
        name="torchvision",
        convs={
            "conv1": ConvSpec(3, 64, 11, 4, 2, 1, ""),
            "conv2": ConvSpec(64, 192, 5, 1, 2, 1, "pool"),
            "conv3": ConvSpec(192, 384, 3, 1, 1, 1, "pool"),
            "conv4": ConvSpec(384, 256, 3, 1, 1, 1, ""),
            "conv5": ConvSpec(256, 256, 3, 1, 1, 1, ""),
        },
        ceil_pool=False,
        input_size=(224, 224),
        min_size=63,
    ),
}

# Caffe's LRN across channels: b_c = a_c / (k + alpha/n * sum_{|c'-c| <= n//2} a_c'^2) ** beta.
LRN_SIZE, LRN_ALPHA, LRN_BETA, LRN_K = 5, 1e-4, 0.75, 1.0


def arch_spec(arch: str) -> ArchSpec:
    """The `ArchSpec` for `arch` ("caffenet" or "torchvision").

    Raises:
      ValueError: unknown architecture name.
    """
    if arch not in ARCH_SPECS:
        raise ValueError(f"arch: expected one of {ARCHS}, got {arch!r}")
    return ARCH_SPECS[arch]


def init_params(key: jax.Array, arch: str = "caffenet", *, include_fc: bool = True) -> dict:
    """Deterministic seeded initialization (He-normal weights, zero biases): the *untrained* default.

    Args:
      key: a `jax.random` key; the same key gives the same parameters on every device.
      arch: "caffenet" or "torchvision".
      include_fc: also create fc6..fc8 (58M of the 61M parameters; skip them when only conv features are needed).

    Returns:
      The parameter dict described in the module docstring, float32.
    """
    spec = arch_spec(arch)
    shapes = dict(spec.conv_shapes())
    if include_fc:
        shapes.update(spec.fc_shapes())
    params = {}
    for name, key_i in zip(shapes, jax.random.split(key, len(shapes))):
        w_shape, b_shape = shapes[name]
        fan_in = int(np.prod(w_shape[:-1]))
        w = jax.random.normal(key_i, w_shape, jnp.float32) * jnp.float32(math.sqrt(2.0 / fan_in))
        params[name] = {"w": w, "b": jnp.zeros(b_shape, jnp.float32)}
    return params


def _area_weights(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) integer overlaps, scaled by n_out: cell i covers [i*n_in, (i+1)*n_in) of [p*n_out, (p+1)*n_out).

    Every row sums to n_in exactly, so a constant mask resizes to exactly that constant.
    """
    lo = np.arange(n_out)[:, None] * n_in
    pix = np.arange(n_in)[None, :] * n_out
    overlap = np.clip(np.minimum(lo + n_in, pix + n_out) - np.maximum(lo, pix), 0, None)
    return overlap.astype(np.float32)


def resize_mask(mask: jax.Array, size: tuple[int, int]) -> jax.Array:
    """Resize a spatial mask by area averaging: each output cell is the mean of the mask over its footprint.

    Cell (i, j) of an (h, w) grid covers image rows [i*H/h, (i+1)*H/h) and columns [j*W/w, (j+1)*W/w) (partial
    pixels weighted by their overlap). A cell whose footprint holds no marked pixel is exactly 0, one fully
    inside a 0/1 mask exactly 1; same size in and out is the identity.

    Args:
      mask: (B, H, W) float values in [0, 1] (any float dtype).
      size: (h, w) target grid.

    Returns:
      (B, h, w) float32.
    """
    if mask.ndim != 3:
        raise ValueError(f"mask: expected shape (B, H, W), got {tuple(mask.shape)}")
    h, w = int(size[0]), int(size[1])
    big_h, big_w = mask.shape[1], mask.shape[2]
    m = mask.astype(jnp.float32)
    if (h, w) == (big_h, big_w):
        return m
    # Rows, then columns, each divided by its exact integer row sum (keeps constants exact).
    hi = lax.Precision.HIGHEST
    m = jnp.einsum("hH,bHW->bhW", jnp.asarray(_area_weights(h, big_h)), m, precision=hi) / jnp.float32(big_h)
    return jnp.einsum("bhW,wW->bhw", m, jnp.asarray(_area_weights(w, big_w)), precision=hi) / jnp.float32(big_w)


def max_pool(x: jax.Array, ceil_mode: bool) -> jax.Array:
    """Max-pool 3×3 stride 2 over (B, H, W, C); `ceil_mode` rounds the output size up as Caffe does."""
    pads = [(0, 0)]
    for n in x.shape[1:3]:
        n_out = (-(-(n - 3) // 2) if ceil_mode else (n - 3) // 2) + 1
        pads.append((0, max(0, (n_out - 1) * 2 + 3 - n)))
    pads.append((0, 0))
    return lax.reduce_window(x, -jnp.inf, lax.max, (1, 3, 3, 1), (1, 2, 2, 1), pads)


def lrn(x: jax.Array) -> jax.Array:
    """Caffe's across-channel local response normalization over (B, H, W, C) (size 5, α 1e-4, β 0.75, k 1)."""
    half = LRN_SIZE // 2
    sq = x.astype(jnp.float32) ** 2
    window_sum = lax.reduce_window(sq, 0.0, lax.add, (1, 1, 1, LRN_SIZE), (1, 1, 1, 1),
                                   [(0, 0), (0, 0), (0, 0), (half, half)])
    scale = LRN_K + (LRN_ALPHA / LRN_SIZE) * window_sum
    return (x.astype(jnp.float32) * scale ** (-LRN_BETA)).astype(x.dtype)


def _conv(x: jax.Array, layer: Mapping[str, jax.Array], conv: ConvSpec, dtype) -> jax.Array:
    w = layer["w"].astype(dtype)
    y = lax.conv_general_dilated(
        x.astype(dtype), w, (conv.stride, conv.stride), [(conv.pad, conv.pad)] * 2,
        dimension_numbers=("NHWC", "HWIO", "NHWC"), feature_group_count=conv.groups,
        preferred_element_type=jnp.float32 if dtype != jnp.float32 else None,
    )
    return jax.nn.relu(y.astype(jnp.float32) + layer["b"].astype(jnp.float32)[None, None, None, :])


def conv_layer(params: Mapping, name: str, x_prev: jax.Array, arch: str = "caffenet", mask: jax.Array | None = None,
               dtype=None) -> jax.Array:
    """Post-ReLU activation of conv layer `name` from the previous conv layer's post-ReLU output.

    The pooling (and CaffeNet's LRN) between the two layers is included; for "conv1", `x_prev` is the
    preprocessed image. This is one step of `conv_activations`, exposed for the per-layer feature trace.

    Args:
      params: parameter dict (at least `params[name]`).
      name: "conv1" .. "conv5".
      x_prev: (B, H, W, C) previous layer's post-ReLU activation (or the image for conv1).
      arch: "caffenet" or "torchvision".
      mask: optional (B, Hm, Wm) in [0, 1] at any resolution (image resolution in practice); resized to this
        layer's grid with `resize_mask` and multiplied into the response (ICRA'17 §III-A).
      dtype: compute dtype (None: float32); e.g. jnp.bfloat16 for speed. The result is float32 either way.

    Returns:
      (B, h, w, out) float32.
    """
    spec = arch_spec(arch)
    if name not in spec.convs:
        raise ValueError(f"name: expected one of {CONV_LAYERS}, got {name!r}")
    conv = spec.convs[name]
    dtype = jnp.float32 if dtype is None else jnp.dtype(dtype)
    x = x_prev
    if "pool" in conv.pool_lrn_before:
        x = max_pool(x, spec.ceil_pool)
    if "lrn" in conv.pool_lrn_before:
        x = lrn(x)
    y = _conv(x, params[name], conv, dtype)
    if mask is not None:
        m = resize_mask(mask, y.shape[1:3])
        y = y * m[..., None]
    return y


def _check_images(images, arch: str, mask) -> None:
    spec = arch_spec(arch)
    if not hasattr(images, "shape") or images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"images: expected shape (B, H, W, 3), got {getattr(images, 'shape', type(images))}")
    if min(images.shape[1:3]) < spec.min_size:
        raise ValueError(f"images: {arch} needs H, W >= {spec.min_size}, got {tuple(images.shape)}")
    if mask is not None and (mask.ndim != 3 or mask.shape[0] != images.shape[0]):
        raise ValueError(f"mask: expected shape ({images.shape[0]}, H, W), got {tuple(mask.shape)}")


def conv_activations(params: Mapping, images: jax.Array, arch: str = "caffenet", mask: jax.Array | None = None,
                     dtype=None) -> dict[str, jax.Array]:
    """Every conv layer's post-ReLU, pre-pool activation.

    jit- and vmap-able (`arch` and `dtype` are static); float32 by default, `dtype=jnp.bfloat16` computes the
    convolutions in bfloat16 (float32 accumulation and outputs).

    Args:
      params: parameter dict with conv1..conv5 (see module docstring).
      images: (B, H, W, 3) float32 network-ready input (`preprocess`), H, W >= the arch's minimum (67 / 63).
      arch: "caffenet" or "torchvision".
      mask: optional (B, H, W) in [0, 1] at image resolution (ICRA'17 §III-A masked forward pass).
      dtype: compute dtype, None for float32.

    Returns:
      {"conv1": (B, h1, w1, C1), ..., "conv5": (B, h5, w5, C5)} float32; e.g. caffenet at 227×227:
      55×55×96, 27×27×256, 13×13×384, 13×13×384, 13×13×256.
    """
    _check_images(images, arch, mask)
    out = {}
    x = images
    for name in CONV_LAYERS:
        x = conv_layer(params, name, x, arch, mask=mask, dtype=dtype)
        out[name] = x
    return out


def _adaptive_avg_pool_6(x: jax.Array) -> jax.Array:
    """PyTorch's AdaptiveAvgPool2d((6, 6)) over (B, H, W, C): bin i spans [floor(iH/6), ceil((i+1)H/6))."""
    h, w = x.shape[1:3]
    rows = np.zeros((6, h), np.float32)
    cols = np.zeros((6, w), np.float32)
    for mat, n in ((rows, h), (cols, w)):
        for i in range(6):
            lo, hi = (i * n) // 6, -(-((i + 1) * n) // 6)
            mat[i, lo:hi] = 1.0 / (hi - lo)
    return jnp.einsum("iH,bHWc,jW->bijc", jnp.asarray(rows), x, jnp.asarray(cols), precision=lax.Precision.HIGHEST)


def pool5(conv5: jax.Array, arch: str = "caffenet") -> jax.Array:
    """pool5 (max-pool 3/2) then, for torchvision, its adaptive average pool to 6×6: (B, 6, 6, C) at native size."""
    spec = arch_spec(arch)
    x = max_pool(conv5, spec.ceil_pool)
    if arch == "torchvision":
        x = _adaptive_avg_pool_6(x)
    return x


def fc_features(params: Mapping, images: jax.Array, arch: str = "caffenet", mask: jax.Array | None = None,
                dtype=None) -> jax.Array:
    """fc7 (post-ReLU, no dropout) of preprocessed images: the global CNN descriptor used by baselines.

    Needs the fc6/fc7 parameters and an input whose pool5 is 6×6 (227×227 caffenet, torchvision any size
    thanks to its adaptive pool).

    Returns:
      (B, 4096) float32.

    Raises:
      KeyError: params has no fc6/fc7 (e.g. `init_params(..., include_fc=False)`).
      ValueError: pool5 is not 6×6.
    """
    for name in ("fc6", "fc7"):
        if name not in params:
            raise KeyError(f"params: no {name!r} layer (load or initialize with the fully-connected layers)")
    x = pool5(conv_activations(params, images, arch, mask=mask, dtype=dtype)["conv5"], arch)
    if x.shape[1:3] != (6, 6):
        raise ValueError(f"images: pool5 must be 6x6 for the fc layers, got {x.shape[1:3]} from {images.shape}")
    flat = jnp.transpose(x, (0, 3, 1, 2)).reshape(x.shape[0], -1)  # (C, H, W) order, as Caffe/PyTorch flatten
    for name in ("fc6", "fc7"):
        flat = jax.nn.relu(flat @ params[name]["w"] + params[name]["b"][None, :])
    return flat


class _ConvParams(nn.Module):
    """Declares one conv layer's "w" (HWIO, He-normal) and "b" (zeros) under the layer's name."""

    w_shape: tuple[int, ...]
    b_shape: tuple[int, ...]

    @nn.compact
    def __call__(self) -> dict[str, jax.Array]:
        fan_in = int(np.prod(self.w_shape[:-1]))
        return {"w": self.param("w", nn.initializers.normal(math.sqrt(2.0 / fan_in)), self.w_shape, jnp.float32),
                "b": self.param("b", nn.initializers.zeros, self.b_shape, jnp.float32)}


class AlexNet(nn.Module):
    """Flax (linen) face of the same network: `AlexNet(arch).apply({"params": params}, images, mask)`.

    Its variables are exactly the parameter dict above ({"conv1": {"w", "b"}, ...}), so `init` gives a tree
    that `conv_activations` accepts and loaded weights plug into `apply`. fc layers are not part of the module.

    Example:
      >>> model = AlexNet("torchvision")
      >>> variables = model.init(jax.random.PRNGKey(0), jnp.zeros((1, 67, 67, 3)))
      >>> acts = model.apply(variables, images)            # == conv_activations(variables["params"], images, ...)
    """

    arch: str = "caffenet"
    dtype: Any = None

    @nn.compact
    def __call__(self, images: jax.Array, mask: jax.Array | None = None) -> dict[str, jax.Array]:
        spec = arch_spec(self.arch)
        params = {name: _ConvParams(w, b, name=name)() for name, (w, b) in spec.conv_shapes().items()}
        return conv_activations(params, images, self.arch, mask=mask, dtype=self.dtype)
