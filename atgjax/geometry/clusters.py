"""Euclidean cluster extraction on an organized point cloud (the PCL step of the ratchet paper, 000 §III-A2).

Two valid points are linked when they are neighbours on the pixel grid (within `radius_px` pixels,
Chebyshev) and closer than `distance` metres in 3-D; clusters are the connected components of these links.
On organized clouds this is PCL's `EuclideanClusterExtraction` restricted to grid neighbourhoods (points of
one surface are always linked through their grid neighbours). Static shapes: at most `max_clusters`
clusters, largest first, with a `valid` mask. jit- and vmap-able.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _shift(x: jnp.ndarray, dy: int, dx: int, fill) -> jnp.ndarray:
    """out[i, j] = x[i + dy, j + dx] (fill outside the grid) for x (H, W, ...)."""
    h, w = x.shape[:2]
    pad = [(max(0, -dy), max(0, dy)), (max(0, -dx), max(0, dx))] + [(0, 0)] * (x.ndim - 2)
    xp = jnp.pad(x, pad, constant_values=fill)
    y0, x0 = max(0, -dy) + dy, max(0, -dx) + dx
    return jax.lax.slice(xp, (y0, x0) + (0,) * (x.ndim - 2), (y0 + h, x0 + w) + x.shape[2:])


def connected_components(points: jnp.ndarray, valid: jnp.ndarray, distance, radius_px: int = 1,
                         max_iters: int | None = None) -> jnp.ndarray:
    """Component id of every pixel: the smallest flat index in its component, H*W for invalid pixels.

    Label propagation (min over linked neighbours) with pointer jumping, iterated to a fixed point
    (`lax.while_loop`, at most `max_iters` rounds, default H*W, which is always enough).

    Args:
      points: (H, W, 3) metres, any frame.
      valid: (H, W) bool.
      distance: link threshold, metres.
      radius_px: grid neighbourhood radius (static).

    Returns:
      (H, W) int32 component ids.
    """
    h, w = valid.shape
    big = h * w
    offsets = [(dy, dx) for dy in range(-radius_px, radius_px + 1) for dx in range(-radius_px, radius_px + 1)
               if (dy, dx) > (0, 0)]  # half the neighbourhood; the other half is the mirror
    d2 = jnp.asarray(distance, jnp.float32) ** 2
    links = []
    for dy, dx in offsets:
        q = _shift(points, dy, dx, 0.0)
        qv = _shift(valid, dy, dx, False)
        links.append(valid & qv & (jnp.sum((points - q) ** 2, axis=-1) < d2))
    flat_idx = jnp.arange(big, dtype=jnp.int32).reshape(h, w)
    init = jnp.where(valid, flat_idx, big)

    def propagate(labels):
        new = labels
        for (dy, dx), link in zip(offsets, links):
            fwd = _shift(labels, dy, dx, big)  # neighbour at (+dy, +dx)
            new = jnp.minimum(new, jnp.where(link, fwd, big))
            back = jnp.where(link, labels, big)  # the link seen from the neighbour's side
            new = jnp.minimum(new, _shift(back, -dy, -dx, big))
        # Pointer jumping: a label is a pixel of the same component; take that pixel's label.
        table = jnp.concatenate([new.reshape(-1), jnp.array([big], jnp.int32)])
        for _ in range(2):
            new = table[new]
            table = jnp.concatenate([new.reshape(-1), jnp.array([big], jnp.int32)])
        return new

    limit = big if max_iters is None else int(max_iters)

    def cond(state):
        _, changed, it = state
        return changed & (it < limit)

    def body(state):
        labels, _, it = state
        new = propagate(labels)
        return new, jnp.any(new != labels), it + 1

    labels, _, _ = jax.lax.while_loop(cond, body, (init, jnp.array(True), jnp.array(0, jnp.int32)))
    return labels


def euclidean_clusters(
    points: jnp.ndarray,
    valid: jnp.ndarray,
    max_clusters: int = 8,
    distance: float | jnp.ndarray = 0.01,
    *,
    min_size: int | jnp.ndarray = 1,
    radius_px: int = 1,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Euclidean clusters of an organized cloud, largest first.

    Args:
      points: (H, W, 3) metres (camera frame from `depth_to_points`, or any frame).
      valid: (H, W) bool: points to cluster (e.g. valid depth and not on the RANSAC plane).
      max_clusters: C, the number of cluster slots (static).
      distance: 3-D link distance, metres (PCL's cluster tolerance).
      min_size: clusters with fewer points are dropped (their pixels get label -1).
      radius_px: pixel-grid neighbourhood radius (static); 1 = 8-neighbourhood.

    Returns:
      labels: (H, W) int32 cluster slot in [0, C) or -1 (invalid, dropped, or beyond the C largest).
      cluster_valid: (C,) bool.
      sizes: (C,) int32 number of points per slot (0 for invalid slots). Ties in size: the cluster
        whose first pixel (row-major) comes first gets the lower slot.
    """
    points = jnp.asarray(points, jnp.float32)
    valid = jnp.asarray(valid).astype(bool)
    h, w = valid.shape
    big = h * w
    comp = connected_components(points, valid, distance, radius_px)
    counts = jax.ops.segment_sum(valid.reshape(-1).astype(jnp.int32), comp.reshape(-1), num_segments=big + 1)[:big]
    sizes, roots = jax.lax.top_k(counts, max_clusters)
    cluster_valid = (sizes >= jnp.maximum(min_size, 1)) & (sizes > 0)
    slot_of_root = jnp.full((big + 1,), -1, jnp.int32)
    slot_of_root = slot_of_root.at[roots].set(jnp.where(cluster_valid, jnp.arange(max_clusters, dtype=jnp.int32), -1))
    slot_of_root = slot_of_root.at[big].set(-1)
    labels = slot_of_root[comp]
    return labels, cluster_valid, jnp.where(cluster_valid, sizes, 0).astype(jnp.int32)
