"""A study variant of the aspect likelihood: the GGD *kernel* without its partition function, plus a
per-descriptor weight on the pose term.

Why: in ICRA'17 eq. 3 the appearance scale α = r^x + r^z changes from value to value, so the normalized GGD
density carries a -log α term per value (see `atgjax.aspects.log_likelihood`, which implements eqs. 1-8
literally). With β = 0.1 the kernel exp(-(|y|/α)^β) only spans [e^-1, 1] per value, so -log α dominates
and the MAP aspect is the one whose (union of) features have the smallest responses, not the most similar
ones. Dropping Z -- i.e. scoring with the kernel, as a similarity -- keeps eqs. 2, 3, 5, 6 otherwise as
written: geometric means over the union (appearance, missing = 0) and over matched pairs (pose, the three
xyz coordinates of each pairwise difference).

    score(z, x) = mean_{n in r^z ∪ r^x} -(|r^x_n - r^z_n| / (r^x_n + r^z_n))^β
                + w_q · mean_{pairs (i,j) matched, xyz} -(|q^x_ij - q^z_ij| / C_q)^β

Takes one observation against memory descriptors stacked by `memory_descriptors` (its own layout, so it does
not depend on `AspectBank`'s internal one); `kernel_scores` maps over many observations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.aspects import describe


def _pow(a, beta):
    """a^beta for a >= 0 with 0^beta = 0 and a finite (zero) gradient at 0."""
    pos = a > 0
    return jnp.where(pos, jnp.exp(beta * jnp.log(jnp.where(pos, a, 1.0))), 0.0)


def kernel_bank_scores(z, x, x_valid, beta, c_q, w_q, alpha_floor=1e-6):
    """Kernel scores of one observation against every memory aspect, the memory axis A LAST (vectorizes).

    Args:
      z: observation `Descriptors`: keys (Kz,), feat (Kz, 4) [r, x, y, z] (camera frame, metres).
      x: memory `Descriptors`, bank-last: keys (Kx, A), feat (Kx, 4, A).
      x_valid: (A,) bool slots in use.
      beta, c_q, w_q: () GGD shape, pose scale (metres), pose weight.

    Returns:
      (A,) float scores, -inf for unused slots.
    """
    zk, xk = z.keys, x.keys
    eq = (zk[:, None, None] == xk[None, :, :]) & (zk[:, None, None] >= 0)  # (Kz, Kx, A)
    matched_z = jnp.any(eq, axis=1)  # (Kz, A)
    matched_x = jnp.any(eq, axis=0)  # (Kx, A)
    # tuples are unique within an aspect, so this sum picks the matched aspect values (0 where unmatched)
    x_at_z = jnp.einsum("zka,kfa->zfa", eq.astype(x.feat.dtype), x.feat, precision=jax.lax.Precision.HIGHEST)
    valid_z, valid_x = zk >= 0, xk >= 0
    rz, rx_m, rx = z.feat[:, 0][:, None], x_at_z[:, 0, :], x.feat[:, 0, :]
    t_obs = -_pow(jnp.abs(rx_m - rz) / jnp.maximum(rx_m + rz, alpha_floor), beta)  # missing r^x = 0 -> -1
    t_x = -_pow(jnp.abs(rx) / jnp.maximum(rx, alpha_floor), beta)  # aspect-only: missing r^z = 0 -> -1
    only_x = valid_x & ~matched_x
    n_r = jnp.sum(valid_z) + jnp.sum(only_x, axis=0)
    s_r = jnp.sum(jnp.where(valid_z[:, None], t_obs, 0.0), axis=0) + jnp.sum(jnp.where(only_x, t_x, 0.0), axis=0)
    log_r = jnp.where(n_r > 0, s_r / jnp.maximum(n_r, 1), 0.0)

    # q^x - q^z over the pair (i, j) = delta_j - delta_i with delta = xyz^z - xyz^x of a matched tuple.
    delta = jnp.where(matched_z[:, None, :], z.feat[:, 1:, None] - x_at_z[:, 1:, :], 0.0)  # (Kz, 3, A)
    kz = zk.shape[0]
    upper = jnp.asarray(np.triu(np.ones((kz, kz), bool), k=1))
    pair = upper[:, :, None] & matched_z[:, None, :] & matched_z[None, :, :]  # (Kz, Kz, A)
    terms = _pow(jnp.abs(delta[:, None] - delta[None, :]) / c_q, beta)  # (Kz, Kz, 3, A)
    s_q = jnp.sum(jnp.where(pair[:, :, None, :], terms, 0.0), axis=(0, 1, 2))
    n_q = 3 * jnp.sum(pair, axis=(0, 1))
    log_q = jnp.where(n_q > 0, -s_q / jnp.maximum(n_q, 1), 0.0)
    return jnp.where(x_valid, log_r + w_q * log_q, -jnp.inf)


def memory_descriptors(aspects):
    """The memory for the kernel: (Descriptors bank-last -- keys (K, A), feat (K, 4, A), ... --, valid (A,)).

    All aspects must have the same K (as the feature extractor gives them).
    """
    desc = [describe(a) for a in aspects]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs, axis=-1), *desc)
    return stacked, jnp.ones((len(desc),), bool)


def kernel_scores_one(obs, slots, slot_valid, beta, c_q, w_q):
    """(A,) kernel score of one observation `Aspect` against bank-last memory `Descriptors`."""
    return kernel_bank_scores(describe(obs), slots, slot_valid, beta, c_q, w_q)


@jax.jit
def _kernel_scores_jit(obs_stack, slots, slot_valid, beta, c_q, w_q):
    return jax.lax.map(lambda o: kernel_scores_one(o, slots, slot_valid, beta, c_q, w_q), obs_stack)


def kernel_scores(obs_stack, memory, beta=0.1, c_q=0.1, w_q=1.0):
    """(T, A) kernel scores of a stack of T observation aspects against `memory_descriptors(...)` output."""
    f = jnp.result_type(float)
    slots, valid = memory
    return _kernel_scores_jit(obs_stack, slots, valid, jnp.asarray(beta, f), jnp.asarray(c_q, f), jnp.asarray(w_q, f))
