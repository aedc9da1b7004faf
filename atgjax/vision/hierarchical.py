"""Hierarchical CNN features: masked forward, per-layer backward trace, guided-backprop 3-D localization.

ICRA'17 (paper 001) §III-A, localized as in ICRA'18 (paper 000) §III-A2. Readings of the prose, made exact:

0. Masked input: the network input is the preprocessed image (after mean subtraction) times the image mask
   (`masked_input`): exactly 0 outside a 0/1 mask, before conv1 (else conv1 units at the mask's edge read
   up to ~8 px of unmasked image), so pixels outside the mask change nothing. `mask` is the dilated cluster
   mask as the caller passes it (`cluster_masks` / `segment_objects` dilate it; nothing is dilated here);
   the features, `guided_map` and the reference localisations (`atgjax._reference.localisation`) all run on
   this masked input.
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
   few pixels past the mask's edge through conv1's kernels). All units of a level go down in one batched
   chain on exact receptive-field windows (`guided_windows.py`, transposes chosen per backend by
   `guided_windows.auto_transpose`): the one production path, the fastest measured on the CPU (209 ms vs
   376 ms for per-unit crops at 227², batch 1, 2026-12-17) and on an H100 at batch 16 / 125 (3.67 / 16.95 ms vs
   4.32 / 22.64 ms; at batch 1 the crops took 1.64 ms vs 1.77 ms), see docs/benchmarks.md. The per-unit crop path, whole
   grids, other transposes, a bfloat16 backward and the "cell" / "peak" pixels are reference forms in
   `atgjax._reference.localisation`. Cost per 227² CaffeNet image, N = (3, 3, 3), in FLOPs (2 × MAC):
   masked forward 1.33 G, trace ≈ 0.1 G, localization 4.19 G of useful multiply-adds on exact windows (conv5
   units 0.90 G, conv4 1.43 G, conv3 1.86 G; conv2's and conv1's transposes dominate); computed as direct
   transposed convolutions that multiply the windows' zero padding too it is 7.87 G ("conv"), as matmul +
   col2im the 4.19 G ("matmul"), and the crop path computes ≈ 7 G plus a pool/LRN forward per unit and layer.
7. xyz: the camera-frame point of the valid-depth pixel inside `point_mask` nearest to uv.
8. valid = response > 0, a non-zero guided gradient, and such a depth pixel exists; invalid slots are never
   NaN (uv, xyz = 0).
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


def check_feature_inputs(rgb, depth, mask, camera, n_per_layer, arch, point_mask) -> None:
    """Host-boundary checks of `hierarchical_features`' arguments (ValueError / TypeError naming the argument)."""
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


def windows_localizer(params: Mapping, arch: str, x: jax.Array, inputs: list, outputs: list, masks: list):
    """The production localization of reading 6 for one image: a function (layer, units_yx (U, 2), channels (U,))
    -> (uv (U, 2) guided-backprop mean pixel (u, v), mass (U,) Σ w), all U units of the level in one batched
    guided backward on exact windows (`guided_windows`, per-backend `auto_transpose`, float32).

    Args: x (H, W, 3) the masked network input; inputs / outputs / masks: the masked forward's tensors per conv
    layer (see `trace_tree`; only outputs and masks are read)."""
    plan = window_plan(arch, x.shape[:2])
    fwd = window_inputs(plan, outputs, masks)

    def localize(layer, units_yx, channels):
        return window_centroids(*guided_windows(params, plan, fwd, layer, units_yx, channels))

    return localize


def _no_localization(params, arch, x, inputs, outputs, masks):
    def localize(layer, units_yx, channels):
        return jnp.zeros((units_yx.shape[0], 2), jnp.float32), jnp.zeros((units_yx.shape[0],), jnp.float32)

    return localize


