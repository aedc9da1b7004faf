"""The bank likelihood in ASPECT order (impl "search+gather" of `atgjax.aspects.likelihood`): the accelerator's
form for large banks.

Same model and numerics as the other forms (ICRA'17 eqs. 1-8, see `atgjax.aspects.likelihood`). The observation
form (`likelihood_obs_order`) matches every observed feature against every stored feature of a slot (a Kz x Kx
masked reduction of 5 channels per slot). Here each stored feature j of a slot finds the observed feature with
the same tuple key (or none):

- matching (`match_search`): the observation's Kz keys are sorted once per call into a table of
  T = 2^ceil(log2(Kz+1)) entries (padded with INT32_MAX, so every search ends on a real entry); each stored key
  then runs a branch-free lower-bound search of log2(T) steps (6 gathers from a 64-entry table at Kz = 39),
  exact for any keys. Cost per slot: Kx * log2(T) gathers instead of Kz * Kx * 5 selects.
- everything else runs in aspect order with cheap gathers FROM the (tiny) observation:
  appearance over the union (eqs. 2-3) = sum over the stored features j of T(r^x_j, r^z_{m(j)} or 0)
  + sum over the observed features of T(0, r^z_i) - sum over matched j of T(0, r^z_{m(j)}) (the unmatched
  observed features counted by subtracting the matched ones from a per-observation constant);
  pose (eqs. 5-6) over the stored features' own pairs (j < k, both matched), from
  delta_j = xyz^z_{m(j)} - xyz^x_j (NaN when j is unmatched), summed over static (i < j) pair indices
  (`likelihood_terms.pair_sum_gather`).

Everything stays bank-last (stored arrays (Kx, ..., C)): no transpose of the bank; on a GPU every per-feature op
is a coalesced row over C and the reductions are over the major axes. `bank_log_likelihood` takes the matching
and the pair sum as arguments, so `atgjax._reference.likelihood_variants` composes its alternatives from it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.aspects.aspect import Descriptors
from atgjax.aspects.likelihood_terms import LikelihoodParams, common_terms, finish, gather, pair_sum_gather, t_appearance

_BIG = int(np.iinfo(np.int32).max)  # sorts after every valid key (< 2^30)


def _sorted_table(zk, valid_z):
    """(T,) sorted observed keys (invalid and padding = INT32_MAX) and (T,) int32 permutation into the
    padded observation (padding rows index Kz..T-1)."""
    kz = zk.shape[0]
    size = 1 << int(np.ceil(np.log2(kz + 1)))
    keys = jnp.concatenate([jnp.where(valid_z, zk, _BIG), jnp.full((size - kz,), _BIG, jnp.int32)])
    return jax.lax.sort((keys, jnp.arange(size, dtype=jnp.int32)), num_keys=1)


def _lower_bound(table, keys):
    """Branch-free lower bound: for each key the number of table entries < key ((T,) sorted, T a power
    of two whose last entry is INT32_MAX, so the result lies in [0, T-1])."""
    pos = jnp.zeros(keys.shape, jnp.int32)
    step = table.shape[0] // 2
    while step >= 1:
        probe = gather(table, pos + (step - 1))
        pos = jnp.where(probe < keys, pos + step, pos)
        step //= 2
    return pos


def match_search(zk, valid_z, xk):
    """For each stored feature, the observed feature with the same tuple, by a sorted-key search.

    Args: zk (Kz,) observed keys, valid_z (Kz,), xk (Kx, C) stored keys (-1 invalid).

    Returns (matched (Kx, C) bool, index (Kx, C) int32 into the table rows, perm (T,) int32 table row ->
    observed feature (>= Kz: padding)).
    """
    table, perm = _sorted_table(zk, valid_z)
    pos = _lower_bound(table, xk)
    matched = (gather(table, pos) == xk) & (xk >= 0)
    return matched, pos, perm


def bank_log_likelihood(z: Descriptors, x: Descriptors, p: LikelihoodParams, match=match_search,
                        pair_sum=pair_sum_gather):
    """log p(z|x) of one observation z against C bank-last aspects x, in aspect order; returns (C,).

    Args:
      z, x, p: as `likelihood_obs_order.bank_log_likelihood` (z unbatched, x with the bank axis last, Kz and
        Kx may differ, p a `LikelihoodParams`).
      match: (zk (Kz,), valid_z (Kz,), xk (Kx, C)) -> (matched (Kx, C), index (Kx, C) into the table rows,
        perm (T,) table row -> observed feature); default `match_search`.
      pair_sum: (delta (Kx, 3, C) NaN where unmatched, beta, log c_q) -> (C,) pose pair sum; default
        `likelihood_terms.pair_sum_gather`.
    """
    c = common_terms(z, x, p)
    xk = x.keys
    valid_x = xk >= 0

    matched, index, perm = match(c.zk, c.valid_z, xk)
    zero = jnp.zeros_like(c.zfeat[:, 0])
    t0_z = jnp.where(c.valid_z, t_appearance(zero, c.zfeat[:, 0], c.beta, c.floor), 0.0)  # (Kz,)
    extra = perm.shape[0] - c.zk.shape[0]
    table = jnp.concatenate([c.zfeat, t0_z[:, None]], axis=1)  # (Kz, 5): [r, x, y, z, T(0, r)]
    if extra:
        table = jnp.concatenate([table, jnp.zeros((extra, 5), c.dt)], axis=0)
    table = gather(table, perm)  # rows in table (search) order
    at = [gather(table[:, col], index) for col in range(5)]  # 5 x (Kx, C)

    # Appearance over the union (eqs. 2-3), see the module docstring.
    rz_m = jnp.where(matched, at[0], 0.0)
    t_x = (jnp.where(valid_x, t_appearance(x.feat[:, 0, :], rz_m, c.beta, c.floor), 0.0)
           - jnp.where(matched, at[4], 0.0))
    n_z = jnp.sum(c.valid_z)
    n_x = jnp.sum(valid_x, axis=0)
    n_m = jnp.sum(matched, axis=0)
    n_r = n_z + n_x - n_m
    sum_r = jnp.sum(t_x, axis=0) + jnp.sum(t0_z)

    # Pose over the stored features' pairs of matched tuples (eqs. 5-6).
    log_cq = jnp.log(p.c_q.astype(c.dt))
    delta = jnp.where(matched[:, None, :], jnp.stack(at[1:4], axis=1) - x.feat[:, 1:, :], jnp.nan)  # (Kx, 3, C)
    s_q = pair_sum(delta, c.beta, log_cq)
    return finish(z, x, p, c, sum_r, n_r, s_q, n_m)
