"""The pieces every form of the bank likelihood shares (ICRA'17 §III-B, eqs. 1-8; see `atgjax.aspects.likelihood`).

A form (`likelihood_obs_order`, `likelihood_aspect_order`, `likelihood_flat`, and the alternatives in
`atgjax._reference.likelihood_variants`) evaluates log p(z|x) of one observation z against C aspects x stored
bank-last. The forms differ only in how they match tuples and sum the pose pairs; they all build on:

- the GGD (eq. 4): `ggd_log_partition`, `ggd_logpdf`, `pow_beta`, the constants `LikelihoodParams`;
- `common_terms`: beta, log Z-unit = log Z(alpha, beta) - log alpha, the alpha floor, the observed keys and
  [r, x, y, z] in the bank's dtype, the empty-set score (`Common`);
- `t_appearance` T(r^x, r^z), the per-value appearance log-density without its constant (eqs. 2-4);
- `pair_sum_gather`: the pose pair sum over static (i < j) pair indices of a bank-last (K, 3, C) delta;
- `finish`: the means of the appearance and pose sums (eqs. 3, 6) plus `context_terms` (location eqs. 7-8,
  force, proprioception), which no form evaluates differently;
- `gather`: an in-bounds gather without clamping.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.scipy.special import gammaln

from atgjax.aspects.aspect import Descriptors

_LOG2 = float(np.log(2.0))


@struct.dataclass
class LikelihoodParams:
    """The likelihood's constants as arrays (differentiable, e.g. fitted with optax).

    Attributes (all () float):
      beta: GGD shape, 0.1 (ICRA'17 §III-B).
      c_q: pose scale alpha, metres, 0.1 (eq. 6).
      c_l: location scale alpha, metres, 0.1 (= c_q, eq. 8).
      c_f: force scale alpha, newtons, 1.0 (our choice).
      c_p: proprioception scale alpha, metres, 0.1 (our choice).
      alpha_floor: lower bound of the appearance alpha = r^x + r^z, 1e-6 (response units).
      empty_mismatch: an empty pose / location / force / proprioception set scores
        log GGD(empty_mismatch * alpha; alpha, beta), in units of that term's alpha; 10 (see the
        `atgjax.aspects.likelihood` docstring for why not log 1 = 0).
    """

    beta: jnp.ndarray
    c_q: jnp.ndarray
    c_l: jnp.ndarray
    c_f: jnp.ndarray
    c_p: jnp.ndarray
    alpha_floor: jnp.ndarray
    empty_mismatch: jnp.ndarray

    @classmethod
    def default(cls, beta=0.1, c_q=0.1, c_l=0.1, c_f=1.0, c_p=0.1, alpha_floor=1e-6,
                empty_mismatch=10.0) -> "LikelihoodParams":
        """The paper's defaults (overridable); every field becomes a () float array."""
        f = lambda v: jnp.asarray(v, jnp.result_type(float))  # noqa: E731
        return cls(beta=f(beta), c_q=f(c_q), c_l=f(c_l), c_f=f(c_f), c_p=f(c_p), alpha_floor=f(alpha_floor),
                   empty_mismatch=f(empty_mismatch))


def ggd_log_partition(alpha, beta):
    """log Z(alpha, beta) = log(2 alpha Gamma(1/beta) / beta) (ICRA'17 eq. 4)."""
    return _LOG2 + jnp.log(alpha) + gammaln(1.0 / beta) - jnp.log(beta)


def pow_beta(a, beta):
    """a^beta for a >= 0 with 0^beta = 0 and finite gradients everywhere (zero gradient at a = 0)."""
    pos = a > 0
    return jnp.where(pos, jnp.exp(beta * jnp.log(jnp.where(pos, a, 1.0))), 0.0)


def ggd_logpdf(y, alpha, beta):
    """log GGD(y; mu=0, alpha, beta) = -(|y|/alpha)^beta - log Z(alpha, beta) (ICRA'17 eq. 4)."""
    return -pow_beta(jnp.abs(y) / alpha, beta) - ggd_log_partition(alpha, beta)


