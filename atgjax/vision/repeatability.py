"""Feature repeatability across views: is a traced feature of view A traced again at the same object point in B?

The hierarchical features of ICRA'17 (paper 001 §III-A) are used by the ATG actions as landmarks: an a_VV
(paper 000 §III-B) moves the hand until features of the held tool reach goals placed relative to features of the
target, so a feature must (1) be traced again in a new view under the same identity, the filter tuple
(f5, f4, f3), and (2) land on the same point of the object. This module measures both on a pair of views of one
object whose rigid motion between the views is known (from the simulator):

    feature i of A (valid) is *re-found* at tolerance τ  ⇔  ∃ j valid in B with ids_B[j] = ids_A[i]
                                                            and ‖xyz_B[j] − (R xyz_A[i] + t)‖ ≤ τ

with (R, t) the object's motion A → B in the world frame and both points in their view's world frame (the
camera does not move in the studies, but any camera pose is fine: the points are world-frame). If a tuple occurs
more than once in B the nearest occurrence counts. "id found" drops the distance test (the tuple is traced in B
somewhere), so identity failures (not id found) and localisation failures (id found, too far) can be told apart;
the localisation error of an id-found feature is the distance above.

Pure functions of arrays; jit- and vmap-able (`match_features` is written for one pair: vmap it over pairs);
`summarize` pools any number of pairs. Fractions are counts over the valid features of A at each level; with no
valid feature at a level the fraction and the median error are 0 and the count says so (never NaN).
`random_features` is the chance reference: random pixels of the object with random filter tuples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.vision.features_types import HierarchicalFeatures

LEVELS = (5, 4, 3)  # the columns of every per-level array, then "all"
LEVEL_NAMES = ("conv5", "conv4", "conv3", "all")
DEFAULT_TOL_M = (0.005, 0.01)


@struct.dataclass
class FeatureMatches:
    """Per-feature outcome for the features of view A (any leading batch shape (..., K)).

    Attributes:
      valid_a: (..., K) bool the feature is valid in A (only these count).
      level: (..., K) int32 its level (5, 4 or 3).
      id_found: (..., K) bool valid in A and its tuple is a valid feature of B.
      error_m: (..., K) float32 metres, distance from A's point mapped through the motion to the nearest
        B point with the same tuple (0 where not id_found).
    """

    valid_a: jnp.ndarray
    level: jnp.ndarray
    id_found: jnp.ndarray
    error_m: jnp.ndarray


@struct.dataclass
class Repeatability:
    """Pooled repeatability over one or more view pairs. Columns: levels 5, 4, 3, then all levels.

    Attributes:
      tol_m: (T,) tolerances, metres.
      n_valid: (4,) int32 valid features of A.
      n_id_found: (4,) int32 of those, whose tuple is traced in B.
      n_refound: (T, 4) int32 of those, within tol_m[t] of the mapped point.
      id_found_fraction: (4,) n_id_found / n_valid (0 when n_valid is 0).
      refound_fraction: (T, 4) n_refound / n_valid (0 when n_valid is 0).
      median_error_m: (4,) median localisation error of the id-found features, metres (0 when none).
    """

    tol_m: jnp.ndarray
    n_valid: jnp.ndarray
    n_id_found: jnp.ndarray
    n_refound: jnp.ndarray
    id_found_fraction: jnp.ndarray
    refound_fraction: jnp.ndarray
    median_error_m: jnp.ndarray


def rigid_motion(motion) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(R (3, 3), t (3,)) of a rigid motion given as a 4×4 homogeneous matrix or as a pair (R, t).

    Raises:
      ValueError: `motion` is neither a (4, 4) array nor a (R (3, 3), t (3,)) pair.
    """
    if isinstance(motion, (tuple, list)):
        if len(motion) != 2:
            raise ValueError(f"motion: expected a (4, 4) matrix or a pair (R, t), got a sequence of {len(motion)}")
        rot, trans = jnp.asarray(motion[0], jnp.float32), jnp.asarray(motion[1], jnp.float32)
    else:
        mat = jnp.asarray(motion, jnp.float32)
        if mat.shape != (4, 4):
            raise ValueError(f"motion: expected a (4, 4) homogeneous matrix, got shape {tuple(mat.shape)}")
        rot, trans = mat[:3, :3], mat[:3, 3]
    if rot.shape != (3, 3) or trans.shape != (3,):
        raise ValueError(f"motion: expected R (3, 3) and t (3,), got {tuple(rot.shape)} and {tuple(trans.shape)}")
    return rot, trans


