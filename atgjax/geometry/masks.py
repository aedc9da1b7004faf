"""Per-cluster 2-D masks, dilated (ICRA'17 §III-A: "This mask is dilated to preserve the boundary of the
object"), and the RGB-D segmentation pipeline that produces them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from atgjax.geometry.camera import Camera, depth_to_points
from atgjax.geometry.clusters import euclidean_clusters
from atgjax.geometry.ransac import ransac_plane


def dilate(mask: jnp.ndarray, dilate_px: int) -> jnp.ndarray:
    """Binary dilation of (..., H, W) by a (2·dilate_px + 1)² square (Chebyshev radius, static)."""
    if dilate_px <= 0:
        return mask
    k = 2 * int(dilate_px) + 1
    nd = mask.ndim
    window = (1,) * (nd - 2) + (k, k)
    pads = [(0, 0)] * (nd - 2) + [(dilate_px, dilate_px)] * 2
    return jax.lax.reduce_window(mask, jnp.array(0, mask.dtype), jax.lax.max, window, (1,) * nd, pads)


def cluster_masks(labels: jnp.ndarray, max_clusters: int, dilate_px: int = 0) -> jnp.ndarray:
    """One 0/1 mask per cluster slot, dilated by `dilate_px` pixels.

    Args:
      labels: (H, W) int32 cluster slot per pixel, -1 for none (from `euclidean_clusters`).
      max_clusters: C (static).
      dilate_px: dilation radius in pixels (static; square structuring element).

    Returns:
      (C, H, W) float32 in {0, 1}; all zeros for empty slots. Ready as the `mask` of the masked forward pass.
    """
    labels = jnp.asarray(labels)
    onehot = (labels[None, :, :] == jnp.arange(max_clusters, dtype=labels.dtype)[:, None, None]).astype(jnp.float32)
    return dilate(onehot, int(dilate_px))


@struct.dataclass
class Segmentation:
    """RGB-D segmentation of one view: supporting plane, object clusters and their masks.

    Attributes:
      points: (H, W, 3) camera frame, metres.
      point_valid: (H, W) bool valid depth.
      plane: (4,) (n, d), n·p + d = 0, d >= 0 (camera side), camera frame.
      plane_inliers: (H, W) bool.
      labels: (H, W) int32 cluster slot or -1.
      cluster_valid: (C,) bool.
      sizes: (C,) int32 points per cluster.
      masks: (C, H, W) float32 dilated 0/1 masks.
    """

    points: jnp.ndarray
    point_valid: jnp.ndarray
    plane: jnp.ndarray
    plane_inliers: jnp.ndarray
    labels: jnp.ndarray
    cluster_valid: jnp.ndarray
    sizes: jnp.ndarray
    masks: jnp.ndarray


def segment_objects(
    depth: jnp.ndarray,
    camera: Camera,
    key: jax.Array,
    *,
    max_clusters: int = 4,
    n_iters: int = 200,
    plane_threshold: float = 0.005,
    cluster_distance: float = 0.01,
    min_size: int = 20,
    dilate_px: int = 4,
    above_plane: bool = True,
) -> Segmentation:
    """Depth → points → RANSAC supporting plane → Euclidean clusters of the rest → dilated masks.

    Args:
      depth: (H, W) metres, 0/NaN missing.
      camera: intrinsics matching depth.shape.
      key: `jax.random` key for RANSAC.
      max_clusters, n_iters, dilate_px: static sizes.
      plane_threshold: RANSAC inlier distance, metres.
      cluster_distance: Euclidean cluster tolerance, metres.
      min_size: smallest cluster kept, points.
      above_plane: keep only points on the camera's side of the plane (drops what is under the table).

    Returns:
      a `Segmentation`.
    """
    points, point_valid = depth_to_points(depth, camera)
    plane, inliers = ransac_plane(points, point_valid, key, n_iters, plane_threshold)
    rest = point_valid & ~inliers
    if above_plane:
        rest = rest & ((points @ plane[:3] + plane[3]) > 0)
    labels, cluster_valid, sizes = euclidean_clusters(points, rest, max_clusters, cluster_distance, min_size=min_size)
    masks = cluster_masks(labels, max_clusters, dilate_px)
    return Segmentation(points, point_valid, plane, inliers, labels, cluster_valid, sizes, masks)
