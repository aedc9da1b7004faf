"""Alternative localisations of the hierarchical features (ICRA'17 §III-A, 000 §III-A2), kept for tests and
benchmarks.

Production (`atgjax.vision.hierarchical_features`) localizes every feature by guided backpropagation of its
lowest unit on exact receptive-field windows, all units of a level in one batched chain, transposes per backend
(`guided_windows.auto_transpose`), float32: the fastest measured on the CPU and on an H100 at batch >= 16
(docs/benchmarks.md). The forms here run the same trace (`hierarchical.trace_tree`, same ids and responses) with
another localization, so `bench_features` and `bench_repeatability` time and measure them beside production and
the tests check them against each other:

- backprop "crops": one guided backward per unit through stride-aligned receptive-field crops
  (`guided.guided_backprop_window`; session 1's path; 1.8x slower than production on the CPU, 1.3x at batch 125
  on an H100, 7 % faster at batch 1 there); "whole": the same on whole grids (trace included, `crop=False`:
  4.3x slower than the crops on the CPU, 3x on an H200 at batch 125), the plainest form; "none": no
  localization (every feature invalid: the benchmark's forward + trace stage timing).
- backprop "windows" with another `transpose` (per layer "conv", "matmul", "s2d"; production: "auto") or
  `backward_dtype=jnp.bfloat16` (the transposed convolutions in bfloat16, float32 accumulation: 216 vs 312 ms
  per 227² image on the CPU, pixels within 0.01 px; not measured on a GPU).
- localize "cell": uv = the receptive-field centre of the feature's lowest unit (`receptive_field_grid`), no
  guided backprop; valid = response > 0 and a depth pixel exists. "peak" (backprop "windows" only): uv = the
  centre of the pixel where the guided map Σ_colour |∂unit/∂x| is largest, instead of its weighted mean. The
  repeatability benchmark measures both (docs/repeatability.md: neither is a lever with the untrained weights).

`hierarchical_features_variant(..., backprop="windows", localize="guided", transpose="auto")` is production.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from atgjax.geometry.camera import Camera
from atgjax.vision.features_types import HierarchicalFeatures
from atgjax.vision.guided import guided_backprop_window
from atgjax.vision.guided_windows import guided_windows, window_centroids, window_inputs, window_plan
from atgjax.vision.hierarchical import (
    check_feature_inputs,
    features_from_trace,
    receptive_field_grid,
    trace_tree,
    windows_localizer,
)

BACKPROPS = ("windows", "crops", "whole", "none")
LOCALIZE = ("guided", "cell", "peak")


def window_peaks(start: jax.Array, grad: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pixel centre (U, 2) (u, v) of the maximum of Σ_colour |grad| over each window (first in row-major order on
    ties), and the window's gradient mass (U,); start (U, 2) (row, col), grad (U, m, m, 3) as `guided_windows`."""
    w = jnp.sum(jnp.abs(grad), axis=-1)  # (U, m_h, m_w)
    flat = jnp.argmax(w.reshape(w.shape[0], -1), axis=1)
    rows = start[:, 0].astype(jnp.float32) + (flat // w.shape[2]).astype(jnp.float32) + 0.5
    cols = start[:, 1].astype(jnp.float32) + (flat % w.shape[2]).astype(jnp.float32) + 0.5
    total = jnp.sum(w, axis=(1, 2))
    return jnp.where((total > 0)[:, None], jnp.stack([cols, rows], axis=-1), 0.0), total


def windows_variant_localizer(transpose="auto", dtype=None, peak: bool = False):
    """A `trace_tree` localizer on exact windows with another transpose method, a bfloat16 backward, or the
    guided map's peak pixel instead of its mean (`window_peaks`)."""

    def localizer(params, arch, x, inputs, outputs, masks):
        plan = window_plan(arch, x.shape[:2])
        fwd = window_inputs(plan, outputs, masks)

        def localize(layer, units_yx, channels):
            start, grad = guided_windows(params, plan, fwd, layer, units_yx, channels, transpose=transpose,
                                         dtype=dtype)
            return window_peaks(start, grad) if peak else window_centroids(start, grad)

        return localize

    return localizer


def per_unit_localizer(crop: bool = True):
    """A `trace_tree` localizer: one guided backward per unit (`guided_backprop_window`, vmapped over the units),
    through receptive-field crops (crop=True) or whole grids; uv = the weighted mean pixel centre (reading 6)."""

    def localizer(params, arch, x, inputs, outputs, masks):
        def one(yx, ch, layer):
            start, grad = guided_backprop_window(params, arch, inputs, masks, layer, yx, ch, outputs=outputs,
                                                 crop=crop)
            w = jnp.sum(jnp.abs(grad), axis=-1)  # (m_h, m_w)
            total = jnp.sum(w)
            rows = start[0] + jnp.arange(w.shape[0], dtype=jnp.float32) + 0.5
            cols = start[1] + jnp.arange(w.shape[1], dtype=jnp.float32) + 0.5
            safe = jnp.where(total > 0, total, 1.0)
            v = jnp.sum(w * rows[:, None]) / safe
            u = jnp.sum(w * cols[None, :]) / safe
            return jnp.where(total > 0, jnp.stack([u, v]), 0.0), total

        def localize(layer, units_yx, channels):
            return jax.vmap(lambda yx, ch: one(yx, ch, layer))(units_yx, channels)

        return localize

    return localizer


def cell_centres(units: jax.Array, level: jax.Array, arch: str) -> jax.Array:
    """uv (K, 2) (u right, v down, continuous pixels) of the receptive-field centres of each feature's lowest unit
    `units` (K, 2) (row, col on its layer's grid), level (K,) 5, 4 or 3."""
    grid = receptive_field_grid(arch)
    stride = jnp.zeros(level.shape, jnp.float32)
    offset = jnp.zeros(level.shape, jnp.float32)
    for lv in (5, 4, 3):
        s, o = grid[f"conv{lv}"]
        stride = jnp.where(level == lv, jnp.float32(s), stride)
        offset = jnp.where(level == lv, jnp.float32(o), offset)
    rc = offset[:, None] + stride[:, None] * units.astype(jnp.float32)  # (K, 2) (row, col)
    return rc[:, ::-1]


def hierarchical_features_variant(
    params: Mapping,
    rgb: jax.Array,
    depth: jax.Array,
    mask: jax.Array,
    camera: Camera,
    n_per_layer: tuple[int, int, int] = (3, 3, 3),
    arch: str = "caffenet",
    *,
    point_mask: jax.Array | None = None,
    backprop: str = "windows",
    localize: str = "guided",
    transpose: str | tuple[str, ...] = "auto",
    backward_dtype=None,
) -> HierarchicalFeatures:
    """`atgjax.vision.hierarchical_features` with another localization (module docstring); same arguments and
    result, plus (all static):

    Args:
      backprop: "windows" (production), "crops", "whole" or "none".
      localize: "guided" (production), "cell" or "peak" (backprop "windows" only).
      transpose: backprop "windows": "auto" (production), "conv", "matmul", "s2d" or one per layer (conv1..conv5).
      backward_dtype: backprop "windows": None (float32, production) or jnp.bfloat16.

    Raises:
      ValueError: as `hierarchical_features`, or an unknown backprop / localize, or localize="peak" without
        backprop="windows".
    """
    check_feature_inputs(rgb, depth, mask, camera, n_per_layer, arch, point_mask)
    if backprop not in BACKPROPS:
        raise ValueError(f"backprop: expected one of {BACKPROPS}, got {backprop!r}")
    if localize not in LOCALIZE:
        raise ValueError(f"localize: expected one of {LOCALIZE}, got {localize!r}")
    if localize == "peak" and backprop != "windows":
        raise ValueError(f"localize: 'peak' needs backprop='windows', got backprop={backprop!r}")
    mask = jnp.asarray(mask, jnp.float32)
    crop = backprop != "whole"
    if localize == "cell" or backprop == "none":
        localizer = None
    elif backprop == "windows":
        plain = localize == "guided" and backward_dtype is None and transpose == "auto"
        localizer = windows_localizer if plain else windows_variant_localizer(transpose, backward_dtype,
                                                                              localize == "peak")
    else:
        localizer = per_unit_localizer(crop)
    tr = trace_tree(params, rgb, mask, n_per_layer, arch, localizer, crop=crop)
    if localize == "cell":
        tr["uv"] = cell_centres(tr["units"], tr["level"], arch)
        tr["mass"] = jnp.ones_like(tr["response"])
    return features_from_trace(tr, depth, mask, camera, point_mask)