class Common(NamedTuple):
    """What every form needs first, for one observation z against a bank-last x (`common_terms`).

    Attributes: dt (the bank's float dtype); beta (); log_z_unit () = log Z(alpha, beta) - log alpha;
    floor () the appearance alpha floor; zk (Kz,) observed keys; valid_z (Kz,) bool; zfeat (Kz, 4) observed
    [r, x, y, z] in dt; empty_unit () = the empty-set score minus -log alpha (eq. 4 at y = empty_mismatch alpha).
    """

    dt: object
    beta: jnp.ndarray
    log_z_unit: jnp.ndarray
    floor: jnp.ndarray
    zk: jnp.ndarray
    valid_z: jnp.ndarray
    zfeat: jnp.ndarray
    empty_unit: jnp.ndarray


def common_terms(z: Descriptors, x: Descriptors, p: LikelihoodParams) -> Common:
    """`Common` of an unbatched observation z against bank-last slots x, in x's dtype."""
    dt = x.feat.dtype
    beta = p.beta.astype(dt)
    log_z_unit = _LOG2 + gammaln(1.0 / beta) - jnp.log(beta)
    empty_unit = -pow_beta(p.empty_mismatch.astype(dt), beta) - log_z_unit
    return Common(dt, beta, log_z_unit, p.alpha_floor.astype(dt), z.keys, z.keys >= 0, z.feat.astype(dt), empty_unit)


def mean_or_zero(total, n, empty=0.0):
    """Mean of log terms; an empty set contributes `empty` (default log 1 = 0)."""
    return jnp.where(n > 0, total / jnp.maximum(n, 1), empty)


def t_appearance(rx, rz, beta, floor):
    """T(r^x, r^z) = -(|r^x - r^z| / alpha)^beta - log alpha, alpha = max(r^x + r^z, floor) (eqs. 2-4,
    without the constant log Z-unit)."""
    alpha = jnp.maximum(rx + rz, floor)
    return -pow_beta(jnp.abs(rx - rz) / alpha, beta) - jnp.log(alpha)


def gather(table, index):
    """table[index] for indices known to lie in [0, len(table)) (no clamping or negative wrap)."""
    try:
        return table.at[index].get(mode="promise_in_bounds", wrap_negative_indices=False)
    except TypeError:  # a jax without `wrap_negative_indices`: the wrap is a select, still correct
        return table.at[index].get(mode="promise_in_bounds")


def pair_terms(d, beta, log_c):
    """(|d| / c)^beta elementwise, NaN lanes (an unmatched member) and d = 0 contributing 0, gradient-safe
    (the NaN lanes are replaced by 0 before abs, so no NaN reaches a gradient); log_c = log c."""
    a = jnp.abs(jnp.where(d == d, d, 0.0))
    pos = a > 0
    return jnp.where(pos, jnp.exp(beta * (jnp.log(jnp.where(pos, a, 1.0)) - log_c)), 0.0)


def static_pairs(n: int):
    """Static (P,) int32 index arrays (i, j), i < j, of the P = n (n-1) / 2 unordered pairs of n features."""
    i, j = np.triu_indices(n, 1)
    return i.astype(np.int32), j.astype(np.int32)


def pair_sum_gather(delta, beta, log_c):
    """sum over pairs i < j of features and over axis 1 of (|delta_j - delta_i| / c)^beta (eqs. 5-6).

    delta: (K, D, M) bank-last per-feature differences (D = 3 coordinates, M = C slots), NaN where the feature
    is unmatched (a pair with an unmatched member is then NaN and contributes 0 with no extra loads);
    log_c = log c_q. The pairs are gathered on the major axis with static (i < j) indices. Returns (M,).
    """
    n = delta.shape[0]
    if n < 2:
        return jnp.zeros(delta.shape[-1], delta.dtype)
    pi, pj = static_pairs(n)
    u = (jnp.take(delta, pi, axis=0, mode="clip", indices_are_sorted=True)
         - jnp.take(delta, pj, axis=0, mode="clip"))  # (P, D, M)
    return jnp.sum(pair_terms(u, beta, log_c), axis=(0, 1))


