"""The pose study's likelihood forms: the paper's normalized GGD likelihood in two readings of ICRA'17 eq. 3,
and the GGD kernel without any partition function.

Eq. 3 models p(r^z_n | r^x_n) as "a Generalized Gaussian Distribution (GGD) of the value difference between
r^z_n and r^x_n scaled by their sum", written GGD(r^x_n - r^z_n; alpha = r^x_n + r^z_n). The exponent is the same
in both readings, (|r^x_n - r^z_n| / (r^x_n + r^z_n))^beta; they differ in the partition function Z of eq. 4:

- "scaled_difference" (the study's default): the GGD is the density of the scaled difference
  u_n = (r^x_n - r^z_n) / (r^x_n + r^z_n), a dimensionless variable with unit scale, so its partition function is
  Z(1, beta) for every value. (Z(alpha, beta) with alpha = r^x + r^z, the other reading, is not the partition
  function of any density of r^z: alpha depends on the variable r^z itself.) The pose and location scales C_q, C_l
  are constants (eqs. 6, 8), so their Z(C_q, beta) is unchanged. Each term of eq. 1 is a geometric mean (eqs. 2,
  5, 7), so a per-value constant log Z becomes one constant per term: the normaliser no longer depends on the
  responses, and the MAP aspect is the kernel's one (up to the empty-set rule below).
- "as_written": Z(r^x_n + r^z_n, beta) per appearance value, i.e. `atgjax.aspects.log_likelihood` (eqs. 1-8
  literally). Its -log(r^x_n + r^z_n) terms reward weak responses: with beta = 0.1 the kernel spans only
  [e^-1, 1] per value, so log alpha dominates and an aspect sharing no tuple with the observation beats an
  exact copy of it once its responses are weaker by about e^0.6 (see tests/test_pose_likelihood.py).

Both readings keep everything else of eqs. 1-8: the appearance union with missing responses counted as 0
(eq. 2), pose pairs over tuples present in both (eq. 5, three xyz coordinates per pair), and the empty-set rule
of `atgjax.aspects.likelihood` (an empty pose set scores log GGD(empty_mismatch * C_q; C_q, beta)).

The kernel form ("kernel") drops Z altogether and weights the pose term by w_q:

    score(z, x) = mean_{n in r^z ∪ r^x} -(|r^x_n - r^z_n| / (r^x_n + r^z_n))^beta
                + w_q · mean_{pairs (i,j) matched, xyz} -(|q^x_ij - q^z_ij| / C_q)^beta      (0 if no pair)

The scaled-difference likelihood runs `atgjax.aspects.log_likelihood` (eqs. 1-8 as written, the fast
per-backend implementation) and adds back the appearance term's mean log alpha_n (`appearance_log_alpha_mean`),
which turns each value's log Z(alpha_n, beta) into log Z(1, beta). The kernel takes one observation against
memory descriptors stacked by `memory_descriptors` (the memory axis last). `likelihood_form` gives the study a
scorer for each form and reading.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.aspects import describe

READINGS = ("scaled_difference", "as_written")
FORMS = ("normalized", "kernel")


def _pow(a, beta):
    """a^beta for a >= 0 with 0^beta = 0 and a finite (zero) gradient at 0."""
    pos = a > 0
    return jnp.where(pos, jnp.exp(beta * jnp.log(jnp.where(pos, a, 1.0))), 0.0)


def _match(z, x):
    """Tuple matching of one observation against A bank-last memory aspects.

    Returns (eq (Kz, Kx, A) bool, matched_z (Kz, A), matched_x (Kx, A), x_at_z (Kz, 4, A): the aspect's
    [r, x, y, z] of the feature with the observed feature's tuple, 0 where none).
    """
    zk, xk = z.keys, x.keys
    eq = (zk[:, None, None] == xk[None, :, :]) & (zk[:, None, None] >= 0)  # (Kz, Kx, A)
    # tuples are unique within an aspect, so this sum picks the matched aspect values (0 where unmatched)
    x_at_z = jnp.einsum("zka,kfa->zfa", eq.astype(x.feat.dtype), x.feat, precision=jax.lax.Precision.HIGHEST)
    return eq, jnp.any(eq, axis=1), jnp.any(eq, axis=0), x_at_z


def appearance_log_alpha_mean(z, x, alpha_floor=1e-6):
    """(A,) mean over the union of tuples of log alpha_n, alpha_n = max(r^x_n + r^z_n, alpha_floor), missing
    responses 0 (the per-value -log alpha that eq. 3 read as written puts into the appearance term); 0 for an
    empty union.

    Args:
      z: observation `Descriptors` (keys (Kz,), feat (Kz, 4)); x: memory `Descriptors`, bank-last (keys (Kx, A),
      feat (Kx, 4, A)); alpha_floor: as `atgjax.aspects.LikelihoodParams.alpha_floor`.
    """
    _, _, matched_x, x_at_z = _match(z, x)
    valid_z, only_x = z.keys >= 0, (x.keys >= 0) & ~matched_x
    log_a_z = jnp.log(jnp.maximum(x_at_z[:, 0, :] + z.feat[:, 0][:, None], alpha_floor))  # (Kz, A)
    log_a_x = jnp.log(jnp.maximum(x.feat[:, 0, :], alpha_floor))  # (Kx, A), aspect-only: r^z = 0
    n_r = jnp.sum(valid_z) + jnp.sum(only_x, axis=0)
    s = jnp.sum(jnp.where(valid_z[:, None], log_a_z, 0.0), axis=0) + jnp.sum(jnp.where(only_x, log_a_x, 0.0), axis=0)
    return jnp.where(n_r > 0, s / jnp.maximum(n_r, 1), 0.0)


def _kernel_parts(z, x, beta, c_q, alpha_floor=1e-6):
    """Kernel means of the appearance and pose terms of one observation against A memory aspects (bank-last).

    Args:
      z: observation `Descriptors`: keys (Kz,), feat (Kz, 4) [r, x, y, z] (camera frame, metres).
      x: memory `Descriptors`, bank-last: keys (Kx, A), feat (Kx, 4, A).
      beta, c_q: () GGD shape, pose scale (metres).

    Returns:
      (kernel_r (A,) = mean over the union of -(|r^x - r^z| / (r^x + r^z))^beta, 0 for an empty union;
       kernel_q (A,) = mean over matched pairs and xyz of -(|q^x - q^z| / c_q)^beta, 0 without a pair).
    """
    zk, xk = z.keys, x.keys
    _, matched_z, matched_x, x_at_z = _match(z, x)
    valid_z, valid_x = zk >= 0, xk >= 0
    rz, rx_m, rx = z.feat[:, 0][:, None], x_at_z[:, 0, :], x.feat[:, 0, :]
    t_obs = -_pow(jnp.abs(rx_m - rz) / jnp.maximum(rx_m + rz, alpha_floor), beta)  # missing r^x = 0 -> -1
    t_x = -_pow(jnp.abs(rx) / jnp.maximum(rx, alpha_floor), beta)  # aspect-only: missing r^z = 0 -> -1
    only_x = valid_x & ~matched_x
    n_r = jnp.sum(valid_z) + jnp.sum(only_x, axis=0)
    s_r = jnp.sum(jnp.where(valid_z[:, None], t_obs, 0.0), axis=0) + jnp.sum(jnp.where(only_x, t_x, 0.0), axis=0)
    kernel_r = jnp.where(n_r > 0, s_r / jnp.maximum(n_r, 1), 0.0)

    # q^x - q^z over the pair (i, j) = delta_j - delta_i with delta = xyz^z - xyz^x of a matched tuple.
    delta = jnp.where(matched_z[:, None, :], z.feat[:, 1:, None] - x_at_z[:, 1:, :], 0.0)  # (Kz, 3, A)
    kz = zk.shape[0]
    upper = jnp.asarray(np.triu(np.ones((kz, kz), bool), k=1))
    pair = upper[:, :, None] & matched_z[:, None, :] & matched_z[None, :, :]  # (Kz, Kz, A)
    terms = _pow(jnp.abs(delta[:, None] - delta[None, :]) / c_q, beta)  # (Kz, Kz, 3, A)
    s_q = jnp.sum(jnp.where(pair[:, :, None, :], terms, 0.0), axis=(0, 1, 2))
    n_q = 3 * jnp.sum(pair, axis=(0, 1))
    kernel_q = jnp.where(n_q > 0, -s_q / jnp.maximum(n_q, 1), 0.0)
    return kernel_r, kernel_q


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
    kernel_r, kernel_q = _kernel_parts(z, x, beta, c_q, alpha_floor)
    return jnp.where(x_valid, kernel_r + w_q * kernel_q, -jnp.inf)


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


def likelihood_form(form: str, reading: str, memory_aspects, *, beta: float = 0.1, c_q: float = 0.1,
                    w_q: float = 1.0):
    """The study's scorer for one likelihood form: (score_fn, initial params, memory).

    Args:
      form: "normalized" (the paper's likelihood, eqs. 1-8, in `reading`) or "kernel" (no partition function).
      reading: "scaled_difference" (eq. 3's Z is the scaled difference's, Z(1, beta): `log_likelihood` plus
        `appearance_log_alpha_mean`) or "as_written" (Z(r^x + r^z, beta): `atgjax.aspects.log_likelihood`,
        unchanged). Ignored by the kernel form.
      memory_aspects: the A memory `Aspect`s (equal K).
      beta, c_q, w_q: the paper's constants (w_q: the kernel's pose weight).

    Returns:
      (score_fn(params {name: () array}, one observation `Aspect`, memory) -> (A,), params {name: float}, memory);
      the params are what `pose_fit` may fit.

    Raises:
      ValueError: an unknown form or reading (named).
    """
    from atgjax.aspects import AspectBank, LikelihoodParams, log_likelihood

    if form not in FORMS:
        raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
    if reading not in READINGS:
        raise ValueError(f"likelihood.reading: expected one of {READINGS}, got {reading!r}")
    paper = {"beta": float(beta), "c_q": float(c_q)}
    if form == "kernel":
        return (lambda p, o, m: kernel_scores_one(o, m[0], m[1], p["beta"], p["c_q"], p["w_q"]),
                {**paper, "w_q": float(w_q)}, memory_descriptors(memory_aspects))
    base = LikelihoodParams.default(beta=beta, c_q=c_q)
    bank = AspectBank.from_aspects(list(memory_aspects), capacity=len(memory_aspects))
    if reading == "as_written":
        return (lambda p, o, b: log_likelihood(o, b, base.replace(beta=p["beta"], c_q=p["c_q"])), paper, bank)
    floor = float(base.alpha_floor)

    def scaled_difference(p, o, m):
        # eqs. 1-8 as written, then each appearance value's -log(2 alpha_n Gamma(1/beta) / beta) replaced by
        # -log(2 Gamma(1/beta) / beta) = -log Z(1, beta): the union mean of log alpha_n is added back.
        bank, (slots, _) = m
        written = log_likelihood(o, bank, base.replace(beta=p["beta"], c_q=p["c_q"]))
        return written + appearance_log_alpha_mean(describe(o), slots, floor)

    return scaled_difference, paper, (bank, memory_descriptors(memory_aspects))
