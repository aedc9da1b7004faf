"""The generalized-Gaussian aspect likelihood p(z|x) (ICRA'17 §III-B, eqs. 1-8), vmapped over a bank.

    log p(z|x) = log p(r^z|r^x) + log p(q^z|q^x) + log p(l^z|l^x) [+ log p(force) + log p(proprio)]

Each term is the log of a geometric mean, i.e. the MEAN of per-value GGD log-densities. The paper
leaves an EMPTY set (no common tuple pair, no common robot frame, force or proprioception missing on
one side) undefined. Counting it as log 1 = 0 would let an aspect that shares nothing beat a perfect
match, because every proper GGD log-density is negative (about -13.5 at alpha = 0.1, beta = 0.1). So an
empty set scores as if each value differed by `empty_mismatch` scales: log GGD(empty_mismatch * alpha;
alpha, beta), default empty_mismatch = 10 (1 m for the pose term): worse than any plausible match,
never -inf. The appearance union is empty only when both sides have no feature (it then counts 0).

- appearance r (eqs. 2-3): over the UNION of tuples of z and x, a missing response counted as 0,
  GGD(r^x - r^z; alpha = max(r^x + r^z, alpha_floor)).
- pose q (eqs. 5-6): over the pairs of features whose tuples are present (valid) in BOTH z and x; each
  pair's xyz difference contributes its three coordinates as three descriptor values (N = 3 * pairs),
  GGD(q^x - q^z; alpha = c_q). q is computed on the fly: with delta_i = xyz^z_i - xyz^x_i for a matched
  tuple i, q^x - q^z over pair (i, j) equals delta_j - delta_i, so one O(K^2) masked reduction suffices.
- location l (eqs. 7-8): over robot frames valid on both sides, GGD(l^x - l^z; alpha = c_l).
- force (Humanoids'18 §III-A3), when valid on both sides: three coordinates, GGD(alpha = c_f), with
  c_f = 1 N by default (our choice: about the noise of an averaged forearm load cell).
- proprioception, per robot frame valid on both sides: three coordinates, GGD(alpha = c_p),
  c_p = 0.1 m by default (our choice: the same scale as c_q, as both are positions in metres).

GGD(y; mu=0, alpha, beta) = exp(-(|y|/alpha)^beta) / Z, Z(alpha, beta) = 2 alpha Gamma(1/beta) / beta (eq. 4).
`alpha_floor` (default 1e-6) keeps alpha > 0 when both responses are 0.

Implementation: one observation against all C slots at once, by one of three FORMS with the same numerics
(`IMPLS`, chosen by `log_likelihood(..., impl=)`; default "auto" = the fastest measured form for the backend,
`AUTO_IMPL` / `AUTO_SMALL_BANK`):
- "flat" (`likelihood_flat`, the CPU's form): aspect order laid out for XLA's CPU backend, the pose pairs
  restricted at run time to the matched features of each slot;
- "search+gather" (`likelihood_aspect_order`, accelerators, large banks): aspect order, each stored feature
  finds its observed twin by a sorted-key search, everything bank-last with gathers from the tiny observation;
- "obs" (`likelihood_obs_order`, accelerators, small banks; also `aspect_similarity`, `similarity_matrix`):
  observation order, one masked reduction over the (Kz x Kx) id-equality matrix per slot, slot-major.
What the forms share (the GGD, the constants, the appearance term, the context terms) is `likelihood_terms`.
A form is a `BankForm`; `impl=` also takes one, which is how the alternatives kept for tests and benchmarks
(`atgjax._reference.likelihood_variants`: other matchings and pair sums) run through this same boundary.
On the CPU backend the bank is processed in chunks (bounded memory); elsewhere in one pass.
`log_likelihood` is the jitted user boundary.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from atgjax.aspects import likelihood_aspect_order, likelihood_flat, likelihood_obs_order
from atgjax.aspects.aspect import Aspect, Descriptors, describe
from atgjax.aspects.bank import AspectBank
from atgjax.aspects.likelihood_terms import LikelihoodParams, ggd_log_partition, ggd_logpdf

__all__ = ["AUTO_IMPL", "AUTO_SMALL_BANK", "IMPLS", "BankForm", "LikelihoodParams", "aspect_similarity",
           "ggd_log_partition", "ggd_logpdf", "log_likelihood", "similarity_matrix"]


def matching_floats(n_obs_feat: int, n_asp_feat: int) -> int:
    """Floats per slot of the observation form's largest intermediate (the Kz x Kx x 4 matching)."""
    return n_obs_feat * n_asp_feat * 4


