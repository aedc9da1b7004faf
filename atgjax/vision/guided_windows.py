"""Guided backpropagation on exact receptive-field windows, batched over units: the production localization.

The same guided backpropagation as `guided.guided_backprop_window` (paper 000 §III-A2: at every ReLU the
cotangent is multiplied by the layer mask, clamped at >= 0 and gated by the forward activation being > 0),
computed for a batch of U units of one layer at once, and with less work:

- Windows are exact. A window of n × n units of conv layer j (stride s, kernel k, pad p) depends on the
  (n − 1)·s + k rows and columns of its (padded) input starting at s·o − p: each step's cotangent lives on
  exactly that window. The forward tensors are zero-padded once per image (`window_inputs`), so a window
  that leaves the grid reads zeros (gated off) instead of being clamped or shifted.
- Nothing from the forward pass is recomputed: the ReLU gates and masks are the masked activations of the
  masked forward pass (whose input is the image already multiplied by its mask, `hierarchical.masked_input`;
  the image itself is never read: conv1 has no pool or LRN before it, so its transpose needs only the
  gates), max-pooling's routing is the first maximum of each 3 × 3 window taken once per image
  (`_first_argmax`: the element XLA's max-pool gradient picks, row-major first on ties), and LRN's vjp reads
  the pooled input on the window only (LRN is per pixel across channels).
- The transposed convolutions are written directly (`transpose_conv`): "conv" = `lax.conv_general_dilated`
  with the flipped, group-transposed kernel and lhs dilation (what `jax.vjp` emits), "matmul" = one matmul per
  group to every (tap, input channel) then the overlap-add (`col2im`), which does only the multiply-adds of
  the window (the lhs-dilated convolution multiplies the window's zero padding too), and for strided layers
  "s2d" = space-to-depth: a stride-s k × k convolution is a stride-1 ⌈k/s⌉² convolution on s × s pixel
  blocks, so its transpose is a dense stride-1 convolution followed by depth-to-space.
- `dtype=jnp.bfloat16` runs the transposed convolutions in bfloat16 (float32 accumulation). Production
  (`hierarchical.windows_localizer`) runs float32 with `auto_transpose` (which uses all three methods, per layer
  and backend); another `transpose=` and bfloat16 are levers of the reference forms for tests and benchmarks
  (`atgjax._reference.localisation`).

Coordinates: every window start is a global (row, col) on its grid (unpadded; may be negative near the border).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
from jax import lax

from atgjax.vision.alexnet import CONV_LAYERS, arch_spec, lrn

TRANSPOSES = ("conv", "matmul", "s2d")


def _pool_size(n: int, ceil_mode: bool) -> int:
    return (-(-(n - 3) // 2) if ceil_mode else (n - 3) // 2) + 1


@dataclasses.dataclass(frozen=True)
class LayerGeometry:
    """Static geometry of conv layer j on one image: sizes (h, w) of its input grid before pooling (`prev`),
    of the convolution's input (`inp`, pooled or not) and of its output (`out`)."""

    stride: int
    kernel: int
    pad: int
    groups: int
    pool: bool
    lrn: bool
    prev: tuple[int, int]
    inp: tuple[int, int]
    out: tuple[int, int]


@dataclasses.dataclass(frozen=True)
class WindowPlan:
    """Static plan of one (arch, image size): the layers and the zero padding (lo, hi) per axis of every
    tensor a window may read: keys ("a", j) (activation and mask of conv j, j = 1..5) and ("q", j) (the pooled
    input of conv j) → ((lo_h, hi_h), (lo_w, hi_w))."""

    arch: str
    layers: tuple[LayerGeometry, ...]
    margins: tuple[tuple[tuple[str, int], tuple[tuple[int, int], tuple[int, int]]], ...]

    def margin(self, key: tuple[str, int]) -> tuple[tuple[int, int], tuple[int, int]]:
        return dict(self.margins)[key]


def _walk(layers, top: int, unit: int, axis: int):
    """[(key, start, size)] of the windows the chain from one unit of conv `top` reads, along one axis."""
    start, n, out = unit, 1, []
    for j in range(top, 0, -1):
        g = layers[j - 1]
        out.append((("a", j), start, n))
        start, n = start * g.stride - g.pad, (n - 1) * g.stride + g.kernel
        if g.pool:
            out.append((("q", j), start, n))
            start, n = 2 * start, 2 * n + 1
    return out


