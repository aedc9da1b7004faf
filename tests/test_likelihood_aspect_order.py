"""Every form of the bank likelihood against the plain-Python reference of test_likelihood.py and against the
observation-order form ("obs"), in float64: the production forms of `atgjax.aspects.likelihood` ("search+gather",
"flat"; `log_likelihood(..., impl=name)`) and the alternatives of `atgjax._reference.likelihood_variants`
(`variants.log_likelihood(..., impl=name)`).

Every form must give the same values (rel. err <= 1e-5) on aspects with partly overlapping tuples, a
missing force, an empty intersection, an empty aspect, one-feature aspects, Kz != Kx (odd and even K,
which exercises the roll scheme's padding row); finite gradients that pass `check_grads`; no recompile
when the bank contents change; chunked CPU evaluation; masked garbage in invalid features.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from test_likelihood import CAP, K, as_dict, bank_cases, enable_x64, make_aspect, random_raw, reference_loglik

from atgjax._reference import likelihood_variants as variants
from atgjax.aspects import Aspect, AspectBank, LikelihoodParams
from atgjax.aspects import likelihood as lk
from atgjax.aspects import likelihood_flat as lf

log_likelihood = variants.log_likelihood  # takes production and reference names
NEW_IMPLS = [i for i in variants.NAMES if i != "obs"]
# a pool with more tuples than test_likelihood's, so aspects of 12 features fit
POOL12 = [(a, b, c) for a in range(4) for b in (-1, 0, 1) for c in (-1, 0, 1) if not (b == -1 and c != -1)]


def _stack(aspects):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *aspects)


@pytest.mark.parametrize("impl", NEW_IMPLS)
def test_impl_matches_python_reference_float64(impl):
    rng = np.random.default_rng(11)
    with enable_x64(True):
        raws = bank_cases(rng)
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], CAP)
        # Kz = 7 (odd, < Kx = 10, no force); for one form per pair scheme also Kz = 12 (> Kx)
        obs_raws = [random_raw(rng, k=7, with_force=False)]
        if impl in ("search+roll", "search+gather", "flat"):
            obs_raws.append(random_raw(rng, k=12, pool=POOL12))
        for o_raw in obs_raws:
            ours = np.asarray(log_likelihood(make_aspect(o_raw), bank, impl=impl))
            ref = np.array([reference_loglik(as_dict(o_raw), as_dict(r)) for r in raws])
            np.testing.assert_allclose(ours[: len(raws)], ref, rtol=1e-5, atol=0)
            assert np.all(np.isneginf(ours[len(raws):]))
        if impl != "search+gather":
            return
        # a stack of observations == one at a time
        obs = [make_aspect(random_raw(rng)) for _ in range(2)]
        both = np.asarray(log_likelihood(_stack(obs), bank, impl=impl))
        for b, o in enumerate(obs):
            np.testing.assert_allclose(both[b], np.asarray(log_likelihood(o, bank, impl=impl)), rtol=1e-12)


def test_new_impls_equal_observation_order_on_a_larger_bank():
    # 40 slots of 11 features (odd K) drawn from a small pool: many partial overlaps; nondefault params
    rng = np.random.default_rng(12)
    params = LikelihoodParams.default(beta=0.6, c_q=0.05, c_l=0.3, c_f=2.0, c_p=0.2)
    with enable_x64(True):
        raws = [random_raw(rng, k=11, pool=POOL12) for _ in range(40)]
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], 40)
        obs = make_aspect(random_raw(rng, k=12, pool=POOL12))
        old = np.asarray(log_likelihood(obs, bank, params, impl="obs"))
        for impl in NEW_IMPLS:
            np.testing.assert_allclose(np.asarray(log_likelihood(obs, bank, params, impl=impl)), old, rtol=1e-10)


@pytest.mark.parametrize("kz", [1, 7, 8, 12])
def test_match_aspect_order_equals_brute_force(kz):
    # table sizes 2, 8, 16, 16: the search must stop on a real entry at every power-of-two boundary
    rng = np.random.default_rng(kz)
    zk = rng.choice(1 << 30, kz, replace=False).astype(np.int32)
    valid_z = rng.random(kz) > 0.3
    zk = np.where(valid_z, zk, -1)
    c, kx = 23, 9
    xk = rng.choice(1 << 30, (kx, c)).astype(np.int32)
    pick = rng.random((kx, c)) < 0.5  # half the stored keys copy an observed key (valid or not)
    xk = np.where(pick, zk[rng.integers(0, kz, (kx, c))], xk)
    xk[0, :] = np.iinfo(np.int32).max - 1  # above every observed key
    xk[1, ::2] = -1  # invalid stored features
    for match in variants.MATCHES:
        matched, index, perm = jax.jit(variants.match_aspect_order, static_argnums=3)(zk, valid_z, xk, match)
        matched, obs_index = np.asarray(matched), np.asarray(perm)[np.asarray(index)]
        for j in range(kx):
            for s in range(c):
                hit = np.flatnonzero(valid_z & (zk == xk[j, s]))
                assert matched[j, s] == (hit.size == 1 and xk[j, s] >= 0), (match, j, s)
                if hit.size:
                    assert obs_index[j, s] == hit[0]


def _grad_setup(rng):
    raws = [random_raw(rng, n_valid=K) for _ in range(3)]
    o_raw = list(random_raw(rng, n_valid=K))
    o_raw[0] = raws[0][0].copy()  # shared tuples: non-empty pose and location terms
    bank = AspectBank.from_aspects([make_aspect(r) for r in raws], 4)
    ids, resp, xyz0, valid, frames, fvalid, force, proprio, pvalid = o_raw

    def f_xyz(xyz, impl):
        a = Aspect.from_arrays(ids, resp, xyz, valid, frames_xyz=frames, frames_valid=fvalid, force=force,
                               proprio=proprio, proprio_valid=pvalid)
        return log_likelihood(a, bank, impl=impl)[:3]

    return bank, make_aspect(tuple(o_raw)), jnp.asarray(xyz0), f_xyz


def test_check_grads_new_impl():
    # the CPU's default ("flat") is covered by test_likelihood.test_check_grads_xyz_beta_cq; here the
    # accelerators' form for large banks
    impl = "search+gather"
    with enable_x64(True):
        bank, obs, xyz0, f_xyz = _grad_setup(np.random.default_rng(6))
        check_grads(lambda v: f_xyz(v, impl), (xyz0,), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-4, rtol=1e-4)

        def f_params(beta, c_q):
            return log_likelihood(obs, bank, LikelihoodParams.default().replace(beta=beta, c_q=c_q), impl=impl)[:3]

        check_grads(f_params, (jnp.asarray(0.1), jnp.asarray(0.1)), order=1, modes=("rev",), eps=1e-6,
                    atol=1e-4, rtol=1e-4)


def test_gradients_equal_observation_order():
    # every pair scheme and both matchings: the same (finite) gradient w.r.t. observed xyz as "obs"
    with enable_x64(True):
        bank, obs, xyz0, f_xyz = _grad_setup(np.random.default_rng(7))
        g_old = np.asarray(jax.grad(lambda v: jnp.sum(f_xyz(v, "obs")))(xyz0))
        assert np.any(g_old != 0)
        for impl in NEW_IMPLS:
            g_new = np.asarray(jax.grad(lambda v, impl=impl: jnp.sum(f_xyz(v, impl)))(xyz0))
            assert np.all(np.isfinite(g_new))
            np.testing.assert_allclose(g_new, g_old, rtol=1e-8, atol=1e-10, err_msg=impl)


def test_filling_slots_does_not_recompile_new_impl():
    rng = np.random.default_rng(13)
    bank = AspectBank.from_aspects([make_aspect(random_raw(rng)) for _ in range(3)], CAP)
    obs = make_aspect(random_raw(rng))
    log_likelihood(obs, bank, impl="search+gather").block_until_ready()
    n = lk._log_likelihood_jit._cache_size()
    for i in range(3):
        bank, _ = bank.add(make_aspect(random_raw(rng)), atg_id=i, node_id=i)
        bank = bank.replace(0, make_aspect(random_raw(rng, n_valid=2)))
        log_likelihood(obs, bank, impl="search+gather").block_until_ready()
    assert lk._log_likelihood_jit._cache_size() == n


def test_cpu_chunks_and_masked_garbage_new_impl(monkeypatch):
    # capacity 21 in chunks of 8 (two fori_loop chunks + a remainder of 5) == the unchunked old form;
    # NaN garbage in the observation's invalid features changes nothing
    rng = np.random.default_rng(14)
    aspects = [make_aspect(random_raw(rng)) for _ in range(19)]
    big = AspectBank.from_aspects(aspects, 21)
    obs = make_aspect(random_raw(rng))
    old = np.asarray(log_likelihood(obs, big, impl="obs"))
    monkeypatch.setattr(lk, "CPU_CHUNK_MAX", 8)
    for impl in ("search+gather", "flat"):  # "flat": a compaction switch inside the chunk loop
        new = np.asarray(log_likelihood(obs, big, impl=impl))
        np.testing.assert_allclose(new, old, rtol=1e-5)
        assert np.all(np.isneginf(new[19:]))
        dirty = obs.replace(xyz=jnp.where(obs.valid[:, None], obs.xyz, jnp.nan),
                            response=jnp.where(obs.valid, obs.response, jnp.nan))
        np.testing.assert_array_equal(np.asarray(log_likelihood(dirty, big, impl=impl)), new)


def test_bad_impl_raises():
    rng = np.random.default_rng(15)
    bank = AspectBank.from_aspects([make_aspect(random_raw(rng))], 2)
    obs = make_aspect(random_raw(rng))
    with pytest.raises(ValueError, match="impl"):
        log_likelihood(obs, bank, impl="fastest")
    with pytest.raises(TypeError, match="impl"):
        lk.log_likelihood(obs, bank, impl=3)
    with pytest.raises(ValueError, match="impl"):  # a reference name is no production impl: pass its BankForm
        lk.log_likelihood(obs, bank, impl="cmp+gather")
    np.testing.assert_array_equal(np.asarray(lk.log_likelihood(obs, bank, impl=variants.form("cmp+gather"))),
                                  np.asarray(log_likelihood(obs, bank, impl="cmp+gather")))
    assert lk._resolve_impl("auto").name in lk.IMPLS and lk._resolve_impl("auto", 31).name in lk.IMPLS
    assert set(lk.AUTO_IMPL.values()) | {lk.AUTO_SMALL_BANK["accelerator"]} == set(lk.IMPLS)


# ---------------------------------------------------------------- impl "flat" (likelihood_flat, the CPU's form)

# 84 tuples: aspects of 39 features (the benchmark's K: a 3-iteration matching loop, unrolled row sums), with
# room for 39 more that the observation lacks
POOL84 = [(a, b, c) for a in range(12) for b in (-1, 0, 1) for c in (-1, 0, 1) if not (b == -1 and c != -1)]


def _shared_raw(rng, o_raw, n_shared, k=39):
    """An aspect of k features sharing exactly n_shared valid tuples with the observation o_raw (all
    valid), the others drawn from tuples the observation lacks."""
    ids_o = [tuple(t) for t in o_raw[0]]
    others = [t for t in POOL84 if t not in ids_o]
    pick = rng.choice(len(ids_o), n_shared, replace=False)
    rest = rng.choice(len(others), k - n_shared, replace=False)
    ids = np.array([ids_o[i] for i in pick] + [others[i] for i in rest], np.int32)[rng.permutation(k)]
    raw = list(random_raw(rng, k=k, n_valid=k, pool=POOL84))
    raw[0] = ids
    return tuple(raw)


@pytest.mark.parametrize("most", [0, 3, 8, 13, 39])
def test_flat_compaction_sizes_match_reference_float64(most):
    # K = 39 on both sides; the most matched features of any slot picks the compaction branch (0 and 3:
    # b = 4, 8: b = 8, 13: b = 16, 39: dense); every slot == the plain-Python reference, == "flat+dense"
    rng = np.random.default_rng(20 + most)
    with enable_x64(True):
        o_raw = random_raw(rng, k=39, n_valid=39, pool=POOL84)
        counts = sorted({most, most // 2, 1 if most else 0, 0})
        raws = [_shared_raw(rng, o_raw, n) for n in counts]
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], len(raws) + 1)
        obs = make_aspect(o_raw)
        ours = np.asarray(log_likelihood(obs, bank, impl="flat"))
        ref = np.array([reference_loglik(as_dict(o_raw), as_dict(r)) for r in raws])
        np.testing.assert_allclose(ours[: len(raws)], ref, rtol=1e-5, atol=0)
        assert np.isneginf(ours[-1])
        np.testing.assert_allclose(ours, np.asarray(log_likelihood(obs, bank, impl="flat+dense")), rtol=1e-10)


def test_flat_match_equals_brute_force():
    # three blocks of observed keys (Kz = 45, the last padded), invalid observed and stored features
    rng = np.random.default_rng(21)
    kz, kx, c = 45, 9, 17
    zk = rng.choice(1 << 30, kz, replace=False).astype(np.int32)
    valid_z = rng.random(kz) > 0.2
    zk = np.where(valid_z, zk, -1)
    xk = np.where(rng.random((kx, c)) < 0.5, zk[rng.integers(0, kz, (kx, c))], rng.choice(1 << 30, (kx, c)))
    xk = xk.astype(np.int32)
    xk[1, ::2] = -1
    idx = np.asarray(jax.jit(lf.match_flat)(zk, valid_z, xk))
    for j in range(kx):
        for s in range(c):
            hit = np.flatnonzero(valid_z & (zk == xk[j, s]) & (xk[j, s] >= 0))
            assert idx[j, s] == (hit[0] if hit.size else -1), (j, s)


@pytest.mark.slow
def test_flat_check_grads_through_compaction():
    # the observation shares 3 tuples with each slot: the b = 4 branch, gradients w.r.t. xyz, beta, c_q
    rng = np.random.default_rng(22)
    with enable_x64(True):
        o_raw = list(random_raw(rng, k=12, n_valid=12, pool=POOL84))
        raws = [_shared_raw(rng, o_raw, 3, k=12) for _ in range(3)]
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], 4)
        ids, resp, xyz0, valid, frames, fvalid, force, proprio, pvalid = o_raw

        def f_xyz(xyz):
            a = Aspect.from_arrays(ids, resp, xyz, valid, frames_xyz=frames, frames_valid=fvalid, force=force,
                                   proprio=proprio, proprio_valid=pvalid)
            return log_likelihood(a, bank, impl="flat")[:3]

        check_grads(f_xyz, (jnp.asarray(xyz0),), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-4, rtol=1e-4)
        obs = make_aspect(tuple(o_raw))

        def f_params(beta, c_q):
            return log_likelihood(obs, bank, LikelihoodParams.default().replace(beta=beta, c_q=c_q), impl="flat")[:3]

        check_grads(f_params, (jnp.asarray(0.1), jnp.asarray(0.1)), order=1, modes=("fwd", "rev"), eps=1e-6,
                    atol=1e-4, rtol=1e-4)
        g_dense = jax.grad(lambda v: jnp.sum(log_likelihood(
            Aspect.from_arrays(ids, resp, v, valid, frames_xyz=frames, frames_valid=fvalid, force=force,
                               proprio=proprio, proprio_valid=pvalid), bank, impl="flat+dense")[:3]))(jnp.asarray(xyz0))
        np.testing.assert_allclose(np.asarray(jax.grad(lambda v: jnp.sum(f_xyz(v)))(jnp.asarray(xyz0))),
                                   np.asarray(g_dense), rtol=1e-8, atol=1e-10)


def test_flat_under_vmap_keeps_the_switch_and_the_values():
    # a vmapped bank (e.g. one per ATG), against two observations (the CPU's sequential map over them):
    # per-example values unchanged; the compaction size is taken over the batch, so the compiled program
    # keeps one conditional instead of running every branch
    rng = np.random.default_rng(23)
    o_raw = random_raw(rng, k=12, n_valid=12, pool=POOL84)
    banks = [AspectBank.from_aspects([make_aspect(_shared_raw(rng, o_raw, n, k=12)) for n in ns], 3)
             for ns in ((1, 2, 3), (5, 0, 2))]
    obs = _stack([make_aspect(o_raw), make_aspect(random_raw(rng, k=12, n_valid=12, pool=POOL84))])
    slots = jax.tree.map(lambda *xs: jnp.stack(xs), *[b.slots for b in banks])
    valid = jnp.stack([b.valid for b in banks])
    fn = jax.jit(jax.vmap(lambda s, v: lk._log_likelihood_jit(obs, s, v, None, impl="flat")))
    got = np.asarray(fn(slots, valid))
    for i, b in enumerate(banks):
        np.testing.assert_allclose(got[i], np.asarray(log_likelihood(obs, b, impl="flat")), rtol=1e-6)
    assert "conditional(" in fn.lower(slots, valid).compile().as_text()
