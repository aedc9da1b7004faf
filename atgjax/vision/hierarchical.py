"""Hierarchical CNN features: masked forward, per-layer backward trace, guided-backprop 3-D localization.

ICRA'17 (paper 001) §III-A, localized as in ICRA'18 (paper 000) §III-A2. Readings of the prose, made exact:

0. Masked input: the network input is the preprocessed image (after mean subtraction) times the image mask
   (`masked_input`): exactly 0 outside a 0/1 mask, before conv1 (else conv1 units at the mask's edge read
   up to ~8 px of unmasked image), so pixels outside the mask change nothing. `mask` is the dilated cluster
   mask as the caller passes it (`cluster_masks` / `segment_objects` dilate it; nothing is dilated here);
   every path (windows, crops, whole grids, `guided_map`) runs on this masked input.
1. Masked forward: each conv layer's post-ReLU response is multiplied by the cluster mask resized to that
   layer's grid (`layer_masks`): a unit's mask value is the mean of the image mask over the stride-sized
   cell centred on the unit's receptive-field centre, so shifting the image by a multiple of a layer's
   stride shifts that layer's mask exactly (area resizing to the grid size drifts by ~1 cell across the
   image and breaks the 16-px translation equivariance of conv3-conv5).
2. conv5: the top N5 filters by S(f) = Σ_mask log(1 + a5[:, :, f]) (zero outside the mask, so the sum runs
   over the mask). For each, the maximum unit u5 (first in row-major order on ties) with response r5 = a5(u5).
3. "Back-propagate this max unit response" one layer down: the cotangent is r5 at u5 and 0 elsewhere, pulled
   back through conv5 only (`jax.vjp` of `conv_layer("conv5")`, batched over the N5 units with `vmap`,
   computed exactly on the unit's receptive-field crop). The partial derivatives of conv4 are this gradient
   w.r.t. a4 gated by a4 > 0 (units that fire inside the mask: the gradient w.r.t. conv4's pre-activation),
   so a chosen unit always contributes and its own trace is non-zero.
4. conv4: the top N4 filters by Σ log(1 + max(∂, 0)); for each, the maximum partial derivative r4 at u4;
   cotangent r4 at u4, pulled back through conv4 → conv3 partials; top N3 filters the same way (r3, u3).
5. Every node of the tree is a feature: (f5), (f5, f4), (f5, f4, f3), K = N5 + N5·N4 + N5·N4·N3 slots in
   breadth-first order (all conv5 features, then conv4 children grouped by parent, then conv3), ids −1 below
   the feature's level. Its response is r of its lowest filter (the conv5 activation for conv5 features).
6. Pixel: guided backpropagation of a unit cotangent at the feature's lowest unit (u5, u4 or u3) down to
   the image; uv = the mean pixel centre weighted by w = Σ_colour |∂unit/∂x|, x the masked input of reading
   0 (gates from the masked forward: w does not depend on pixel values outside the mask, though it reaches a
   few pixels past the mask's edge through conv1's kernels). By default all units of a level go down in one
   batched chain on exact receptive-field windows (`guided_windows.py`); `backprop="crops"` is the per-unit
   crop path (`guided.py`). Cost per 227² CaffeNet image, N = (3, 3, 3), in FLOPs (2 × MAC):
   masked forward 1.33 G, trace ≈ 0.1 G, localization 4.19 G of useful multiply-adds on exact windows (conv5
   units 0.90 G, conv4 1.43 G, conv3 1.86 G; conv2's and conv1's transposes dominate); computed as direct
   transposed convolutions that multiply the windows' zero padding too it is 7.87 G ("conv"), as matmul +
   col2im the 4.19 G ("matmul"), and the crop path computes ≈ 7 G plus a pool/LRN forward per unit and layer.
7. xyz: the camera-frame point of the valid-depth pixel inside `point_mask` nearest to uv.
8. valid = response > 0, a non-zero guided gradient, and such a depth pixel exists; invalid slots are never
   NaN (uv, xyz = 0).
9. Alternatives to reading 6, for measuring localisation (the trace and ids are the same):
   `localize="cell"`: uv = the receptive-field centre of the feature's lowest unit (`receptive_field_grid`), no
   guided backprop; valid = response > 0 and a depth pixel exists. `localize="peak"` (backprop "windows"): uv =
   the centre of the pixel where w of reading 6 is largest, instead of w's mean.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.geometry.camera import Camera, depth_to_points
from atgjax.utils.checks import check_array
from atgjax.vision.alexnet import CONV_LAYERS, arch_spec, conv_layer
from atgjax.vision.features_types import HierarchicalFeatures
from atgjax.vision.guided import guided_backprop_window, layer_window_vjp
from atgjax.vision.guided_windows import guided_windows, window_centroids, window_inputs, window_plan
from atgjax.vision.preprocess import preprocess


def receptive_field_grid(arch: str) -> dict[str, tuple[int, float]]:
    """{layer: (stride, centre offset)}: unit i of the layer has its receptive-field centre at image
    coordinate offset + stride·i (continuous pixel coordinates: pixel p spans [p, p + 1))."""
    spec = arch_spec(arch)
    stride, offset = 1, 0.5
    out = {}
    for name in CONV_LAYERS:
        conv = spec.convs[name]
        if "pool" in conv.pool_lrn_before:  # 3/2 max-pool: window [2q, 2q + 3), centre 2q + 1
            offset, stride = offset + stride, stride * 2
        offset = offset + stride * ((conv.kernel - 1) / 2.0 - conv.pad)
        stride = stride * conv.stride
        out[name] = (stride, offset)
    return out


def _cell_matrix(n_out: int, n_in: int, stride: int, offset: float) -> np.ndarray:
    """(n_out, n_in): row i averages the input over [offset + stride·(i − ½), offset + stride·(i + ½)) ∩ [0, n_in)."""
    lo = offset + stride * (np.arange(n_out, dtype=np.float64) - 0.5)
    lo, hi = lo[:, None], lo[:, None] + stride
    pix = np.arange(n_in, dtype=np.float64)[None, :]
    overlap = np.clip(np.minimum(hi, pix + 1.0) - np.maximum(lo, pix), 0.0, None)
    total = overlap.sum(axis=1, keepdims=True)
    return (overlap / np.where(total > 0, total, 1.0)).astype(np.float32)


def layer_masks(mask: jax.Array, grid_sizes: dict[str, tuple[int, int]], arch: str) -> dict[str, jax.Array]:
    """The image mask (H, W) on every conv layer's grid, aligned with the receptive-field centres.

    Args:
      mask: (H, W) in [0, 1].
      grid_sizes: {layer: (h, w)} the conv grids.

    Returns:
      {layer: (h, w) float32}: mean of `mask` over the stride × stride cell centred on each unit's
      receptive-field centre (`receptive_field_grid`), 0 where the cell lies outside the image.
    """
    out = {}
    for name, (stride, offset) in receptive_field_grid(arch).items():
        h, w = grid_sizes[name]
        rows = jnp.asarray(_cell_matrix(h, mask.shape[0], stride, offset))
        cols = jnp.asarray(_cell_matrix(w, mask.shape[1], stride, offset))
        out[name] = jnp.einsum("hH,HW,wW->hw", rows, mask.astype(jnp.float32), cols,
                               precision=jax.lax.Precision.HIGHEST)
    return out


def masked_input(x: jax.Array, mask: jax.Array) -> jax.Array:
    """The network input of the masked forward pass: the preprocessed image x (H, W, 3) times the image
    mask (H, W), exactly 0 outside a 0/1 mask (reading 0 of the module docstring)."""
    return x * jnp.asarray(mask, x.dtype)[..., None]


def masked_activations(params: Mapping, x: jax.Array, mask: jax.Array, arch: str) -> tuple[dict, dict]:
    """Masked forward pass (ICRA'17 §III-A) of one preprocessed image x (H, W, 3): x is masked first
    (`masked_input`), then every layer's post-ReLU response is multiplied by its `layer_masks` mask.

    Returns:
      acts: {layer: (h, w, C)} post-ReLU responses times the layer's mask; masks: {layer: (h, w)}.
    """
    spec = arch_spec(arch)
    sizes, n = {}, x.shape[:2]
    for name in CONV_LAYERS:  # grid sizes from shapes only (no compute)
        n = jax.eval_shape(lambda z, nm=name: conv_layer(params, nm, z, arch),
                           jax.ShapeDtypeStruct((1,) + tuple(n) + (spec.convs[name].in_channels,), jnp.float32))
        sizes[name] = n.shape[1:3]
        n = n.shape[1:3]
    masks = layer_masks(mask, sizes, arch)
    acts, h = {}, masked_input(x, mask)[None]
    for name in CONV_LAYERS:
        h = conv_layer(params, name, h, arch) * masks[name][None, :, :, None]
        acts[name] = h[0]
    return acts, masks


def num_features(n_per_layer: tuple[int, int, int]) -> int:
    """K = N5 + N5·N4 + N5·N4·N3 (39 for (3, 3, 3), 180 for (30, 5, 0))."""
    n5, n4, n3 = (int(n) for n in n_per_layer)
    return n5 + n5 * n4 + n5 * n4 * n3


def _argmax_2d(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(row, col) int32 (2,) and value of the maximum of x (h, w) (first in row-major order on ties)."""
    flat = jnp.argmax(x.reshape(-1))
    return jnp.stack([flat // x.shape[1], flat % x.shape[1]]).astype(jnp.int32), x.reshape(-1)[flat]


def _trace_down(params, arch, name, x_prev, out, units_yx, channels, values, mask_out, n_keep, crop):
    """One trace step for a batch of units of layer `name`: the top `n_keep` filters of the layer below.

    Args:
      x_prev: (h, w, C) input of layer `name` (the lower layer's masked activation: > 0 where a unit fires).
      out: the layer's own forward output (its ReLU gate).
      units_yx: (U, 2), channels: (U,), values: (U,) the units and their cotangent values.

    Returns:
      filters (U, n_keep) int32, units_yx (U, n_keep, 2), responses (U, n_keep) of the lower layer.
    """
    n_out = params[name]["b"].shape[0]

    def one(yx, ch, val):
        cot = (val * jax.nn.one_hot(ch, n_out, dtype=jnp.float32))[None, None, :]
        start, grad = layer_window_vjp(params, arch, name, x_prev, yx, cot, mask_out, out_full=out, crop=crop)
        full = jax.lax.dynamic_update_slice(jnp.zeros(x_prev.shape, jnp.float32), grad, (start[0], start[1], 0))
        partial = jnp.where(x_prev > 0, full, 0.0)
        score = jnp.sum(jnp.log1p(jnp.maximum(partial, 0.0)), axis=(0, 1))
        _, filt = jax.lax.top_k(score, n_keep)
        maps = jnp.moveaxis(partial[:, :, filt], -1, 0)  # (n_keep, h, w)
        yx_k, r_k = jax.vmap(_argmax_2d)(maps)
        return filt.astype(jnp.int32), yx_k, r_k

    return jax.vmap(one)(units_yx, channels, values)


def _localize(params, arch, inputs, outputs, masks, layer, units_yx, channels, crop):
    """Guided-backprop mean pixel (U, 2) (u, v) and gradient mass (U,) of a batch of units of one layer."""

    def one(yx, ch):
        start, grad = guided_backprop_window(params, arch, inputs, masks, layer, yx, ch, outputs=outputs, crop=crop)
        w = jnp.sum(jnp.abs(grad), axis=-1)  # (m_h, m_w)
        total = jnp.sum(w)
        rows = start[0] + jnp.arange(w.shape[0], dtype=jnp.float32) + 0.5
        cols = start[1] + jnp.arange(w.shape[1], dtype=jnp.float32) + 0.5
        safe = jnp.where(total > 0, total, 1.0)
        v = jnp.sum(w * rows[:, None]) / safe
        u = jnp.sum(w * cols[None, :]) / safe
        return jnp.where(total > 0, jnp.stack([u, v]), 0.0), total

    return jax.vmap(one)(units_yx, channels)


def _localize_windows(params, plan, fwd, layer, units_yx, channels, transpose, dtype, peak=False):
    """`_localize` on exact windows, all U units in one batched backward chain (`guided_windows`); peak=True
    returns the centre of the window's largest-|gradient| pixel instead of the mean (reading 9)."""
    start, grad = guided_windows(params, plan, fwd, layer, units_yx, channels, transpose=transpose, dtype=dtype)
    return _window_peaks(start, grad) if peak else window_centroids(start, grad)


def _window_peaks(start, grad):
    """Pixel centre (U, 2) (u, v) of the maximum of Σ_colour |grad| over each window (first in row-major order on
    ties), and the window's gradient mass (U,)."""
    w = jnp.sum(jnp.abs(grad), axis=-1)  # (U, m_h, m_w)
    flat = jnp.argmax(w.reshape(w.shape[0], -1), axis=1)
    rows = start[:, 0].astype(jnp.float32) + (flat // w.shape[2]).astype(jnp.float32) + 0.5
    cols = start[:, 1].astype(jnp.float32) + (flat % w.shape[2]).astype(jnp.float32) + 0.5
    total = jnp.sum(w, axis=(1, 2))
    return jnp.where((total > 0)[:, None], jnp.stack([cols, rows], axis=-1), 0.0), total


def _nearest_points(uv, points, candidates):
    """Point (K, 3) at the candidate pixel nearest to each uv (K, 2), and whether one exists (K,)."""
    h, w = candidates.shape
    rows = jnp.arange(h, dtype=jnp.float32) + 0.5
    cols = jnp.arange(w, dtype=jnp.float32) + 0.5

    def one(p):
        d2 = (rows[:, None] - p[1]) ** 2 + (cols[None, :] - p[0]) ** 2
        d2 = jnp.where(candidates, d2, jnp.inf).reshape(-1)
        idx = jnp.argmin(d2)
        return points.reshape(-1, 3)[idx]

    exists = jnp.any(candidates)
    xyz = jax.vmap(one)(uv)
    return jnp.where(exists, xyz, 0.0), jnp.broadcast_to(exists, uv.shape[:1])


def _check(name, x, **kw):
    """`check_array`, with dtype errors reported as ValueError too (the issue's contract)."""
    try:
        check_array(name, x, **kw)
    except TypeError as err:
        raise ValueError(str(err)) from err


def _check_inputs(rgb, depth, mask, camera, n_per_layer, arch, point_mask):
    _check("rgb", rgb, ndim=3, dtype_kind="f")
    if rgb.shape[-1] != 3:
        raise ValueError(f"rgb: expected shape (H, W, 3), got {tuple(rgb.shape)}")
    h, w = rgb.shape[:2]
    spec = arch_spec(arch)
    if min(h, w) < spec.min_size:
        raise ValueError(f"rgb: {arch} needs H, W >= {spec.min_size}, got {tuple(rgb.shape)}")
    _check("depth", depth, shape=(h, w), dtype_kind="f")
    _check("mask", mask, shape=(h, w), dtype_kind="fb")
    if point_mask is not None:
        _check("point_mask", point_mask, shape=(h, w), dtype_kind="fb")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected an atgjax.geometry.Camera, got {type(camera).__name__}")
    if (camera.height, camera.width) != (h, w):
        raise ValueError(f"camera: intrinsics are for {camera.width}x{camera.height}, the image is {w}x{h}")
    if len(n_per_layer) != 3 or any(int(n) < 0 for n in n_per_layer) or int(n_per_layer[0]) < 1:
        raise ValueError(f"n_per_layer: expected (N5 >= 1, N4 >= 0, N3 >= 0), got {n_per_layer!r}")
    if int(n_per_layer[1]) == 0 and int(n_per_layer[2]) > 0:
        raise ValueError(f"n_per_layer: a conv3 level needs a conv4 level, got {n_per_layer!r}")


BACKPROPS = ("windows", "crops")
LOCALIZE = ("guided", "cell", "peak")


def _cell_centres(units, level, arch):
    """uv (K, 2) (u right, v down, continuous pixels) of the receptive-field centres of each feature's lowest unit
    `units` (K, 2) (row, col on its layer's grid), level (K,) 5, 4 or 3 (reading 9)."""
    grid = receptive_field_grid(arch)
    stride = jnp.zeros(level.shape, jnp.float32)
    offset = jnp.zeros(level.shape, jnp.float32)
    for lv in (5, 4, 3):
        s, o = grid[f"conv{lv}"]
        stride = jnp.where(level == lv, jnp.float32(s), stride)
        offset = jnp.where(level == lv, jnp.float32(o), offset)
    rc = offset[:, None] + stride[:, None] * units.astype(jnp.float32)  # (K, 2) (row, col)
    return rc[:, ::-1]


def _trace(params, rgb, mask, n_per_layer, arch, crop, backprop="windows", transpose="auto", dtype=None,
           peak=False):
    """Masked forward, tree trace and guided-backprop pixels; a dict with ids, level, response, uv, mass,
    units (K, 2) (each feature's lowest unit on its layer's grid) and the forward tensors.

    backprop "windows" localizes with `guided_windows` (`transpose`, `dtype` its knobs), "crops" (or
    crop=False: whole grids) with the per-unit `guided_backprop_window`; the trace is the same in all."""
    if backprop not in BACKPROPS + ("none",):  # "none": no localization (uv, mass 0), for stage timings
        raise ValueError(f"backprop: expected one of {BACKPROPS}, got {backprop!r}")
    n5, n4, n3 = (int(n) for n in n_per_layer)
    x = preprocess(rgb, arch)[0]
    acts, layer_mask = masked_activations(params, x, mask, arch)
    x = masked_input(x, mask)  # conv1's input as the masked forward saw it (the crop paths' image)
    inputs = [x] + [acts[name] for name in CONV_LAYERS[:-1]]
    outputs = [acts[name] for name in CONV_LAYERS]
    masks = [layer_mask[name] for name in CONV_LAYERS]
    if backprop == "none":
        def localize(layer, units_yx, channels):
            return jnp.zeros((units_yx.shape[0], 2), jnp.float32), jnp.zeros((units_yx.shape[0],), jnp.float32)
    elif backprop == "windows" and crop:
        plan = window_plan(arch, x.shape[:2])
        fwd = window_inputs(plan, outputs, masks)

        def localize(layer, units_yx, channels):
            return _localize_windows(params, plan, fwd, layer, units_yx, channels, transpose, dtype, peak)
    else:
        def localize(layer, units_yx, channels):
            return _localize(params, arch, inputs, outputs, masks, layer, units_yx, channels, crop)

    # conv5 level.
    a5 = acts["conv5"]
    score5 = jnp.sum(jnp.log1p(a5), axis=(0, 1))
    _, f5 = jax.lax.top_k(score5, n5)
    f5 = f5.astype(jnp.int32)
    u5, r5 = jax.vmap(_argmax_2d)(jnp.moveaxis(a5[:, :, f5], -1, 0))  # (n5, 2), (n5,)

    ids = [jnp.stack([f5, -jnp.ones_like(f5), -jnp.ones_like(f5)], -1)]
    levels = [jnp.full((n5,), 5, jnp.int32)]
    responses = [r5]
    units = [u5]
    uvs, masses = [], []
    uv, mass = localize(5, u5, f5)
    uvs.append(uv), masses.append(mass)

    if n4 > 0:
        f4, u4, r4 = _trace_down(params, arch, "conv5", acts["conv4"], acts["conv5"], u5, f5, r5, masks[4], n4, crop)
        f4f, u4f, r4f = f4.reshape(-1), u4.reshape(-1, 2), r4.reshape(-1)
        par5 = jnp.repeat(f5, n4)
        ids.append(jnp.stack([par5, f4f, -jnp.ones_like(f4f)], -1))
        levels.append(jnp.full((n5 * n4,), 4, jnp.int32))
        responses.append(r4f)
        units.append(u4f)
        uv, mass = localize(4, u4f, f4f)
        uvs.append(uv), masses.append(mass)
        if n3 > 0:
            f3, u3, r3 = _trace_down(params, arch, "conv4", acts["conv3"], acts["conv4"], u4f, f4f, r4f, masks[3],
                                     n3, crop)
            f3f, u3f, r3f = f3.reshape(-1), u3.reshape(-1, 2), r3.reshape(-1)
            ids.append(jnp.stack([jnp.repeat(par5, n3), jnp.repeat(f4f, n3), f3f], -1))
            levels.append(jnp.full((n5 * n4 * n3,), 3, jnp.int32))
            responses.append(r3f)
            units.append(u3f)
            uv, mass = localize(3, u3f, f3f)
            uvs.append(uv), masses.append(mass)

    ids = jnp.concatenate(ids).astype(jnp.int32)
    level = jnp.concatenate(levels)
    response = jnp.concatenate(responses).astype(jnp.float32)
    uv = jnp.concatenate(uvs).astype(jnp.float32)
    mass = jnp.concatenate(masses)

    return dict(ids=ids, level=level, response=response, uv=uv, mass=mass, units=jnp.concatenate(units),
                inputs=inputs, outputs=outputs, masks=masks)


def guided_map(params: Mapping, rgb: jax.Array, mask: jax.Array, slot: int, n_per_layer=(3, 3, 3),
               arch: str = "caffenet") -> jax.Array:
    """Guided-backpropagation map of feature `slot` (paper 000 Fig. 7): (H, W) Σ_colour |∂unit/∂x|.

    Recomputes the trace of `hierarchical_features` (same arguments: `mask` is the same dilated cluster
    mask, the image is masked before conv1 the same way) and back-propagates the slot's lowest unit to the
    masked network input x; zero outside the unit's receptive field. Its weighted mean pixel centre is the
    feature's `uv` (reading 6). `slot`, `n_per_layer` and `arch` are static.
    """
    n5, n4, _ = (int(n) for n in n_per_layer)
    slot = int(slot)
    if not 0 <= slot < num_features(n_per_layer):
        raise ValueError(f"slot: expected 0 <= slot < {num_features(n_per_layer)}, got {slot}")
    _check("rgb", rgb, ndim=3, dtype_kind="f")
    _check("mask", mask, shape=tuple(rgb.shape[:2]), dtype_kind="fb")
    level = 5 if slot < n5 else (4 if slot < n5 + n5 * n4 else 3)  # breadth-first slot order
    mask = jnp.asarray(mask, jnp.float32)
    tr = _trace(params, rgb, mask, n_per_layer, arch, True, backprop="none")  # the trace; one unit goes down
    channel = tr["ids"][slot, 5 - level]
    start, grad = guided_backprop_window(params, arch, tr["inputs"], tr["masks"], level, tr["units"][slot],
                                         channel, outputs=tr["outputs"])
    w = jnp.sum(jnp.abs(grad), axis=-1)
    return jax.lax.dynamic_update_slice(jnp.zeros(rgb.shape[:2], jnp.float32), w, (start[0], start[1]))


def hierarchical_features(
    params: Mapping,
    rgb: jax.Array,
    depth: jax.Array,
    mask: jax.Array,
    camera: Camera,
    n_per_layer: tuple[int, int, int] = (3, 3, 3),
    arch: str = "caffenet",
    *,
    point_mask: jax.Array | None = None,
    crop: bool = True,
    backprop: str = "windows",
    transpose: str | tuple[str, ...] = "auto",
    backward_dtype=None,
    localize: str = "guided",
) -> HierarchicalFeatures:
    """Hierarchical CNN features of one masked RGB-D view (ICRA'17 §III-A; readings in the module docstring).

    Unbatched; jit- and vmap-able (vmap over images, or over the cluster masks of one image). `n_per_layer`,
    `arch`, `crop`, `backprop`, `transpose`, `backward_dtype` and `localize` are static.

    Args:
      params: AlexNet parameters (conv1..conv5).
      rgb: (H, W, 3) float RGB in [0, 1], fed at its own resolution (H, W >= the arch's minimum).
      depth: (H, W) metres along the optical axis, 0/NaN missing.
      mask: (H, W) cluster mask in [0, 1], dilated by the caller (`atgjax.geometry.cluster_masks`,
        `segment_objects`; not here). The image is multiplied by it before conv1 and each layer's response on
        the layer's grid: pixels where mask == 0 change nothing.
      camera: intrinsics of the view, (height, width) == (H, W).
      n_per_layer: (N5, N4, N3); N3 = 0 drops the conv3 level, N4 = N3 = 0 keeps conv5 only.
      arch: "caffenet" or "torchvision".
      point_mask: (H, W) pixels whose depth may localize a feature (default mask > 0.5); pass the undilated
        cluster so features never land on the supporting plane.
      crop: back-propagate only through each unit's receptive-field window (exact; False = whole grids, the
        per-unit reference path).
      backprop: "windows" (default: all units of a level in one batched guided backward on exact windows,
        `atgjax.vision.guided_windows`) or "crops" (one stride-aligned crop per unit and layer, session 1's path);
        both are exact and agree to float rounding; "none" skips the localization (every feature invalid: the
        benchmark's stage timings).
      transpose: "windows" only: how the transposed convolutions run ("auto", "conv", "matmul", "s2d" or one
        per layer; see `guided_windows.transpose_conv`).
      backward_dtype: "windows" only: None (float32) or jnp.bfloat16 for the localization's transposed
        convolutions (the trace and ids stay float32; pixels move by a fraction of a pixel).
      localize: "guided" (default: the guided-backprop mean pixel, reading 6), "cell" (the receptive-field
        centre of the feature's lowest unit, no guided backprop) or "peak" (the guided map's largest pixel;
        backprop "windows" only): reading 9, alternatives for the repeatability benchmark.

    Returns:
      `HierarchicalFeatures` with K = N5 + N5·N4 + N5·N4·N3 slots: ids (K, 3) int32, level (K,) int32,
      response (K,) float32, uv (K, 2) pixels (u right, v down), xyz (K, 3) camera frame metres, valid (K,).

    Raises:
      ValueError: shapes, dtypes, camera size or n_per_layer do not fit (the message names the argument).
      TypeError: `camera` is not a `Camera`.
    """
    _check_inputs(rgb, depth, mask, camera, n_per_layer, arch, point_mask)
    if localize not in LOCALIZE:
        raise ValueError(f"localize: expected one of {LOCALIZE}, got {localize!r}")
    if localize == "peak" and not (backprop == "windows" and crop):
        raise ValueError(f"localize: 'peak' needs backprop='windows' and crop=True, got backprop={backprop!r}, "
                         f"crop={crop!r}")
    mask = jnp.asarray(mask, jnp.float32)
    if localize == "cell":
        tr = _trace(params, rgb, mask, n_per_layer, arch, crop, backprop="none")
        tr["uv"] = _cell_centres(tr["units"], tr["level"], arch)
        tr["mass"] = jnp.ones_like(tr["response"])
    else:
        tr = _trace(params, rgb, mask, n_per_layer, arch, crop, backprop, transpose, backward_dtype,
                    peak=localize == "peak")
    ids, level, response, uv, mass = tr["ids"], tr["level"], tr["response"], tr["uv"], tr["mass"]

    points, depth_ok = depth_to_points(jnp.asarray(depth, jnp.float32), camera)
    pm = (mask > 0.5) if point_mask is None else (jnp.asarray(point_mask) > 0.5)
    xyz, has_point = _nearest_points(uv, points, depth_ok & pm)
    valid = (response > 0) & (mass > 0) & has_point & jnp.isfinite(response)
    response = jnp.where(jnp.isfinite(response), response, 0.0)
    return HierarchicalFeatures(
        ids=ids,
        level=level,
        response=response,
        uv=jnp.where(valid[:, None], uv, 0.0),
        xyz=jnp.where(valid[:, None], xyz, 0.0).astype(jnp.float32),
        valid=valid,
    )