def motion_between(pos_a, rot_a, pos_b, rot_b) -> jnp.ndarray:
    """4×4 world-frame motion of a rigid body from pose A to pose B: T = T_B T_A⁻¹, so p_B = T p_A.

    Args:
      pos_a, pos_b: (3,) body position in the world, metres; rot_a, rot_b: (3, 3) body-to-world rotation.
    """
    rot = jnp.asarray(rot_b, jnp.float32) @ jnp.asarray(rot_a, jnp.float32).T
    trans = jnp.asarray(pos_b, jnp.float32) - rot @ jnp.asarray(pos_a, jnp.float32)
    top = jnp.concatenate([rot, trans[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], jnp.float32)], axis=0)


def match_features(ids_a, level_a, xyz_a, valid_a, ids_b, xyz_b, valid_b, motion) -> FeatureMatches:
    """Match the features of view A to those of view B of the same object (one pair; vmap for many).

    Args:
      ids_a: (K, 3) int32 tuples (f5, f4, f3) of A, -1 below a feature's level; level_a: (K,) int32 (5, 4, 3).
      xyz_a: (K, 3) A's feature points in A's world frame, metres; valid_a: (K,) bool.
      ids_b: (L, 3), xyz_b: (L, 3) (B's world frame), valid_b: (L,) the same for B (L may differ from K).
      motion: the object's rigid motion A → B in the world frame: (4, 4) or (R (3, 3), t (3,)).

    Returns:
      `FeatureMatches` of A's K features.
    """
    rot, trans = rigid_motion(motion)
    mapped = jnp.asarray(xyz_a, jnp.float32) @ rot.T + trans[None, :]  # A's points where B should see them
    same = jnp.all(jnp.asarray(ids_a)[:, None, :] == jnp.asarray(ids_b)[None, :, :], axis=-1)  # (K, L)
    same = same & jnp.asarray(valid_a, bool)[:, None] & jnp.asarray(valid_b, bool)[None, :]
    dist = jnp.linalg.norm(mapped[:, None, :] - jnp.asarray(xyz_b, jnp.float32)[None, :, :], axis=-1)
    nearest = jnp.min(jnp.where(same, dist, jnp.inf), axis=1)
    id_found = jnp.any(same, axis=1)
    return FeatureMatches(valid_a=jnp.asarray(valid_a, bool), level=jnp.asarray(level_a, jnp.int32),
                          id_found=id_found, error_m=jnp.where(id_found, nearest, 0.0).astype(jnp.float32))


def match_hierarchical(feats_a: HierarchicalFeatures, xyz_a_world, feats_b: HierarchicalFeatures, xyz_b_world,
                       motion) -> FeatureMatches:
    """`match_features` on two `HierarchicalFeatures` with their points already in the world frame
    (`feats.xyz` is camera-frame: map it with `atgjax.geometry.se3.camera_to_world` first)."""
    return match_features(feats_a.ids, feats_a.level, xyz_a_world, feats_a.valid, feats_b.ids, xyz_b_world,
                          feats_b.valid, motion)


