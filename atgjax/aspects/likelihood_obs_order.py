"""The bank likelihood in OBSERVATION order (impl "obs" of `atgjax.aspects.likelihood`): the accelerator's form
for small banks (capacity <= `likelihood.AUTO_SMALL_BANK`), and the form of `aspect_similarity` /
`similarity_matrix`.

Same model and numerics as the other forms (ICRA'17 eqs. 1-8, see `atgjax.aspects.likelihood`): for each
observed feature, the stored values of the feature with the same tuple are found by one masked reduction over
the (Kz x Kx) id-equality matrix of each slot, then the pose pairs run over static (i < j) pair indices of the
observed features (q never stored). The per-feature arrays are transposed slot-major first, so every per-slot
reduction is over a contiguous minor axis: on a GPU, row reductions that read each slot's data once from cache,
about seven kernels in all (fewer than the aspect-order form, which wins only from a few hundred slots).
"""

from __future__ import annotations

import jax.numpy as jnp

from atgjax.aspects.aspect import Descriptors
from atgjax.aspects.likelihood_terms import LikelihoodParams, common_terms, finish, pair_terms, static_pairs, t_appearance


def match(zk, valid_z, xk, xf):
    """Tuple matching with static shapes through the (Kz, Kx) id-equality matrix of each slot.

    Args (slot-major): zk (Kz,) observed keys, valid_z (Kz,), xk (C, Kx) slot keys, xf (C, 4, Kx) slot
    [r, x, y, z].

    Returns (matched (C, Kz) bool, x_at_z (C, 4, Kz): the aspect's [r, x, y, z] of the feature with the
    same tuple as observed feature i, 0 if none). Tuples are unique per aspect, so at most one term of
    each sum is non-zero (the sums are exact). ONE reduction over the minor Kx axis of five channels
    [1, r, x, y, z] (the first counts the match): on the GPU a row reduction whose (C, 5, Kz, Kx) input is
    never materialized; on the CPU it is materialized, hence the chunking in `likelihood`.
    """
    eq = (xk[:, None, :] == zk[None, :, None]) & valid_z[None, :, None]  # (C, Kz, Kx)
    ones = jnp.ones((xf.shape[0], 1, xf.shape[2]), xf.dtype)
    x5 = jnp.concatenate([ones, xf], axis=1)  # (C, 5, Kx)
    acc = jnp.sum(jnp.where(eq[:, None, :, :], x5[:, :, None, :], 0.0), axis=-1)  # (C, 5, Kz)
    return acc[:, 0, :] > 0.5, acc[:, 1:, :]


def pose_pair_sum(delta, beta, log_c):
    """sum over pairs i < j of matched tuples and the 3 coordinates of (|delta_j - delta_i| / c)^beta.

    delta: (C, 3, Kz) slot-major per-tuple xyz difference, NaN where the tuple is unmatched (so a pair with an
    unmatched member is NaN and masked with no extra loads); log_c = log c_q. Returns (C,).
    Exactly P = Kz(Kz-1)/2 pair terms; one row reduction per slot over a (3, P) input gathered with static
    pair indices (never materialized on the GPU).
    """
    n = delta.shape[-1]
    if n < 2:
        return jnp.zeros(delta.shape[0], delta.dtype)
    pi, pj = static_pairs(n)
    u = (jnp.take(delta, pi, axis=2, mode="clip", indices_are_sorted=True)
         - jnp.take(delta, pj, axis=2, mode="clip"))  # (C, 3, P)
    return jnp.sum(pair_terms(u, beta, log_c), axis=(1, 2))


def bank_log_likelihood(z: Descriptors, x: Descriptors, p: LikelihoodParams):
    """log p(z|x) of one observation z against C aspects x stored bank-last; returns (C,).

    Args:
      z: unbatched `Descriptors` (keys (Kz,), feat (Kz, 4), location (F,), force (3,), proprio (P, 3)).
      x: `Descriptors` with the bank axis LAST (keys (Kx, C), feat (Kx, 4, C), location (F, C),
        force (3, C), proprio (P, 3, C), ...). Kz and Kx may differ.
      p: `LikelihoodParams`.

    Written batched over C (not vmapped); the small location / force / proprio terms stay bank-last.
    """
    c = common_terms(z, x, p)
    # Slot-major ("bank-first") copies of the per-feature arrays: one transpose of the bank per call, ~2x its
    # size in memory traffic, far below the matching and pair arithmetic.
    xk = x.keys.T  # (C, Kx)
    xf = jnp.transpose(x.feat, (2, 1, 0))  # (C, 4, Kx)
    valid_x = xk >= 0

    matched, x_at_z = match(c.zk, c.valid_z, xk, xf)  # (C, Kz), (C, 4, Kz)
    n_z = jnp.sum(c.valid_z)
    n_x = jnp.sum(valid_x, axis=-1)
    n_m = jnp.sum(matched, axis=-1)

    # Appearance over the union (eqs. 2-3): every observed feature (a missing r^x counts as 0), plus the
    # aspect-only features = all aspect features minus the matched ones.
    rz = c.zfeat[:, 0][None, :]
    rx_m = x_at_z[:, 0, :]
    t_obs = t_appearance(rx_m, rz, c.beta, c.floor)
    t_x = t_appearance(xf[:, 0, :], 0.0, c.beta, c.floor)
    t_xm = t_appearance(rx_m, 0.0, c.beta, c.floor)
    n_r = n_z + n_x - n_m
    sum_r = (jnp.sum(jnp.where(c.valid_z[None, :], t_obs, 0.0) - jnp.where(matched, t_xm, 0.0), axis=-1)
             + jnp.sum(jnp.where(valid_x, t_x, 0.0), axis=-1))

    # Pose over pairs of matched tuples (eqs. 5-6): q^x - q^z over (i, j) equals delta_j - delta_i.
    log_cq = jnp.log(p.c_q.astype(c.dt))
    delta = jnp.where(matched[:, None, :], c.zfeat[:, 1:].T[None] - x_at_z[:, 1:, :], jnp.nan)  # (C, 3, Kz)
    s_q = pose_pair_sum(delta, c.beta, log_cq)
    return finish(z, x, p, c, sum_r, n_r, s_q, n_m)
