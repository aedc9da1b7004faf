"""Pure feature-selection functions on fixed-size feature arrays (000 §III-B2, §III-C).

Everything here is array-in, array-out (`jax.numpy`, static shapes, `valid`/`present` masks), written for
one set of demonstrations; nothing reads files or Python objects. `union_ids` is the one host-side helper
(it decides a capacity). Conventions:

- D demonstrations, K feature slots per cluster, U matched feature tuples, R robot frames.
- A feature's identity is its tuple (f5, f4, f3); features are matched across demonstrations by tuple.
- "variance" of a set of 3-vectors is the trace of their population covariance: mean_d |o_d - ō|², in m²;
  "std" is its square root, in metres (ddof = 0: a feature seen once has std 0).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

_BIG = 1e30  # stands in for +inf in sort keys so that masked entries sort last without NaN arithmetic


def union_ids(ids, valid) -> np.ndarray:
    """Sorted union of the valid feature tuples over any leading axes (host side).

    Args:
      ids: (..., K, 3) int tuple ids; valid: (..., K) bool.

    Returns:
      (U, 3) int32 distinct valid tuples, lexicographically sorted (U >= 1; (-9, -9, -9) rows never occur).
    """
    ids = np.asarray(ids).reshape(-1, 3)
    valid = np.asarray(valid, bool).reshape(-1)
    rows = ids[valid]
    if rows.shape[0] == 0:
        return np.zeros((0, 3), np.int32)
    return np.unique(rows, axis=0).astype(np.int32)


def match_features(ref_ids: jnp.ndarray, ids: jnp.ndarray, valid: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Find each reference tuple among one cluster's features.

    Args:
      ref_ids: (U, 3) int tuples to look for.
      ids: (K, 3) int tuples of one cluster; valid: (K,) bool.

    Returns:
      index: (U,) int32 slot k of the match (0 where absent); found: (U,) bool.
    """
    eq = jnp.all(ref_ids[:, None, :] == ids[None, :, :], axis=-1) & valid[None, :]
    return jnp.argmax(eq, axis=1).astype(jnp.int32), jnp.any(eq, axis=1)


def gather_matched(values: jnp.ndarray, index: jnp.ndarray, found: jnp.ndarray) -> jnp.ndarray:
    """values (K, ...) gathered at `index` (U,), zeros where not `found`: (U, ...)."""
    out = values[index]
    mask = found.reshape(found.shape + (1,) * (out.ndim - 1))
    return jnp.where(mask, out, jnp.zeros_like(out))


