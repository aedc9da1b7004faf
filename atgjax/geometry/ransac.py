"""RANSAC segmentation of the supporting plane of an organized point cloud (ICRA'17 §III-A, ref. [28]).

JAX-native: a fixed number of hypotheses drawn with an explicit key, static shapes, jit- and vmap-able
(over images and keys). Write for one cloud; `vmap` for a batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _plane_from_three(p: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Plane (n (3,), d) through three points p (3, 3) and whether they are non-degenerate."""
    n = jnp.cross(p[1] - p[0], p[2] - p[0])
    norm = jnp.linalg.norm(n)
    ok = norm > 1e-12
    n = jnp.where(ok, n / jnp.where(ok, norm, 1.0), jnp.zeros(3, n.dtype))
    d = -jnp.dot(n, p[0])
    return jnp.concatenate([n, d[None]]), ok


def _orient_to_camera(plane: jnp.ndarray) -> jnp.ndarray:
    """Flip (n, d) so that d >= 0: the camera (the frame origin) lies on the normal's side."""
    sign = jnp.where(plane[3] < 0, -1.0, 1.0).astype(plane.dtype)
    return plane * sign


def _refit(points: jnp.ndarray, weights: jnp.ndarray, fallback: jnp.ndarray) -> jnp.ndarray:
    """Least-squares plane (total least squares: smallest principal axis) of weighted points (N, 3)."""
    total = jnp.sum(weights)
    safe_total = jnp.maximum(total, 1.0)
    centroid = jnp.sum(points * weights[:, None], axis=0) / safe_total
    centred = (points - centroid[None, :]) * weights[:, None]
    cov = centred.T @ (points - centroid[None, :]) / safe_total
    _, vecs = jnp.linalg.eigh(cov)
    n = vecs[:, 0]
    n = jnp.where(jnp.dot(n, fallback[:3]) < 0, -n, n)  # keep the hypothesis' orientation
    plane = jnp.concatenate([n, -jnp.dot(n, centroid)[None]])
    return jnp.where(total >= 3, plane, fallback)


def ransac_plane(
    points: jnp.ndarray,
    valid: jnp.ndarray,
    key: jax.Array,
    n_iters: int = 200,
    threshold: float | jnp.ndarray = 0.005,
    *,
    refine: bool = True,
    batch_size: int = 32,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Find the dominant plane of a point cloud with RANSAC.

    Each of `n_iters` hypotheses is the plane through three valid points drawn uniformly (with an
    explicit key); the hypothesis with the most inliers (|n·p + d| < threshold) wins (ties: the first).
    With `refine`, the winner is refitted by total least squares on its inliers and the inliers are
    recomputed once, as open3d's `segment_plane` does.

    Args:
      points: (H, W, 3) or (N, 3) points, any frame, metres (camera frame from `depth_to_points`).
      valid: (H, W) or (N,) bool, which points exist.
      key: a `jax.random` key.
      n_iters: number of hypotheses (static).
      threshold: inlier distance to the plane, metres (may be a traced scalar).
      refine: least-squares refit on the winner's inliers (static).
      batch_size: hypotheses scored at once (memory vs speed; static).

    Returns:
      plane: (4,) float32 (a, b, c, d), unit normal (a, b, c), points p on the plane satisfy n·p + d = 0,
        oriented so that d >= 0 (the frame origin, i.e. the camera, is on the normal's side). All zeros if
        fewer than three valid points.
      inliers: same shape as `valid`, bool: valid points within `threshold` of the plane.
    """
    grid_shape = valid.shape
    pts = jnp.asarray(points, jnp.float32).reshape(-1, 3)
    ok_pts = jnp.asarray(valid).reshape(-1).astype(bool)
    n_valid = jnp.sum(ok_pts.astype(jnp.int32))
    # Draw valid indices: uniform rank r in [0, n_valid), then the index of the r-th valid point.
    ranks = jax.random.randint(key, (n_iters, 3), 0, jnp.maximum(n_valid, 1))
    cumsum = jnp.cumsum(ok_pts.astype(jnp.int32))
    idx = jnp.searchsorted(cumsum, ranks + 1, side="left")
    idx = jnp.clip(idx, 0, pts.shape[0] - 1)
    planes, ok = jax.vmap(_plane_from_three)(pts[idx])  # (n_iters, 4), (n_iters,)

    def count(plane):
        dist = jnp.abs(pts @ plane[:3] + plane[3])
        return jnp.sum((ok_pts & (dist < threshold)).astype(jnp.int32))

    counts = jax.lax.map(count, planes, batch_size=min(batch_size, n_iters))
    counts = jnp.where(ok, counts, -1)
    best = planes[jnp.argmax(counts)]
    if refine:
        dist = jnp.abs(pts @ best[:3] + best[3])
        best = _refit(pts, (ok_pts & (dist < threshold)).astype(jnp.float32), best)
    enough = n_valid >= 3
    best = jnp.where(enough & jnp.any(ok), _orient_to_camera(best), jnp.zeros(4, jnp.float32))
    dist = jnp.abs(pts @ best[:3] + best[3])
    inliers = ok_pts & (dist < threshold) & jnp.any(best[:3] != 0)
    return best, inliers.reshape(grid_shape)