def _masked_median(values, mask):
    """Median of values[mask] (flat arrays), 0 when mask is empty; jit-able (sort with +inf for the rest)."""
    n = jnp.sum(mask)
    s = jnp.sort(jnp.where(mask, values, jnp.inf))
    lo, hi = s[jnp.maximum((n - 1) // 2, 0)], s[jnp.maximum(n // 2, 0)]
    return jnp.where(n > 0, 0.5 * (lo + hi), 0.0)  # n = 0: lo = hi = inf, replaced


def summarize(matches: FeatureMatches, tol_m=DEFAULT_TOL_M) -> Repeatability:
    """Pool `FeatureMatches` of any batch shape (e.g. (P, K) for P pairs) into per-level counts and fractions.

    Args:
      matches: `FeatureMatches` (..., K).
      tol_m: tolerances, metres (a sequence or (T,) array).
    """
    tol = jnp.atleast_1d(jnp.asarray(tol_m, jnp.float32))
    valid = matches.valid_a.reshape(-1)
    level = matches.level.reshape(-1)
    found = matches.id_found.reshape(-1) & valid
    err = matches.error_m.reshape(-1)
    cols = jnp.stack([level == lv for lv in LEVELS] + [jnp.ones_like(valid)], axis=0) & valid[None, :]  # (4, N)
    n_valid = jnp.sum(cols, axis=1).astype(jnp.int32)
    n_id = jnp.sum(cols & found[None, :], axis=1).astype(jnp.int32)
    within = found[None, :] & (err[None, :] <= tol[:, None])  # (T, N)
    n_ref = jnp.sum(within[:, None, :] & cols[None, :, :], axis=2).astype(jnp.int32)  # (T, 4)
    denom = jnp.maximum(n_valid, 1).astype(jnp.float32)
    median = jnp.stack([_masked_median(err, c & found) for c in cols])
    return Repeatability(tol_m=tol, n_valid=n_valid, n_id_found=n_id, n_refound=n_ref,
                         id_found_fraction=n_id / denom, refound_fraction=n_ref / denom[None, :],
                         median_error_m=median.astype(jnp.float32))


def repeatability(feats_a: HierarchicalFeatures, xyz_a_world, feats_b: HierarchicalFeatures, xyz_b_world, motion,
                  tol_m=DEFAULT_TOL_M) -> Repeatability:
    """Repeatability of one view pair: `match_hierarchical` then `summarize` (see the module docstring).

    Args:
      feats_a, feats_b: traced features of views A and B (`atgjax.vision.hierarchical_features`).
      xyz_a_world, xyz_b_world: (K, 3) their points in the world frame, metres.
      motion: the object's rigid motion A → B, world frame: (4, 4) or (R, t).
      tol_m: tolerances, metres (default 5 mm and 10 mm).
    """
    return summarize(match_hierarchical(feats_a, xyz_a_world, feats_b, xyz_b_world, motion), tol_m)


def as_dict(rep: Repeatability) -> dict:
    """Host-side plain dict of a `Repeatability` (JSON-ready): per tolerance "refound_<mm>mm" and the rest, each
    {"conv5", "conv4", "conv3", "all"}; median errors in millimetres (None where no feature was id-found)."""
    def cols(x, fmt=float):
        return {name: fmt(v) for name, v in zip(LEVEL_NAMES, np.asarray(x).tolist())}

    out = {"n_valid": cols(rep.n_valid, int), "n_id_found": cols(rep.n_id_found, int),
           "id_found": cols(rep.id_found_fraction)}
    for t, tol in enumerate(np.asarray(rep.tol_m).tolist()):
        key = f"{tol * 1e3:g}mm"
        out[f"refound_{key}"] = cols(np.asarray(rep.refound_fraction)[t])
        out[f"n_refound_{key}"] = cols(np.asarray(rep.n_refound)[t], int)
    med = np.asarray(rep.median_error_m) * 1e3
    out["median_error_mm"] = {name: (float(m) if n > 0 else None)
                              for name, m, n in zip(LEVEL_NAMES, med.tolist(), np.asarray(rep.n_id_found).tolist())}
    return out


def random_features(key: jax.Array, point_mask, points_cam, n_per_layer=(3, 3, 3),
                    n_channels=(256, 384, 384)) -> HierarchicalFeatures:
    """The chance reference: features of the same tree shape as `hierarchical_features` with uniformly random
    filter ids (conv5, conv4, conv3 channel counts `n_channels`) at uniformly random pixels of `point_mask`.

    Args:
      key: PRNG key.
      point_mask: (H, W) bool pixels the features may sit on (the object, valid depth).
      points_cam: (H, W, 3) camera-frame points of the image, metres (`atgjax.geometry.depth_to_points`).
      n_per_layer: (N5, N4, N3) static; n_channels: (C5, C4, C3) static.

    Returns:
      `HierarchicalFeatures` with K = N5 + N5·N4 + N5·N4·N3 slots in the tree's breadth-first order, response 1,
      valid where the mask has a pixel.
    """
    n5, n4, n3 = (int(n) for n in n_per_layer)
    k5, k4, k3, kp = jax.random.split(key, 4)
    f5 = jax.random.randint(k5, (n5,), 0, n_channels[0])
    f4 = jax.random.randint(k4, (n5, n4), 0, n_channels[1])
    f3 = jax.random.randint(k3, (n5, n4, n3), 0, n_channels[2])
    neg = lambda x: -jnp.ones_like(x)  # noqa: E731
    ids = [jnp.stack([f5, neg(f5), neg(f5)], -1)]
    levels = [jnp.full((n5,), 5, jnp.int32)]
    if n4 > 0:
        p5 = jnp.broadcast_to(f5[:, None], (n5, n4)).reshape(-1)
        ids.append(jnp.stack([p5, f4.reshape(-1), neg(p5)], -1))
        levels.append(jnp.full((n5 * n4,), 4, jnp.int32))
        if n3 > 0:
            q5 = jnp.broadcast_to(f5[:, None, None], (n5, n4, n3)).reshape(-1)
            q4 = jnp.broadcast_to(f4[:, :, None], (n5, n4, n3)).reshape(-1)
            ids.append(jnp.stack([q5, q4, f3.reshape(-1)], -1))
            levels.append(jnp.full((n5 * n4 * n3,), 3, jnp.int32))
    ids = jnp.concatenate(ids).astype(jnp.int32)
    level = jnp.concatenate(levels)
    uv, xyz, valid = random_pixels(kp, point_mask, points_cam, ids.shape[0])
    return HierarchicalFeatures(ids=ids, level=level, response=jnp.ones((ids.shape[0],), jnp.float32), uv=uv, xyz=xyz,
                                valid=valid)


def random_pixels(key: jax.Array, point_mask, points_cam, n: int):
    """n uniformly random pixels of `point_mask` (H, W): uv (n, 2) pixel centres (u right, v down), their
    camera-frame points (n, 3) from `points_cam` (H, W, 3), and valid (n,) (False everywhere if the mask is empty)."""
    h, w = point_mask.shape
    flat = jnp.asarray(point_mask, bool).reshape(-1)
    logits = jnp.where(flat, 0.0, -jnp.inf)
    idx = jax.random.categorical(key, jnp.where(jnp.any(flat), logits, 0.0), shape=(int(n),))
    uv = jnp.stack([(idx % w).astype(jnp.float32) + 0.5, (idx // w).astype(jnp.float32) + 0.5], -1)
    xyz = jnp.asarray(points_cam, jnp.float32).reshape(-1, 3)[idx]
    valid = jnp.broadcast_to(jnp.any(flat), (int(n),))
    return jnp.where(valid[:, None], uv, 0.0), jnp.where(valid[:, None], xyz, 0.0), valid


__all__ = ["DEFAULT_TOL_M", "FeatureMatches", "LEVELS", "LEVEL_NAMES", "Repeatability", "as_dict", "match_features",
           "match_hierarchical", "motion_between", "random_features", "random_pixels", "repeatability",
           "rigid_motion", "summarize"]
