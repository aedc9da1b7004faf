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


def kernel_pair_score(z, x, beta, c_q, w_q, alpha_floor=1e-6):
    """Kernel score of observation descriptors `z` (Kz) against aspect descriptors `x` (Kx); () float."""
    zk, xk = z.keys, x.keys
    eq = (zk[:, None] == xk[None, :]) & (zk[:, None] >= 0)
    matched_z = jnp.any(eq, axis=1)
    matched_x = jnp.any(eq, axis=0)
    x_at_z = jnp.sum(jnp.where(eq[:, :, None], x.feat[None, :, :], 0.0), axis=1)  # (Kz, 4)
    valid_z, valid_x = zk >= 0, xk >= 0
    rz, rx_m, rx = z.feat[:, 0], x_at_z[:, 0], x.feat[:, 0]
    t_obs = -_pow(jnp.abs(rx_m - rz) / jnp.maximum(rx_m + rz, alpha_floor), beta)  # missing r^x = 0 -> -1
    t_x = -_pow(jnp.abs(rx) / jnp.maximum(rx, alpha_floor), beta)  # aspect-only: missing r^z = 0 -> -1
    n_r = jnp.sum(valid_z) + jnp.sum(valid_x & ~matched_x)
    s_r = jnp.sum(jnp.where(valid_z, t_obs, 0.0)) + jnp.sum(jnp.where(valid_x & ~matched_x, t_x, 0.0))
    log_r = jnp.where(n_r > 0, s_r / jnp.maximum(n_r, 1), 0.0)

    delta = jnp.where(matched_z[:, None], z.feat[:, 1:] - x_at_z[:, 1:], 0.0)  # q^x - q^z = delta_j - delta_i
    kz = zk.shape[0]
    pair = jnp.asarray(np.triu(np.ones((kz, kz), bool), k=1)) & matched_z[:, None] & matched_z[None, :]
    s_q = jnp.sum(jnp.where(pair[:, :, None], _pow(jnp.abs(delta[:, None, :] - delta[None, :, :]) / c_q, beta), 0.0))
    n_q = 3 * jnp.sum(pair)
    log_q = jnp.where(n_q > 0, -s_q / jnp.maximum(n_q, 1), 0.0)
    return log_r + w_q * log_q


def memory_descriptors(aspects):
    """Stack the `Descriptors` of A memory aspects (equal K) on a leading axis: (Descriptors (A, ...), valid (A,))."""
    desc = [describe(a) for a in aspects]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *desc)
    return stacked, jnp.ones((len(desc),), bool)


def kernel_scores_one(obs, slots, slot_valid, beta, c_q, w_q):
    """(A,) kernel score of one observation `Aspect` against memory `Descriptors` with a leading A axis."""
    z = describe(obs)
    s = jax.vmap(kernel_pair_score, in_axes=(None, 0, None, None, None))(z, slots, beta, c_q, w_q)
    return jnp.where(slot_valid, s, -jnp.inf)


@jax.jit
def _kernel_scores_jit(obs_stack, slots, slot_valid, beta, c_q, w_q):
    return jax.lax.map(lambda o: kernel_scores_one(o, slots, slot_valid, beta, c_q, w_q), obs_stack)


def kernel_scores(obs_stack, memory, beta=0.1, c_q=0.1, w_q=1.0):
    """(T, A) kernel scores of a stack of T observation aspects against `memory_descriptors(...)` output."""
    f = jnp.result_type(float)
    slots, valid = memory
    return _kernel_scores_jit(obs_stack, slots, valid, jnp.asarray(beta, f), jnp.asarray(c_q, f), jnp.asarray(w_q, f))
