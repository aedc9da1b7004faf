"""Posterior over the aspects of a bank and the MAP aspect: p(x|z) ∝ p(z|x) p(x) (ICRA'17 §III-B)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _check_prior(loglik, log_prior):
    if log_prior is None:
        return
    if not hasattr(log_prior, "shape"):
        raise TypeError(f"log_prior: expected an array, got {type(log_prior).__name__}")
    if log_prior.shape[-1:] != loglik.shape[-1:] or log_prior.ndim > loglik.ndim:
        raise ValueError(f"log_prior: expected shape ({loglik.shape[-1]},) (the bank's capacity) or "
                         f"{tuple(loglik.shape)}, got {tuple(log_prior.shape)}")


@jax.jit
def _log_posterior(loglik, log_prior):
    joint = loglik if log_prior is None else loglik + jnp.broadcast_to(log_prior, loglik.shape)
    finite = jnp.isfinite(joint)
    m = jnp.max(jnp.where(finite, joint, -jnp.inf), axis=-1, keepdims=True)
    m_safe = jnp.where(jnp.isfinite(m), m, 0.0)
    lse = m_safe + jnp.log(jnp.sum(jnp.where(finite, jnp.exp(joint - m_safe), 0.0), axis=-1, keepdims=True))
    return jnp.where(finite & jnp.isfinite(lse), joint - lse, -jnp.inf)


def log_posterior(loglik, log_prior=None):
    """Normalized log p(x|z) = log p(z|x) + log p(x) - logsumexp over the bank.

    Args:
      loglik: (..., C) from `log_likelihood` (-inf for empty slots).
      log_prior: (C,) or (..., C) log prior (unnormalized is fine); None = uniform over the valid slots.

    Returns:
      (..., C) log posterior summing (in probability) to 1 over the slots; -inf for empty slots, and
      everywhere when no slot is finite.

    Raises:
      ValueError: `log_prior` does not match the bank's capacity C.
    """
    loglik = jnp.asarray(loglik)
    _check_prior(loglik, log_prior)
    return _log_posterior(loglik, None if log_prior is None else jnp.asarray(log_prior, loglik.dtype))


def map_aspect(loglik, log_prior=None):
    """The MAP aspect: argmax over slots of log p(z|x) + log p(x).

    Args:
      loglik: (..., C) log-likelihood over the bank.
      log_prior: (C,) or (..., C) log prior, None = uniform.

    Returns:
      (index (...,) int32 slot of the MAP aspect, log_post (...,) its normalized log posterior).
      With no finite slot, index is 0 and log_post is -inf.
    """
    post = log_posterior(loglik, log_prior)
    index = jnp.argmax(post, axis=-1).astype(jnp.int32)
    return index, jnp.take_along_axis(post, index[..., None], axis=-1)[..., 0]