def trace_tree(params: Mapping, rgb: jax.Array, mask: jax.Array, n_per_layer, arch: str,
               localizer=windows_localizer, *, crop: bool = True) -> dict:
    """Masked forward, tree trace (readings 0-5) and the localization of every feature's lowest unit.

    Args:
      params, rgb (H, W, 3), mask (H, W) float32, n_per_layer, arch: as `hierarchical_features` (unchecked).
      localizer: `windows_localizer` (production) or None (no localization: uv = 0, mass = 0), or a function
        of the same signature (the reference forms of `atgjax._reference.localisation`).
      crop: the trace's one-layer vjps on receptive-field crops (exact); False = whole grids (a reference).

    Returns:
      dict: ids (K, 3) int32, level (K,) int32, response (K,) float32, uv (K, 2), mass (K,), units (K, 2)
      int32 (each feature's lowest unit on its layer's grid), and the forward tensors x (H, W, 3) masked
      network input, inputs [x, a1..a4], outputs [a1..a5], masks [m1..m5].
    """
    n5, n4, n3 = (int(n) for n in n_per_layer)
    x = preprocess(rgb, arch)[0]
    acts, layer_mask = masked_activations(params, x, mask, arch)
    x = masked_input(x, mask)  # conv1's input as the masked forward saw it
    inputs = [x] + [acts[name] for name in CONV_LAYERS[:-1]]
    outputs = [acts[name] for name in CONV_LAYERS]
    masks = [layer_mask[name] for name in CONV_LAYERS]
    localize = (_no_localization if localizer is None else localizer)(params, arch, x, inputs, outputs, masks)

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

    return dict(ids=jnp.concatenate(ids).astype(jnp.int32), level=jnp.concatenate(levels),
                response=jnp.concatenate(responses).astype(jnp.float32), uv=jnp.concatenate(uvs).astype(jnp.float32),
                mass=jnp.concatenate(masses), units=jnp.concatenate(units), x=x, inputs=inputs, outputs=outputs,
                masks=masks)


def features_from_trace(tr: dict, depth: jax.Array, mask: jax.Array, camera: Camera,
                        point_mask: jax.Array | None = None) -> HierarchicalFeatures:
    """Readings 7-8: each feature's 3-D point (the valid-depth pixel of `point_mask` nearest its uv) and validity.

    Args: tr: `trace_tree`'s dict (ids, level, response, uv, mass); depth (H, W) metres; mask (H, W) float32;
      camera: the view's intrinsics; point_mask: (H, W) or None (= mask > 0.5).
    """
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


def guided_map(params: Mapping, rgb: jax.Array, mask: jax.Array, slot: int, n_per_layer=(3, 3, 3),
               arch: str = "caffenet") -> jax.Array:
    """Guided-backpropagation map of feature `slot` (paper 000 Fig. 7): (H, W) Σ_colour |∂unit/∂x|.

    Recomputes the trace of `hierarchical_features` (same arguments: `mask` is the same dilated cluster
    mask, the image is masked before conv1 the same way) and back-propagates the slot's lowest unit to the
    masked network input x through receptive-field crops (`guided.guided_backprop_window`: one unit, one
    picture); zero outside the unit's receptive field. Its weighted mean pixel centre is the feature's `uv`
    (reading 6). `slot`, `n_per_layer` and `arch` are static.
    """
    n5, n4, _ = (int(n) for n in n_per_layer)
    slot = int(slot)
    if not 0 <= slot < num_features(n_per_layer):
        raise ValueError(f"slot: expected 0 <= slot < {num_features(n_per_layer)}, got {slot}")
    _check("rgb", rgb, ndim=3, dtype_kind="f")
    _check("mask", mask, shape=tuple(rgb.shape[:2]), dtype_kind="fb")
    level = 5 if slot < n5 else (4 if slot < n5 + n5 * n4 else 3)  # breadth-first slot order
    mask = jnp.asarray(mask, jnp.float32)
    tr = trace_tree(params, rgb, mask, n_per_layer, arch, None)  # the trace; one unit goes down below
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
) -> HierarchicalFeatures:
    """Hierarchical CNN features of one masked RGB-D view (ICRA'17 §III-A; readings in the module docstring).

    Unbatched; jit- and vmap-able (vmap over images, or over the cluster masks of one image). `n_per_layer` and
    `arch` are static. Localization: guided backprop on exact windows, batched over the units of a level
    (reading 6; the reference forms are in `atgjax._reference.localisation`).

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

    Returns:
      `HierarchicalFeatures` with K = N5 + N5·N4 + N5·N4·N3 slots: ids (K, 3) int32, level (K,) int32,
      response (K,) float32, uv (K, 2) pixels (u right, v down), xyz (K, 3) camera frame metres, valid (K,).

    Raises:
      ValueError: shapes, dtypes, camera size or n_per_layer do not fit (the message names the argument).
      TypeError: `camera` is not a `Camera`.
    """
    check_feature_inputs(rgb, depth, mask, camera, n_per_layer, arch, point_mask)
    mask = jnp.asarray(mask, jnp.float32)
    tr = trace_tree(params, rgb, mask, n_per_layer, arch, windows_localizer)
    return features_from_trace(tr, depth, mask, camera, point_mask)