def context_terms(z: Descriptors, x: Descriptors, p: LikelihoodParams, c: Common):
    """log p(l^z|l^x) + log p(force) + log p(proprio) of one observation against C bank-last slots -> (C,).

    The location (eqs. 7-8), force and proprioception terms (see the `atgjax.aspects.likelihood` docstring).
    """
    dt, beta, log_z_unit, empty_unit = x.feat.dtype, c.beta, c.log_z_unit, c.empty_unit
    # Location over robot frames valid on both sides (eqs. 7-8).
    lv = z.location_valid[:, None] & x.location_valid
    c_l = p.c_l.astype(dt)
    dl = jnp.abs(x.location - z.location.astype(dt)[:, None]) / c_l
    s_l = jnp.sum(jnp.where(lv, pow_beta(dl, beta), 0.0), axis=0)
    n_l = jnp.sum(lv, axis=0)
    any_frames = jnp.any(z.location_valid[:, None] | x.location_valid, axis=0)
    log_l = mean_or_zero(-s_l - n_l * (log_z_unit + jnp.log(c_l)), n_l,
                         jnp.where(any_frames, empty_unit - jnp.log(c_l), 0.0))

    # Force (3 values) and proprioception (3 per frame), same GGD model, own scales.
    fv = z.force_valid & x.force_valid
    c_f = p.c_f.astype(dt)
    s_f = jnp.sum(pow_beta(jnp.abs(x.force - z.force.astype(dt)[:, None]) / c_f, beta), axis=0)
    any_force = z.force_valid | x.force_valid  # neither side sensed force: no evidence, 0 for every slot
    log_f = jnp.where(fv, -s_f / 3.0 - (log_z_unit + jnp.log(c_f)),
                      jnp.where(any_force, empty_unit - jnp.log(c_f), 0.0))

    pv = z.proprio_valid[:, None] & x.proprio_valid
    c_p = p.c_p.astype(dt)
    dp = jnp.abs(x.proprio - z.proprio.astype(dt)[:, :, None]) / c_p
    s_p = jnp.sum(jnp.where(pv[:, None, :], pow_beta(dp, beta), 0.0), axis=(0, 1))
    n_p = 3 * jnp.sum(pv, axis=0)
    any_proprio = jnp.any(z.proprio_valid[:, None] | x.proprio_valid, axis=0)
    log_p = mean_or_zero(-s_p - n_p * (log_z_unit + jnp.log(c_p)), n_p,
                         jnp.where(any_proprio, empty_unit - jnp.log(c_p), 0.0))

    return log_l + log_f + log_p


def finish(z: Descriptors, x: Descriptors, p: LikelihoodParams, c: Common, sum_r, n_r, s_q, n_m):
    """log p(z|x) (C,) from a form's appearance and pose sums, plus the context terms.

    Args:
      sum_r: (C,) sum of T over the union of tuples (eqs. 2-3), without the n_r log Z-unit constants.
      n_r: (C,) int, size of the union.
      s_q: (C,) sum of (|q^x - q^z| / c_q)^beta over the pairs of matched tuples and 3 coordinates (eqs. 5-6).
      n_m: (C,) int, matched tuples per slot (the pose set has 3 n_m (n_m - 1) / 2 values).
    """
    log_r = mean_or_zero(sum_r - n_r * c.log_z_unit, n_r)
    log_cq = jnp.log(p.c_q.astype(c.dt))
    n_q = 3 * (n_m * (n_m - 1) // 2)
    # An empty pose set scores like values `empty_mismatch` scales off: -(m)^beta - log Z(c_q, beta).
    log_q = mean_or_zero(-s_q - n_q * (c.log_z_unit + log_cq), n_q, c.empty_unit - log_cq)
    return log_r + log_q + context_terms(z, x, p, c)