def window_plan(arch: str, image_hw: tuple[int, int]) -> WindowPlan:
    """The `WindowPlan` of `arch` at image size (H, W) (static; cheap)."""
    spec = arch_spec(arch)
    layers, prev = [], (int(image_hw[0]), int(image_hw[1]))
    for name in CONV_LAYERS:
        c = spec.convs[name]
        pool = "pool" in c.pool_lrn_before
        inp = tuple(_pool_size(n, spec.ceil_pool) for n in prev) if pool else prev
        out = tuple((n + 2 * c.pad - c.kernel) // c.stride + 1 for n in inp)
        layers.append(LayerGeometry(c.stride, c.kernel, c.pad, c.groups, pool, "lrn" in c.pool_lrn_before,
                                    prev, inp, out))
        prev = out
    sizes = {("a", j): layers[j - 1].out for j in range(1, 6)}
    sizes.update({("q", j): layers[j - 1].inp for j in range(1, 6) if layers[j - 1].pool})
    margins = {key: [[0, 0], [0, 0]] for key in sizes}
    for top in range(1, 6):
        for axis in (0, 1):
            for unit in (0, layers[top - 1].out[axis] - 1):  # affine in the unit: extremes at the ends
                for key, start, n in _walk(layers, top, unit, axis):
                    m = margins[key][axis]
                    m[0] = max(m[0], -start)
                    m[1] = max(m[1], start + n - sizes[key][axis])
    frozen = tuple(sorted((k, (tuple(v[0]), tuple(v[1]))) for k, v in margins.items()))
    return WindowPlan(arch, tuple(layers), frozen)


def _first_argmax(x: jax.Array, ceil_mode: bool) -> jax.Array:
    """(P_h, P_w, C) int32 index dy·3 + dx of the first maximum (row-major) in each 3 × 3 stride-2 window of
    x (h, w, C), padded at the end with −inf as `alexnet.max_pool` does."""
    ph, pw = (_pool_size(n, ceil_mode) for n in x.shape[:2])
    xp = jnp.pad(x, ((0, max(0, 2 * ph + 1 - x.shape[0])), (0, max(0, 2 * pw + 1 - x.shape[1])), (0, 0)),
                 constant_values=-jnp.inf)
    taps = jnp.stack([lax.slice(xp, (dy, dx, 0), (dy + 2 * ph - 1, dx + 2 * pw - 1, x.shape[2]), (2, 2, 1))
                      for dy in range(3) for dx in range(3)])
    return jnp.argmax(taps == jnp.max(taps, axis=0, keepdims=True), axis=0).astype(jnp.int32)


def _pad_grid(x: jax.Array, margin, value=0.0) -> jax.Array:
    (lh, hh), (lw, hw) = margin
    return jnp.pad(x, ((lh, hh), (lw, hw)) + ((0, 0),) * (x.ndim - 2), constant_values=value)


def window_inputs(plan: WindowPlan, outputs: list[jax.Array], masks: list[jax.Array]) -> dict:
    """The forward tensors the windows read, zero-padded by the plan's margins (once per image).

    Args:
      outputs: [a1, .., a5] masked post-ReLU activations (h_j, w_j, C_j) of the masked forward pass.
      masks: [m1, .., m5] the layers' masks (h_j, w_j).

    Returns:
      {"a": [a_j padded], "m": [m_j padded], "q": {j: pooled a_{j−1} padded}, "idx": {j: first-argmax
      routing padded}} (lists indexed j − 1).
    """
    ceil_mode = arch_spec(plan.arch).ceil_pool
    out = {"a": [], "m": [], "q": {}, "idx": {}}
    for j in range(1, 6):
        margin = plan.margin(("a", j))
        out["a"].append(_pad_grid(outputs[j - 1], margin))
        out["m"].append(_pad_grid(masks[j - 1], margin))
        if plan.layers[j - 1].pool:
            prev = outputs[j - 2]
            pooled = lax.reduce_window(prev, -jnp.inf, lax.max, (3, 3, 1), (2, 2, 1),
                                       [(0, max(0, 2 * n + 1 - m)) for n, m in
                                        zip(plan.layers[j - 1].inp, prev.shape[:2])] + [(0, 0)])
            margin_q = plan.margin(("q", j))
            out["q"][j] = _pad_grid(pooled, margin_q)
            out["idx"][j] = _pad_grid(_first_argmax(prev, ceil_mode), margin_q, 0)
    return out


def _take(x_pad: jax.Array, margin, starts: jax.Array, n: int) -> jax.Array:
    """(U, n, n, ...) windows of a padded grid at global starts (U, 2)."""
    lo = jnp.asarray([margin[0][0], margin[1][0]], jnp.int32)

    def one(s):
        s = s + lo
        return lax.dynamic_slice(x_pad, (s[0], s[1]) + (0,) * (x_pad.ndim - 2), (n, n) + x_pad.shape[2:])

    return jax.vmap(one)(starts)


def _transposed_kernel(w: jax.Array, groups: int) -> jax.Array:
    """(k, k, C_in/g, C_out) HWIO → the kernel of its transpose (k, k, C_out/g, C_in), spatially flipped."""
    k, _, cin_g, cout = w.shape
    wt = w.reshape(k, k, cin_g, groups, cout // groups).transpose(0, 1, 4, 3, 2)
    return wt.reshape(k, k, cout // groups, groups * cin_g)[::-1, ::-1]


def transpose_conv(cot: jax.Array, w: jax.Array, stride: int, groups: int, method: str = "conv",
                   dtype=None) -> jax.Array:
    """Transpose of the VALID convolution x ↦ conv(x, w, stride): (U, n, n, C_out) → (U, m, m, C_in),
    m = (n − 1)·stride + k, exactly `jax.vjp` of that convolution (method: see the module docstring)."""
    k = w.shape[0]
    dtype = jnp.float32 if dtype is None else jnp.dtype(dtype)
    pet = None if dtype == jnp.float32 else jnp.float32
    cot_c, w_c = cot.astype(dtype), w.astype(dtype)
    u, n = cot.shape[0], cot.shape[1]
    if method == "s2d" and stride > 1:
        if groups != 1:
            raise ValueError("transpose: 's2d' is for ungrouped layers")
        blocks = -(-k // stride)
        cin = w.shape[2]
        wp = jnp.pad(w_c, ((0, blocks * stride - k), (0, blocks * stride - k), (0, 0), (0, 0)))
        wp = wp.reshape(blocks, stride, blocks, stride, cin, -1).transpose(0, 2, 1, 3, 4, 5)
        wp = wp.reshape(blocks, blocks, stride * stride * cin, -1)
        g = lax.conv_general_dilated(cot_c, _transposed_kernel(wp, 1), (1, 1), [(blocks - 1, blocks - 1)] * 2,
                                     dimension_numbers=("NHWC", "HWIO", "NHWC"), preferred_element_type=pet)
        big = n + blocks - 1
        g = g.reshape(u, big, big, stride, stride, cin).transpose(0, 1, 3, 2, 4, 5)
        g = g.reshape(u, big * stride, big * stride, cin)
        m = (n - 1) * stride + k
        return g[:, :m, :m].astype(jnp.float32)
    if method == "matmul":
        cin_g, cout = w.shape[2], w.shape[3]
        og = cout // groups
        parts = []
        for grp in range(groups):  # one 2-D matmul per group to every (tap, input channel), then overlap-add
            wm = w_c[..., grp * og:(grp + 1) * og].transpose(3, 0, 1, 2).reshape(og, k * k * cin_g)
            taps = jnp.matmul(cot_c[..., grp * og:(grp + 1) * og].reshape(u * n * n, og), wm,
                              preferred_element_type=pet)
            parts.append(col2im(taps.astype(jnp.float32).reshape(u, n, n, k, k, cin_g), stride))
        return parts[0] if groups == 1 else jnp.concatenate(parts, axis=-1)
    if method not in TRANSPOSES:
        raise ValueError(f"transpose: expected one of {TRANSPOSES}, got {method!r}")
    g = lax.conv_general_dilated(cot_c, _transposed_kernel(w_c, groups), (1, 1), [(k - 1, k - 1)] * 2,
                                 lhs_dilation=(stride, stride), dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                 feature_group_count=groups, preferred_element_type=pet)
    return g.astype(jnp.float32)


def col2im(taps: jax.Array, stride: int) -> jax.Array:
    """Overlap-add (U, n, n, k, k, C) per-tap contributions: out[s·y + a, s·x + b] += taps[y, x, a, b]."""
    _, n, _, k, _, _ = taps.shape
    zero = jnp.zeros((), taps.dtype)
    out = 0.0
    for a in range(k):
        for b in range(k):
            out = out + lax.pad(taps[:, :, :, a, b], zero, [(0, 0, 0), (a, k - 1 - a, stride - 1),
                                                            (b, k - 1 - b, stride - 1), (0, 0, 0)])
    return out


def _pool_backward(g: jax.Array, idx: jax.Array) -> jax.Array:
    """Max-pool 3/2 vjp on a window: (U, n, n, C) cotangent and routing → (U, 2n + 1, 2n + 1, C)."""
    zero = jnp.zeros((), g.dtype)
    out = 0.0
    for dy in range(3):
        for dx in range(3):
            part = jnp.where(idx == dy * 3 + dx, g, zero)
            out = out + lax.pad(part, zero, [(0, 0, 0), (dy, 2 - dy, 1), (dx, 2 - dx, 1), (0, 0, 0)])
    return out


def _inside(starts: jax.Array, n: int, size: tuple[int, int]) -> jax.Array:
    """(U, n, n) whether each window position lies on the grid [0, size)."""
    r = starts[:, 0, None] + jnp.arange(n, dtype=jnp.int32)[None, :]
    c = starts[:, 1, None] + jnp.arange(n, dtype=jnp.int32)[None, :]
    return ((r >= 0) & (r < size[0]))[:, :, None] & ((c >= 0) & (c < size[1]))[:, None, :]


def auto_transpose(stride: int, groups: int) -> str:
    """The default method of a layer: "s2d" for strided ungrouped layers (conv1), else "matmul" on the CPU
    (measured faster there: 2-core x86, jax 0.10) and "conv" (cuDNN's transposed convolution) elsewhere."""
    if stride > 1 and groups == 1:
        return "s2d"
    return "matmul" if jax.default_backend() == "cpu" else "conv"


def guided_windows(params: Mapping, plan: WindowPlan, fwd: dict, layer: int, units_yx: jax.Array,
                   channels: jax.Array, *, transpose: str | tuple[str, ...] = "auto",
                   dtype=None) -> tuple[jax.Array, jax.Array]:
    """Guided backpropagation of U units of conv `layer` to the image, on exact windows.

    Args:
      params: AlexNet parameters; plan: `window_plan(arch, (H, W))`; fwd: `window_inputs(plan, ...)`.
      layer: 1..5 (static). units_yx: (U, 2) int32 (row, col) on the layer's grid; channels: (U,) int32.
      transpose: one method for every layer, or a tuple of 5 (conv1..conv5); "auto" = `auto_transpose`.
      dtype: None (float32) or jnp.bfloat16 for the transposed convolutions.

    Returns:
      start: (U, 2) int32 global (row, col) of each image window (may be < 0); grad: (U, m, m, 3) the guided
      gradient w.r.t. the masked network input (preprocessed image times mask), zero where the window leaves
      the image.
    """
    n_out = params[f"conv{layer}"]["b"].shape[0]
    cot = jax.nn.one_hot(channels, n_out, dtype=jnp.float32)[:, None, None, :]
    start, n = jnp.asarray(units_yx, jnp.int32), 1
    for j in range(layer, 0, -1):
        g = plan.layers[j - 1]
        margin = plan.margin(("a", j))
        m = _take(fwd["m"][j - 1], margin, start, n)
        a = _take(fwd["a"][j - 1], margin, start, n)
        cot = jnp.where(a > 0, jnp.maximum(cot * m[..., None], 0.0), 0.0)
        method = transpose if isinstance(transpose, str) else transpose[j - 1]
        if method == "auto":
            method = auto_transpose(g.stride, g.groups)
        cot = transpose_conv(cot, params[f"conv{j}"]["w"], g.stride, g.groups, method, dtype)
        start, n = start * g.stride - g.pad, (n - 1) * g.stride + g.kernel
        if g.pool:
            cot = jnp.where(_inside(start, n, g.inp)[..., None], cot, 0.0)
            margin_q = plan.margin(("q", j))
            if g.lrn:
                _, lrn_vjp = jax.vjp(lrn, _take(fwd["q"][j], margin_q, start, n))
                (cot,) = lrn_vjp(cot)
            cot = _pool_backward(cot, _take(fwd["idx"][j], margin_q, start, n))
            start, n = 2 * start, 2 * n + 1
    cot = jnp.where(_inside(start, n, plan.layers[0].prev)[..., None], cot, 0.0)
    return start, cot


def window_centroids(start: jax.Array, grad: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean pixel centre (U, 2) (u, v) weighted by Σ_colour |grad| over each window, and that mass (U,)."""
    w = jnp.sum(jnp.abs(grad), axis=-1)  # (U, m, m)
    total = jnp.sum(w, axis=(1, 2))
    idx = jnp.arange(w.shape[1], dtype=jnp.float32) + 0.5
    rows = start[:, 0, None].astype(jnp.float32) + idx[None, :]
    cols = start[:, 1, None].astype(jnp.float32) + idx[None, :]
    safe = jnp.where(total > 0, total, 1.0)
    v = jnp.sum(w * rows[:, :, None], axis=(1, 2)) / safe
    u = jnp.sum(w * cols[:, None, :], axis=(1, 2)) / safe
    uv = jnp.where((total > 0)[:, None], jnp.stack([u, v], axis=-1), 0.0)
    return uv, total