def pair_floats(n_obs_feat: int, n_asp_feat: int) -> int:
    """Floats per slot of the aspect-order forms' largest intermediate (3 K (K-1) / 2 pose pair values)."""
    return 3 * (n_asp_feat * (n_asp_feat - 1) // 2)


@dataclasses.dataclass(frozen=True)
class BankForm:
    """One way to evaluate the bank likelihood (hashable: a static argument of the jitted boundary).

    Attributes:
      name: what benchmarks and errors call it.
      fn: (z unbatched `Descriptors`, x bank-last `Descriptors` of C slots, `LikelihoodParams`) -> (C,)
        log p(z|x) (ICRA'17 eqs. 1-8), e.g. `likelihood_flat.bank_log_likelihood`.
      per_slot: (Kz, Kx) -> floats per slot of its largest intermediate, which sizes the CPU chunks.
    """

    name: str
    fn: Callable
    per_slot: Callable[[int, int], int] = pair_floats


# The production forms, by impl name.
FORMS = {
    "obs": BankForm("obs", likelihood_obs_order.bank_log_likelihood, matching_floats),
    "search+gather": BankForm("search+gather", likelihood_aspect_order.bank_log_likelihood, pair_floats),
    "flat": BankForm("flat", likelihood_flat.bank_log_likelihood, pair_floats),
}
IMPLS = tuple(FORMS)
# What impl="auto" (the default) runs, per backend ("cpu", or "accelerator" for GPU/TPU), from the
# benchmark (`atgjax bench likelihood` times these beside the alternatives of
# `atgjax._reference.likelihood_variants`). CPU (2-core Xeon, 2026-12-17,
# benchmarks/results/likelihood-cpu-2026-12-17-quick.json): "flat" was the fastest at n = 31, 10^3 and
# 10^4 (cmp+gather: 2.7-4.6x slower; see `likelihood_flat` for why). Accelerator
# (H100, 2026-12-13, benchmarks/results/likelihood-NVIDIA-H100-80GB-HBM3-2026-12-13-s2.json): search+gather
# was the fastest at 10^4 (0.225 ms) and 10^5 (0.711 ms vs 3.23 ms for "obs"); for small banks the
# observation-order form is (31 slots: 0.090 ms vs 0.118 ms: fewer kernels), hence the capacity threshold.
AUTO_IMPL = {"cpu": "flat", "accelerator": "search+gather"}
AUTO_SMALL_BANK = {"capacity": 256, "accelerator": "obs"}  # accelerator, capacity <= 256: "obs"


def _to_bank_last(d: Descriptors) -> Descriptors:
    """Unbatched descriptors -> bank-last with C = 1."""
    return jax.tree.map(lambda v: v[..., None], d)


def _resolve_params(params):
    return LikelihoodParams.default() if params is None else params


# Slots per chunk on the CPU backend: bounds the form's largest materialized intermediate (`BankForm.per_slot`
# floats per slot, e.g. the observation form's matching, 24 KB at K = 39) to about CPU_CHUNK_ELEMENTS floats.
# Other backends: the whole bank in one pass.
CPU_CHUNK_MAX = 512
CPU_CHUNK_ELEMENTS = 1 << 22


def _cpu_chunk(n_obs_feat: int, n_asp_feat: int, per_slot: int | None = None) -> int:
    """Slots per CPU chunk; `per_slot` (default `matching_floats`) = floats of the largest per-slot
    intermediate of the form."""
    per_slot = max(1, matching_floats(n_obs_feat, n_asp_feat) if per_slot is None else per_slot)
    return int(min(CPU_CHUNK_MAX, max(8, CPU_CHUNK_ELEMENTS // per_slot)))


def _chunked_over_bank(fn, slots: Descriptors, chunk: int):
    """fn(slots) -> (C,), evaluated over static chunks of the bank-last axis in a `fori_loop`."""
    capacity = slots.keys.shape[-1]
    n_full = capacity // chunk
    if n_full <= 1:
        return fn(slots)
    take = lambda start, size: jax.tree.map(  # noqa: E731
        lambda v: jax.lax.dynamic_slice_in_dim(v, start, size, axis=v.ndim - 1), slots)

    def body(i, out):
        return jax.lax.dynamic_update_slice_in_dim(out, fn(take(i * chunk, chunk)), i * chunk, axis=0)

    out = jnp.zeros((capacity,), slots.feat.dtype)
    out = jax.lax.fori_loop(0, n_full, body, out)
    rest = capacity - n_full * chunk
    if rest:
        out = out.at[n_full * chunk:].set(fn(take(n_full * chunk, rest)))
    return out


def _resolve_impl(impl, capacity: int | None = None) -> BankForm:
    """The `BankForm` of `impl` ("auto", a name of `IMPLS`, or a `BankForm`) for a bank of `capacity` slots."""
    if isinstance(impl, BankForm):
        return impl
    if impl == "auto":
        cpu = jax.default_backend() == "cpu"
        impl = AUTO_IMPL["cpu" if cpu else "accelerator"]
        if not cpu and capacity is not None and capacity <= AUTO_SMALL_BANK["capacity"]:
            impl = AUTO_SMALL_BANK["accelerator"]
    if impl not in FORMS:
        raise ValueError(f"impl: expected 'auto', one of {IMPLS} or a BankForm (the alternatives kept for tests and "
                         f"benchmarks are BankForms of atgjax._reference.likelihood_variants), got {impl!r}")
    return FORMS[impl]


@functools.partial(jax.jit, static_argnames=("impl",))
def _log_likelihood_jit(obs: Aspect, slots: Descriptors, slot_valid, params, impl="auto"):
    params = _resolve_params(params)
    capacity = slot_valid.shape[0]
    form = _resolve_impl(impl, capacity)
    cpu = jax.default_backend() == "cpu"
    n_obs, n_asp = obs.ids.shape[-2], slots.keys.shape[0]
    chunk = _cpu_chunk(n_obs, n_asp, form.per_slot(n_obs, n_asp)) if cpu else capacity

    def one(o):
        z = describe(o)
        ll = _chunked_over_bank(lambda x: form.fn(z, x, params), slots, chunk)
        return jnp.where(slot_valid, ll, -jnp.inf)

    if obs.ids.ndim == 3:  # several observations: sequential on the CPU (bounded memory), batched elsewhere
        return jax.lax.map(one, obs) if cpu else jax.vmap(one)(obs)
    return one(obs)


def _check_obs_against(obs, n_frames, n_proprio, name="obs"):
    if not isinstance(obs, Aspect):
        raise TypeError(f"{name}: expected an Aspect, got {type(obs).__name__}")
    if obs.ids.ndim not in (2, 3) or obs.ids.shape[-1] != 3:
        raise ValueError(f"{name}.ids: expected shape (K, 3) or (B, K, 3), got {tuple(obs.ids.shape)}")
    if obs.frames_xyz.shape[-2] != n_frames:
        raise ValueError(f"{name}.frames_xyz: has {obs.frames_xyz.shape[-2]} robot frames, the bank has {n_frames}")
    if obs.proprio.shape[-2] != n_proprio:
        raise ValueError(f"{name}.proprio: has {obs.proprio.shape[-2]} frames, the bank has {n_proprio}")


def log_likelihood(obs: Aspect, bank, params: LikelihoodParams | None = None, *, impl: str | BankForm = "auto"):
    """log p(z|x) of an observation against every slot of an `AspectBank` (ICRA'17 eqs. 1-8).

    Args:
      obs: an `Aspect` (K, ...) or a stack of B aspects (B, K, ...), e.g. one per cluster. K may differ
        from the bank's; the number of robot frames F and proprio frames P must match the bank's.
      bank: `AspectBank` of capacity C.
      params: `LikelihoodParams` (default: the paper's constants).
      impl: the form, "auto" (the fastest measured for this backend and capacity: `AUTO_IMPL`,
        `AUTO_SMALL_BANK`), a name of `IMPLS`, or a `BankForm` (e.g. an alternative of
        `atgjax._reference.likelihood_variants`). Every form computes the same values (up to float
        rounding). Static: each form compiles once.

    Returns:
      (C,) (or (B, C)) float log-likelihood; -inf for empty slots.

    Raises:
      TypeError / ValueError naming the argument for a non-Aspect `obs`, wrong ranks, F/P mismatch, or an
      unknown `impl`.
    """
    if not isinstance(bank, AspectBank):
        raise TypeError(f"bank: expected an AspectBank, got {type(bank).__name__}")
    _check_obs_against(obs, bank.num_frames, bank.num_proprio)
    if params is not None and not isinstance(params, LikelihoodParams):
        raise TypeError(f"params: expected LikelihoodParams or None, got {type(params).__name__}")
    if not isinstance(impl, (str, BankForm)):
        raise TypeError(f"impl: expected a str or a BankForm, got {type(impl).__name__}")
    _resolve_impl(impl)
    return _log_likelihood_jit(obs, bank.slots, bank.valid, params, impl=impl)


@jax.jit
def _similarity_jit(a: Aspect, b: Aspect, params):
    # the observation form on every backend: the tests compare it with `log_likelihood`'s CPU form ("flat")
    return likelihood_obs_order.bank_log_likelihood(describe(a), _to_bank_last(describe(b)), _resolve_params(params))[0]


def aspect_similarity(a: Aspect, b: Aspect, params: LikelihoodParams | None = None):
    """Aspect-to-aspect similarity: log p(a|b) under the likelihood model (Humanoids'18 §III-D).

    The model is symmetric in a and b (union/intersection, alpha = r^a + r^b and |differences|), so
    this is a symmetric log-similarity. Takes two unbatched aspects with equal F and P.

    Returns:
      () float.
    """
    if not isinstance(a, Aspect) or a.ids.ndim != 2:
        raise TypeError("a: expected an unbatched Aspect")
    _check_obs_against(b, a.num_frames, a.num_proprio, name="b")
    if b.ids.ndim != 2:
        raise ValueError(f"b.ids: expected shape (K, 3), got {tuple(b.ids.shape)}")
    return _similarity_jit(a, b, params)


@jax.jit
def _similarity_matrix_jit(sa, va, sb, vb, params):
    params = _resolve_params(params)
    # rows: each slot of bank a as the observation (bank-last axis -> vmapped), columns: bank b.
    out = jax.vmap(likelihood_obs_order.bank_log_likelihood, in_axes=(-1, None, None))(sa, sb, params)
    return jnp.where(va[:, None] & vb[None, :], out, -jnp.inf)


def similarity_matrix(bank_a, bank_b, params: LikelihoodParams | None = None):
    """(Ca, Cb) log-similarity between every slot of two banks (-inf where either slot is empty).

    Used to find equivalent aspect nodes across ATGs (Humanoids'18 §III-D).
    """
    if bank_a.num_frames != bank_b.num_frames or bank_a.num_proprio != bank_b.num_proprio:
        raise ValueError("bank_b: robot frame / proprio counts differ from bank_a's")
    return _similarity_matrix_jit(bank_a.slots, bank_a.valid, bank_b.slots, bank_b.valid, params)
