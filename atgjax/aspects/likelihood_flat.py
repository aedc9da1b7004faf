"""The bank likelihood laid out for XLA's CPU backend (impl "flat" of `atgjax.aspects.likelihood`, the CPU's form).

Same model and numerics as the other forms (ICRA'17 eqs. 1-8, see `atgjax.aspects.likelihood`) and the same
aspect-order evaluation as `likelihood_aspect_order` (each stored feature looks up its observed twin, everything
bank-last, no transpose of the bank); only the layout of the work differs, chosen from profiles of the
31-slot x 39-feature case on a 2-core Xeon (jax 0.10):

- Tuple matching: each stored key compared with the observed keys in turn, in elementwise kernels over
  (Kx, C) inside a short loop (`match_flat`), never a (Kz, Kx, C) grid: a compare-all reduction over the
  middle axis materializes that grid and reduces it in two passes.
- Pose (eqs. 5-6): the per-feature differences delta_j = xyz^z_{m(j)} - xyz^x_j (NaN when j is
  unmatched) as one (Kx, 3C) array (column k * C + s = coordinate k of slot s), materialized once, so
  the static pair gather reads a plain buffer row by row. (Written bank-last as (Kx, 3, C), XLA fuses the
  differences, the pair gather and the power into one kernel that recomputes the differences for each
  of the 3 C Kx (Kx-1) / 2 pair values: about 2/3 of its time at 31 slots.)
- Compaction: the matched rows of every slot are scattered to the front (in feature order, NaN below),
  and the pair sum runs over the first b rows only, b = the smallest of `COMPACT_SIZES` >= the most
  matched features of any slot of the bank (or CPU chunk), picked at run time by `lax.switch` (dense over
  all Kx rows above the largest). Only pairs of matched features ever count, so the terms are the same; a
  stored aspect typically shares a few tuples with the observation (the benchmark: at most 9 of 39 in 31
  slots), which cuts the transcendentals, the bulk of the work, by up to (Kx / b)^2. Under `vmap` the size
  is taken over the whole batch (`_bucket`), so the switch stays a conditional. `sizes=()` is the dense
  form (every Kx (Kx - 1) / 2 pair; a reference in `atgjax._reference.likelihood_variants`).
- The pair term (|d| / c)^beta is `_pair_pow`: exp(beta * (log a - log c)) with a = |d| (0 for NaN):
  log 0 = -inf gives exactly 0 for beta > 0 without a select after the exponential (which on this
  backend nearly doubles the cost of the kernel); its custom JVP keeps every gradient finite (zero at
  a = 0), as `likelihood_terms.pow_beta` does. (beta <= 0 is no GGD: log Z is NaN there in every form.)
- Appearance (eqs. 2-3) as in `likelihood_aspect_order`; location / force / proprioception from
  `likelihood_terms`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.aspects.aspect import Descriptors
from atgjax.aspects.likelihood_terms import LikelihoodParams, common_terms, finish, gather, t_appearance


@jax.custom_jvp
def _pair_pow(d, beta, log_c):
    """(|d| / c)^beta elementwise for beta > 0, 0 where d = 0 or d is NaN (an unmatched member); log_c = log c."""
    a = jnp.where(d == d, jnp.abs(d), 0.0)
    return jnp.exp(beta * (jnp.log(a) - log_c))  # log 0 = -inf -> exp(-inf) = 0 exactly (beta > 0)


@_pair_pow.defjvp
def _pair_pow_jvp(primals, tangents):
    d, beta, log_c = primals
    dd, dbeta, dlog_c = tangents
    d0 = jnp.where(d == d, d, 0.0)
    a = jnp.abs(d0)
    pos = a > 0
    t = jnp.exp(beta * (jnp.log(a) - log_c))
    log_ratio = jnp.log(jnp.where(pos, a, 1.0)) - log_c
    # d t / d d = beta t / d (sign included); d t / d beta = t log(a / c); d t / d log c = -beta t (t = 0 at a = 0)
    tangent = (jnp.where(pos, beta * t / jnp.where(pos, d0, 1.0), 0.0) * dd
               + jnp.where(pos, t * log_ratio, 0.0) * dbeta - beta * t * dlog_c)
    return t, tangent


# XLA:CPU splits a reduction over more than 32 elements into a reduce-window and a reduce (two kernels),
# materializing the reduce-window's input. Short per-slot sums over 32 < K <= UNROLL_MAX features are
# written as unrolled row adds instead, fused into their consumers.
SPLIT_REDUCE = 32
UNROLL_MAX = 64


def _sum_rows(a):
    """Sum over axis 0 of a numeric (not bool) array; unrolled row adds for 32 < K <= `UNROLL_MAX`, fused
    into the consumer (cheap per output element; use where the result is small)."""
    k = a.shape[0]
    if k <= SPLIT_REDUCE or k > UNROLL_MAX:
        return jnp.sum(a, axis=0)
    out = a[0]
    for i in range(1, k):
        out = out + a[i]
    return out


MATCH_BLOCK = 16  # observed keys compared per iteration of the matching loop


def match_flat(zk, valid_z, xk):
    """For each stored feature, the index of the observed feature with the same tuple, -1 if none.

    Args: zk (Kz,) observed keys, valid_z (Kz,), xk (Kx, C) stored keys (-1 invalid). Returns (Kx, C)
    int32. Valid tuples are unique per aspect (checked at the host boundary), so at most one observed
    feature matches (with duplicates the last one would win: the index stays in bounds regardless).

    A loop over blocks of `MATCH_BLOCK` observed keys, each iteration one elementwise kernel over (Kx, C)
    (compare, select, unrolled over the block). The loop carry is materialized once: the same chain
    written without the loop is fused into, and recomputed by, every consumer of the index. (A max over
    the observed axis instead, in blocks of 32, is a reduction over the major axis that XLA:CPU does not
    vectorize: the 31-slot likelihood took about 170 us instead of 120 us, median, loaded 2-core host.)
    """
    kz = zk.shape[0]
    n_it = -(-kz // MATCH_BLOCK)
    zm = jnp.where(valid_z, zk, -2)  # an invalid observed feature matches nothing (stored invalid = -1)
    zm = jnp.concatenate([zm, jnp.full((n_it * MATCH_BLOCK - kz,), -2, zm.dtype)])

    def body(it, idx):
        base = it * MATCH_BLOCK
        block = jax.lax.dynamic_slice_in_dim(zm, base, MATCH_BLOCK)
        for i in range(MATCH_BLOCK):
            idx = jnp.where(xk == block[i], base + i, idx)
        return idx

    return jax.lax.fori_loop(0, n_it, body, jnp.full(xk.shape, -1, jnp.int32))


def _dense_pair_sum(f, beta, log_c):
    """sum over row pairs j < k of (|f_k - f_j| / c)^beta per column: f (K, M), NaN rows (unmatched
    features) contribute 0 -> (M,)."""
    k = f.shape[0]
    if k < 2:
        return jnp.zeros(f.shape[1:], f.dtype)
    i, j = np.triu_indices(k, 1)
    u = jnp.take(f, j.astype(np.int32), axis=0, mode="clip") - jnp.take(f, i.astype(np.int32), axis=0, mode="clip")
    return jnp.sum(_pair_pow(u, beta, log_c), axis=0)


# Compacted pose pair sums (module docstring): b (b - 1) / 2 row pairs instead of K (K - 1) / 2 when no
# slot has more than b matched features; sizes >= K are dropped (dense).
COMPACT_SIZES = (4, 8, 12, 16, 24, 32)


def pose_pair_sum(f, matched, n_m, beta, log_c, sizes=COMPACT_SIZES):
    """sum over pairs j < k of features matched in the same slot, 3 coordinates, of (|delta_k - delta_j| / c)^beta.

    Args:
      f: (K, 3C) per-feature differences delta, column k * C + s = coordinate k of slot s, NaN where the
        feature is unmatched in that slot.
      matched: (K, C) bool; n_m: (C,) int, its column sums.
      sizes: compaction sizes (`COMPACT_SIZES`; () = always dense).

    Returns (3C,) (the per-coordinate sums; add the three C-blocks for the per-slot sum).
    """
    k, m = f.shape
    c = matched.shape[1]
    sizes = sorted({int(b) for b in sizes if 2 <= b < k})
    if not sizes:
        return _dense_pair_sum(f, beta, log_c)
    # Compaction: the matched rows of slot s, in feature order, to rows 0..n_m[s]-1 (NaN below), by a
    # scatter of each matched row j to its rank (matched features of s before j). Its output is the
    # operand of the `lax.switch` (materialized once); each branch reads its first b rows.
    upto = jnp.dot(jnp.asarray(np.tril(np.ones((k, k))), f.dtype), matched.astype(f.dtype),
                   precision=jax.lax.Precision.HIGHEST)  # (K, C) matched rows among 0..j: exact (< 2^24)
    reps = m // c
    dest = jnp.where(matched, upto.astype(jnp.int32) - 1, k)  # (K, C); k: out of range, dropped
    cols = jnp.arange(m, dtype=jnp.int32)[None, :]
    rows = jnp.full((k, m), jnp.nan, f.dtype).at[jnp.tile(dest, (1, reps)), jnp.broadcast_to(cols, (k, m))].set(
        f, mode="drop", unique_indices=True)

    branches = [lambda r, b=b: _dense_pair_sum(r[:b], beta, log_c) for b in sizes] + [
        lambda r: _dense_pair_sum(r, beta, log_c)]
    return jax.lax.switch(_bucket(jnp.max(n_m), tuple(sizes)), branches, rows)


def _bucket(most, sizes):
    """Index of the first of `sizes` >= most (len(sizes) if none): the `lax.switch` branch.

    Under `vmap` the index is taken for the largest count in the whole batch and left unbatched, so the
    switch stays a conditional (a batched index would run every branch and select); a larger size gives
    the same sums (its extra rows are NaN padding)."""
    sizes_arr = np.asarray(sizes, np.int32)  # a NumPy constant: custom_vmap must not close over tracers

    @jax.custom_batching.custom_vmap
    def index(m):
        return jnp.sum((sizes_arr < m).astype(jnp.int32))

    @index.def_vmap
    def _index_batched(axis_size, in_batched, m):
        return index(jnp.max(m) if in_batched[0] else m), False

    return index(most)


def bank_log_likelihood(z: Descriptors, x: Descriptors, p: LikelihoodParams, sizes=COMPACT_SIZES):
    """log p(z|x) of one observation z against C bank-last aspects x; returns (C,).

    Args / Returns: as `likelihood_obs_order.bank_log_likelihood` (z unbatched, x with the bank axis last, Kz
    and Kx may differ, p a `LikelihoodParams`); `sizes`: the compaction sizes of `pose_pair_sum` (() = dense).
    """
    c = common_terms(z, x, p)
    xk = x.keys
    n_slots = xk.shape[1]
    valid_x = xk >= 0

    idx = match_flat(c.zk, c.valid_z, xk)
    matched = idx >= 0
    index = jnp.maximum(idx, 0)

    # Appearance over the union (eqs. 2-3): stored features (a missing r^z counts 0), plus the observed
    # ones, minus the observed ones counted through a match (see `likelihood_aspect_order`).
    zfeat = c.zfeat
    t0_z = jnp.where(c.valid_z, t_appearance(jnp.zeros_like(zfeat[:, 0]), zfeat[:, 0], c.beta, c.floor), 0.0)  # (Kz,)
    rz_m = jnp.where(matched, gather(zfeat[:, 0], index), 0.0)
    t_x = (jnp.where(valid_x, t_appearance(x.feat[:, 0, :], rz_m, c.beta, c.floor), 0.0)
           - jnp.where(matched, gather(t0_z, index), 0.0))
    n_z = jnp.sum(c.valid_z)
    n_x = _sum_rows(valid_x.astype(jnp.int32))
    n_m = _sum_rows(matched.astype(jnp.int32))
    n_r = n_z + n_x - n_m
    sum_r = _sum_rows(t_x) + jnp.sum(t0_z)

    # Pose over the stored features' pairs of matched tuples (eqs. 5-6), flat (Kx, 3C) layout.
    log_cq = jnp.log(p.c_q.astype(c.dt))
    f = jnp.concatenate([jnp.where(matched, gather(zfeat[:, 1 + k], index) - x.feat[:, 1 + k, :], jnp.nan)
                         for k in range(3)], axis=1)  # (Kx, 3C)
    s3 = pose_pair_sum(f, matched, n_m, c.beta, log_cq, sizes)  # (3C,)
    s_q = s3[:n_slots] + s3[n_slots:2 * n_slots] + s3[2 * n_slots:]
    return finish(z, x, p, c, sum_r, n_r, s_q, n_m)