def vector_mean_var(values: jnp.ndarray, present: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Mean, variance (trace of the population covariance) and count over the leading (demonstration) axis.

    Args:
      values: (D, F, V) one V-vector per demonstration and feature; present: (D, F) bool.

    Returns:
      mean: (F, V) (zeros where count = 0); var: (F,) mean_d |x_d - mean|² over present d (0 where count <= 1);
      count: (F,) int32 number of demonstrations where the feature is present (n_f).
    """
    values, present = jnp.asarray(values), jnp.asarray(present)
    w = present.astype(values.dtype)
    count = jnp.sum(w, axis=0)
    safe = jnp.maximum(count, 1.0)
    mean = jnp.sum(values * w[..., None], axis=0) / safe[:, None]
    sq = jnp.sum((values - mean[None]) ** 2, axis=-1)
    var = jnp.sum(sq * w, axis=0) / safe
    return mean, var, count.astype(jnp.int32)


def consistency_scores(
    values: jnp.ndarray, present: jnp.ndarray, weights: jnp.ndarray | float = 1.0, std_floor: float = 1e-4
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Consistency score S_c = w · n_f / std(f) of each feature across matched steps (000 §III-C1).

    Args:
      values: (D, F, V) the value of feature f in demonstration d (positions relative to the cluster centroid
        for visual features, frame positions for proprioceptive ones, the force vector for force).
      present: (D, F) bool: feature f appears in demonstration d.
      weights: (F,) or scalar: the paper weighs visual, proprioceptive and force features 1, 1, 0.001.
      std_floor: std(f) is floored here (value units) so a single observation (std 0) scores finitely.

    Returns:
      score: (F,) w · n_f / max(std, std_floor), 0 for features never present;
      n_f: (F,) int32; std: (F,) sqrt(variance) as in `vector_mean_var`.
    """
    values = jnp.asarray(values)
    _, var, count = vector_mean_var(values, present)
    std = jnp.sqrt(var)
    w = jnp.broadcast_to(jnp.asarray(weights, values.dtype), count.shape)
    score = jnp.where(count > 0, w * count.astype(values.dtype) / jnp.maximum(std, std_floor), 0.0)
    return score, count, std


def top_n(score: jnp.ndarray, valid: jnp.ndarray, n: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Indices of the n largest valid scores (ties: lower index first).

    Returns:
      index: (n,) int32; ok: (n,) bool (False for padding when fewer than n are valid).
    """
    key = jnp.where(valid, -score, _BIG)
    order = jnp.argsort(key, stable=True)
    if order.shape[0] < n:
        pad = n - order.shape[0]
        order = jnp.concatenate([order, jnp.zeros((pad,), order.dtype)])
        ok = jnp.concatenate([valid[order[: n - pad]], jnp.zeros((pad,), bool)])
        return order.astype(jnp.int32), ok
    order = order[:n]
    return order.astype(jnp.int32), valid[order]


def nearest_features(
    point: jnp.ndarray, xyz: jnp.ndarray, valid: jnp.ndarray, n: int
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """The n valid features nearest `point` (000 §III-B2's proximity rule).

    Args:
      point: (3,) world, metres; xyz: (K, 3) world, metres; valid: (K,) bool (e.g. valid & level == 5).

    Returns:
      index: (n,) int32, ok: (n,) bool, distance: (n,) metres (+inf where not ok).
    """
    dist = jnp.linalg.norm(xyz - point[None, :], axis=-1)
    index, ok = top_n(-dist, valid, n)
    return index, ok, jnp.where(ok, dist[index], jnp.inf)


def to_hand_frame(xyz: jnp.ndarray, hand_pos: jnp.ndarray, hand_rot: jnp.ndarray) -> jnp.ndarray:
    """World points (K, 3) expressed in the hand frame (pos (3,), rot (3, 3) world): R^T (x - p)."""
    return (xyz - hand_pos[None, :]) @ hand_rot


def carry_with_hand(
    xyz: jnp.ndarray, pos_before: jnp.ndarray, rot_before: jnp.ndarray, pos_after: jnp.ndarray, rot_after: jnp.ndarray
) -> jnp.ndarray:
    """Where points (K, 3) rigidly attached to the hand end up after the hand moves (world frame)."""
    return to_hand_frame(xyz, pos_before, rot_before) @ rot_after.T + pos_after[None, :]


def tool_stability(
    ids_before: jnp.ndarray, xyz_before: jnp.ndarray, valid_before: jnp.ndarray,
    ids_after: jnp.ndarray, xyz_after: jnp.ndarray, valid_after: jnp.ndarray,
    pos_before: jnp.ndarray, rot_before: jnp.ndarray, pos_after: jnp.ndarray, rot_after: jnp.ndarray,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Displacement in the hand frame of each tool feature from before to after the action (000 §III-B2 a_VV).

    A feature on a rigidly grasped tool keeps its hand-frame position; features re-observed elsewhere do not.
    Each tool feature is looked up by tuple among all features observed after the action.

    Args:
      ids_before: (K, 3), xyz_before: (K, 3) world, valid_before: (K,): the tool cluster before the action.
      ids_after: (M, 3), xyz_after: (M, 3) world, valid_after: (M,): every feature after the action (flattened).
      pos_/rot_before, pos_/rot_after: the active hand frame's world pose before / after.

    Returns:
      displacement: (K,) metres (+inf where the feature is invalid before); reobserved: (K,) bool (False:
      the tuple was not seen after the action, its displacement is reported as 0 and is unverified).
    """
    index, found = match_features(ids_before, ids_after, valid_after)
    h_before = to_hand_frame(xyz_before, pos_before, rot_before)
    h_after = to_hand_frame(xyz_after[index], pos_after, rot_after)
    disp = jnp.linalg.norm(h_after - h_before, axis=-1)
    disp = jnp.where(found, disp, 0.0)
    return jnp.where(valid_before, disp, jnp.inf), found & valid_before


def pair_offset_stats(
    a_xyz: jnp.ndarray, a_present: jnp.ndarray, b_xyz: jnp.ndarray, b_present: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Offsets a − b for every pair (a_i, b_j) across demonstrations: mean, variance, count (000 §III-C2).

    Args:
      a_xyz: (D, P, 3), a_present: (D, P); b_xyz: (D, Q, 3), b_present: (D, Q). World frame, metres.

    Returns:
      mean_offset: (P, Q, 3) mean over demonstrations where both are present of a − b (b→a), metres;
      var: (P, Q) var(a, b) = mean_d |o_d − ō|², m²; count: (P, Q) int32 demonstrations with both present.
    """
    d, p, _ = a_xyz.shape
    q = b_xyz.shape[1]
    off = a_xyz[:, :, None, :] - b_xyz[:, None, :, :]
    both = a_present[:, :, None] & b_present[:, None, :]
    mean, var, count = vector_mean_var(off.reshape(d, p * q, 3), both.reshape(d, p * q))
    return mean.reshape(p, q, 3), var.reshape(p, q), count.reshape(p, q)


def lowest_variance_pairs(
    var: jnp.ndarray, count: jnp.ndarray, allowed: jnp.ndarray, n: int, min_count: int
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """The n (i, j) pairs of lowest variance among allowed pairs seen in at least `min_count` demonstrations.

    Args:
      var: (P, Q) m²; count: (P, Q) int; allowed: (P, Q) bool; n: pairs wanted; min_count: demonstrations.

    Returns:
      i: (n,) int32, j: (n,) int32, ok: (n,) bool (ties: row-major order).
    """
    q = var.shape[1]
    ok_all = (allowed & (count >= min_count)).reshape(-1)
    flat, ok = top_n(-var.reshape(-1), ok_all, n)
    return (flat // q).astype(jnp.int32), (flat % q).astype(jnp.int32), ok
