"""Alternative forms of the bank likelihood (ICRA'17 eqs. 1-8), kept for tests and benchmarks.

Same model and numerics as the production forms of `atgjax.aspects.likelihood` ("obs", "search+gather",
"flat"); each is a `BankForm` composed from the production pieces with another tuple matching or pose-pair
sum, so `bench_likelihood` times them beside production in one run and the tests check that every form agrees
with the others and with the plain-Python reference:

- "search+roll", "cmp+roll", "cmp+gather": `likelihood_aspect_order.bank_log_likelihood` with
  match="cmp" (`match_cmp`: each stored key against every observed key in one compare-all reduction over Kz,
  Kx * Kz integer selects per slot, no sort) and / or pairs="roll" (`pair_sum_roll`: for odd K the
  K (K-1) / 2 unordered pairs are exactly {(j, j + s mod K): s = 1..(K-1)/2}, i.e. (K-1)/2 static rolls of
  delta, dense slices and no gather; a NaN row pads an even K). On an H100 (2026-12-13) cmp+roll was close to
  "obs" at 31 slots and cmp+gather second to search+gather at 10^3-10^5; on the CPU (2026-12-17) cmp+gather
  was the fastest before "flat" (2.7-4.6x slower than it).
- "flat+dense": `likelihood_flat.bank_log_likelihood` without the pose-pair compaction (every Kx (Kx-1) / 2
  pair): what the compaction saves (2.4x at 31 slots on the CPU).

`log_likelihood(obs, bank, params, impl=name)` takes a production or a reference name.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from atgjax.aspects import likelihood_aspect_order, likelihood_flat
from atgjax.aspects.likelihood import FORMS, BankForm, pair_floats
from atgjax.aspects.likelihood import log_likelihood as _production_log_likelihood
from atgjax.aspects.likelihood_terms import pair_sum_gather, pair_terms

MATCHES = ("search", "cmp")
PAIRS = ("gather", "roll")


def match_cmp(zk, valid_z, xk):
    """For each stored feature, the observed feature with the same tuple, by one compare-all reduction.

    Args: zk (Kz,) observed keys, valid_z (Kz,), xk (Kx, C) stored keys (-1 invalid).

    Returns (matched (Kx, C) bool, index (Kx, C) int32 into the observation, perm (Kz,) = iota: the table is
    the observation itself), as `likelihood_aspect_order.match_search`.
    """
    kz = zk.shape[0]
    eq = (xk[:, None, :] == zk[None, :, None]) & valid_z[None, :, None]  # (Kx, Kz, C)
    idx = jnp.sum(jnp.where(eq, jnp.arange(1, kz + 1, dtype=jnp.int32)[None, :, None], 0), axis=1) - 1
    return idx >= 0, jnp.maximum(idx, 0), jnp.arange(kz, dtype=jnp.int32)


def pair_sum_roll(delta, beta, log_c):
    """`likelihood_terms.pair_sum_gather` by static rolls: delta (K, 3, C) bank-last, NaN where unmatched -> (C,)."""
    k = delta.shape[0]
    if k < 2:
        return jnp.zeros(delta.shape[-1], delta.dtype)
    if k % 2 == 0:  # an unmatched (NaN) row makes K odd without adding a valid pair
        delta = jnp.concatenate([delta, jnp.full((1,) + delta.shape[1:], jnp.nan, delta.dtype)], axis=0)
        k += 1
    u = jnp.stack([jnp.roll(delta, -s, axis=0) - delta for s in range(1, (k - 1) // 2 + 1)])  # (S, K, 3, C)
    return jnp.sum(pair_terms(u, beta, log_c), axis=(0, 1, 2))


_MATCH_FNS = {"search": likelihood_aspect_order.match_search, "cmp": match_cmp}
_PAIR_FNS = {"gather": pair_sum_gather, "roll": pair_sum_roll}


def match_aspect_order(zk, valid_z, xk, match: str = "search"):
    """`match_search` or `match_cmp` by name (`MATCHES`): (matched (Kx, C), index (Kx, C), perm (T,))."""
    if match not in _MATCH_FNS:
        raise ValueError(f"match: expected one of {MATCHES}, got {match!r}")
    return _MATCH_FNS[match](zk, valid_z, xk)


def _aspect_order(match: str, pairs: str) -> BankForm:
    fn = functools.partial(likelihood_aspect_order.bank_log_likelihood, match=_MATCH_FNS[match],
                           pair_sum=_PAIR_FNS[pairs])
    return BankForm(f"{match}+{pairs}", fn, pair_floats)


# Built once at import: a form is a static argument of the jitted boundary, compiled once per form object.
VARIANTS = {
    "search+roll": _aspect_order("search", "roll"),
    "cmp+roll": _aspect_order("cmp", "roll"),
    "cmp+gather": _aspect_order("cmp", "gather"),
    "flat+dense": BankForm("flat+dense", functools.partial(likelihood_flat.bank_log_likelihood, sizes=()),
                           pair_floats),
}
ALL_FORMS = {**FORMS, **VARIANTS}
NAMES = tuple(ALL_FORMS)


def form(name: str) -> BankForm:
    """The `BankForm` of a production (`atgjax.aspects.likelihood.IMPLS`) or reference (`VARIANTS`) name."""
    if name not in ALL_FORMS:
        raise ValueError(f"impl: expected one of {NAMES}, got {name!r}")
    return ALL_FORMS[name]


def log_likelihood(obs, bank, params=None, *, impl: str = "auto"):
    """`atgjax.aspects.log_likelihood` with `impl` = "auto" or any name of `NAMES` (production or reference).

    Args / Returns / Raises: as `atgjax.aspects.log_likelihood`.
    """
    production = impl == "auto" or impl in FORMS  # by name: shares the compiled programs of production calls
    return _production_log_likelihood(obs, bank, params, impl=impl if production else form(impl))


__all__ = ["ALL_FORMS", "MATCHES", "NAMES", "PAIRS", "VARIANTS", "form", "log_likelihood",
           "match_aspect_order", "match_cmp", "pair_sum_roll"]
