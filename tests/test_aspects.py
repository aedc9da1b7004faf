"""Aspect construction and checks, AspectBank (padding, functional updates, no recompiles), posterior/MAP,
similarity. The likelihood's values against a reference are in test_likelihood.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.aspects import (
    Aspect,
    AspectBank,
    aspect_similarity,
    decode_keys,
    encode_keys,
    level_from_ids,
    log_likelihood,
    log_posterior,
    map_aspect,
    similarity_matrix,
)
from atgjax.aspects import bank as bank_module
from atgjax.aspects import likelihood as likelihood_module
from atgjax.vision.features_types import HierarchicalFeatures

K, F, CAP = 10, 3, 8
POOL = np.array([(a, b, c) for a in range(3) for b in (-1, 0, 1) for c in (-1, 0, 1) if not (b == -1 and c != -1)],
                np.int32)


def rand_aspect(rng, k=K, n_valid=None, force=True):
    idx = rng.choice(len(POOL), k, replace=False)
    valid = rng.random(k) > 0.2 if n_valid is None else np.arange(k) < n_valid
    return Aspect.from_arrays(POOL[idx], rng.gamma(2.0, 1.0, k), rng.normal(size=(k, 3)) * 0.1, valid,
                              frames_xyz=rng.normal(size=(F, 3)), force=rng.normal(size=3) if force else None)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    aspects = [rand_aspect(rng) for _ in range(5)]
    bank = AspectBank.from_aspects(aspects, CAP, atg_ids=[0, 0, 1, 1, 2], node_ids=[0, 1, 0, 1, 0])
    obs = rand_aspect(rng)
    return rng, aspects, bank, obs


def test_keys_roundtrip_and_levels():
    ids = np.array([[3, -1, -1], [3, 7, -1], [3, 7, 1022], [0, 0, 0]], np.int32)
    valid = np.array([True, True, True, False])
    keys = np.asarray(encode_keys(ids, valid))
    assert keys[3] == -1 and len(set(keys[:3])) == 3
    back, v = decode_keys(keys)
    np.testing.assert_array_equal(np.asarray(back)[:3], ids[:3])
    np.testing.assert_array_equal(np.asarray(v), valid)
    np.testing.assert_array_equal(np.asarray(level_from_ids(ids[:3])), [5, 4, 3])


def test_from_arrays_masks_and_centroid():
    xyz = np.array([[0.0, 0.0, -1.0], [np.nan, 1.0, 1.0], [0.2, 0.4, -1.2]])
    a = Aspect.from_arrays(np.array([[1, -1, -1], [2, -1, -1], [1, 0, -1]], np.int32), np.array([1.0, 2.0, 3.0]),
                           xyz, np.array([True, False, True]), frames_xyz=np.zeros((2, 3)))
    # centroid of the two valid features: ((0 + 0.2)/2, (0 + 0.4)/2, (-1 - 1.2)/2)
    np.testing.assert_allclose(np.asarray(a.centroid), [0.1, 0.2, -1.1], rtol=1e-6)
    assert float(a.xyz[1, 0]) == 0.0 and float(a.response[1]) == 0.0
    np.testing.assert_array_equal(np.asarray(a.level), [5, 5, 4])
    assert not bool(a.force_valid) and a.num_proprio == 0


@pytest.mark.parametrize("bad, match", [
    (dict(xyz=np.zeros((3, 2))), "xyz"),
    (dict(response=np.zeros(4)), "response"),
    (dict(ids=np.zeros((3, 3))), "ids"),  # float ids
    (dict(xyz=np.array([[0.0, 0, 0], [np.nan, 0, 0], [0, 0, 0]])), "xyz"),  # NaN in a valid feature
    (dict(ids=np.array([[1, -1, -1], [1, -1, -1], [2, -1, -1]], np.int32)), "unique"),
    (dict(ids=np.array([[1, -1, -1], [-1, -1, -1], [2, -1, -1]], np.int32)), "f5"),
    (dict(ids=np.array([[1, -1, -1], [2000, -1, -1], [2, -1, -1]], np.int32)), "range|lie in"),
    (dict(force=np.array([1.0, np.inf, 0.0])), "force"),
    (dict(frames_xyz=np.zeros((2, 4))), "frames_xyz"),
])
def test_from_arrays_rejects_bad_input(bad, match):
    kw = dict(ids=np.array([[1, -1, -1], [2, -1, -1], [1, 0, -1]], np.int32), response=np.ones(3),
              xyz=np.zeros((3, 3)))
    kw.update(bad)
    with pytest.raises((ValueError, TypeError), match=match):
        Aspect.from_arrays(**kw)


def test_from_features():
    rng = np.random.default_rng(1)
    ids = POOL[:K]
    hf = HierarchicalFeatures(ids=jnp.asarray(ids), level=level_from_ids(ids), response=jnp.ones(K),
                              uv=jnp.zeros((K, 2)), xyz=jnp.asarray(rng.normal(size=(K, 3))),
                              valid=jnp.asarray(np.arange(K) < 7))
    frames = rng.normal(size=(F, 3))
    a = Aspect.from_features(hf, frames, force=np.array([1.0, 2.0, 3.0]))
    b = Aspect.from_arrays(ids, np.ones(K), np.asarray(hf.xyz), np.arange(K) < 7, frames_xyz=frames,
                           force=np.array([1.0, 2.0, 3.0]))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y))
    with pytest.raises(TypeError, match="hf"):
        Aspect.from_features(object(), frames)


def test_bank_vmap_equals_python_loop_and_padding(setup):
    rng, aspects, bank, obs = setup
    ll = np.asarray(log_likelihood(obs, bank))
    loop = np.array([float(aspect_similarity(obs, a)) for a in aspects])
    np.testing.assert_allclose(ll[:5], loop, rtol=1e-5)
    assert np.all(np.isneginf(ll[5:]))
    # padded slots (larger capacity) and wider feature slots change nothing
    big = AspectBank.from_aspects(aspects, 13, num_features=K + 4)
    np.testing.assert_allclose(np.asarray(log_likelihood(obs, big))[:5], ll[:5], rtol=1e-5)
    # a bank slot read back is the same aspect (up to feature padding)
    got = bank.get(2)
    np.testing.assert_allclose(float(aspect_similarity(obs, got)), ll[2], rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(got.ids)[np.asarray(got.valid)],
                                  np.asarray(aspects[2].ids)[np.asarray(aspects[2].valid)])
    assert int(bank.atg_id[2]) == 1 and int(bank.node_id[3]) == 1 and bank.num_valid == 5


def test_permuting_features_changes_nothing(setup):
    rng, aspects, bank, obs = setup
    perm = rng.permutation(K)
    perm_obs = jax.tree.map(lambda x: x, obs).replace(ids=obs.ids[perm], level=obs.level[perm],
                                                      response=obs.response[perm], xyz=obs.xyz[perm],
                                                      valid=obs.valid[perm])
    np.testing.assert_allclose(np.asarray(log_likelihood(perm_obs, bank)), np.asarray(log_likelihood(obs, bank)),
                               rtol=1e-5)
    a = aspects[1]
    perm_a = a.replace(ids=a.ids[perm], level=a.level[perm], response=a.response[perm], xyz=a.xyz[perm],
                       valid=a.valid[perm])
    np.testing.assert_allclose(float(aspect_similarity(obs, perm_a)), float(aspect_similarity(obs, a)), rtol=1e-5)


def test_functional_updates_do_not_recompile(setup):
    rng, aspects, bank, obs = setup
    b1, slot = bank.add(aspects[0], atg_id=7, node_id=3)
    ll0 = log_likelihood(obs, b1)
    b1.remove(slot)  # first use of each jitted update compiles once; later contents must not recompile
    n_write = bank_module._write_slot._cache_size()
    n_clear = bank_module._clear_slot._cache_size()
    n_ll = likelihood_module._log_likelihood_jit._cache_size()
    b = b1
    for i in range(3):
        b, s = b.add(rand_aspect(rng), atg_id=i, node_id=i)
        b = b.replace(1, rand_aspect(rng, k=K - 3), atg_id=9, node_id=9)  # narrower aspect: padded on the host
        b = b.remove(s)
        log_likelihood(obs, b).block_until_ready()
    assert bank_module._write_slot._cache_size() == n_write
    assert bank_module._clear_slot._cache_size() == n_clear
    assert likelihood_module._log_likelihood_jit._cache_size() == n_ll
    # functional: the original banks are untouched
    assert slot == 5 and bank.num_valid == 5 and b1.num_valid == 6
    np.testing.assert_array_equal(np.asarray(log_likelihood(obs, b1)), np.asarray(ll0))
    assert int(b1.atg_id[5]) == 7 and int(b1.node_id[5]) == 3
    assert int(b.atg_id[1]) == 9 and np.isneginf(float(log_likelihood(obs, b)[7]))
    # the replaced slot scores as its aspect
    new = rand_aspect(rng)
    b2 = bank.replace(4, new)
    np.testing.assert_allclose(float(log_likelihood(obs, b2)[4]), float(aspect_similarity(obs, new)), rtol=1e-5)
    # dataclass-style replace still works
    assert bank.replace(valid=jnp.zeros(CAP, bool)).num_valid == 0


def test_bank_rejects_bad_input(setup):
    rng, aspects, bank, obs = setup
    with pytest.raises(ValueError, match="capacity"):
        AspectBank.from_aspects(aspects, 3)
    with pytest.raises(ValueError, match="capacity"):
        AspectBank.from_aspects(aspects, 0)
    with pytest.raises(ValueError, match="index"):
        bank.replace(CAP, aspects[0])
    with pytest.raises(ValueError, match="features"):
        bank.replace(0, rand_aspect(rng, k=K + 2))
    other = Aspect.from_arrays(POOL[:K], np.ones(K), np.zeros((K, 3)), frames_xyz=np.zeros((F + 1, 3)))
    with pytest.raises(ValueError, match="frames"):
        bank.replace(0, other)
    with pytest.raises(ValueError, match="frames"):
        log_likelihood(other, bank)
    with pytest.raises(ValueError, match="frames"):
        AspectBank.from_aspects([aspects[0], other], 4)
    with pytest.raises(ValueError, match="atg_ids"):
        AspectBank.from_aspects(aspects, CAP, atg_ids=[1, 2])
    with pytest.raises(TypeError, match="bank"):
        log_likelihood(obs, aspects)
    with pytest.raises(TypeError, match="obs"):
        log_likelihood(np.zeros(3), bank)
    full = AspectBank.from_aspects(aspects[:2], 2)
    with pytest.raises(ValueError, match="full"):
        full.add(aspects[0])
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *aspects)
    bad = stacked.replace(xyz=np.where(stacked.valid[..., None], np.nan, stacked.xyz))
    with pytest.raises(ValueError, match="xyz"):
        AspectBank.from_stacked(bad, CAP)


def test_from_stacked_equals_from_aspects(setup):
    rng, aspects, bank, obs = setup
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *aspects)
    b = AspectBank.from_stacked(stacked, CAP, atg_ids=[0, 0, 1, 1, 2], node_ids=[0, 1, 0, 1, 0])
    for x, y in zip(jax.tree.leaves(b), jax.tree.leaves(bank)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_posterior_and_map(setup):
    rng, aspects, bank, obs = setup
    ll = log_likelihood(obs, bank)
    post = np.asarray(log_posterior(ll))
    assert np.isclose(np.exp(post).sum(), 1.0, rtol=1e-5) and np.all(np.isneginf(post[5:]))
    idx, lp = map_aspect(ll)
    assert int(idx) == int(np.argmax(np.asarray(ll))) and np.isclose(float(lp), post.max())
    # a strong prior on slot 3 moves the MAP there; a prior is Bayes: post ∝ lik * prior
    prior = np.full(CAP, -50.0, np.float32)
    prior[3] = 0.0
    idx, _ = map_aspect(ll, prior)
    assert int(idx) == 3
    p2 = np.asarray(log_posterior(ll, prior))
    expect = np.asarray(ll) + prior
    expect = expect - np.logaddexp.reduce(expect[:5])
    np.testing.assert_allclose(p2[:5], expect[:5], rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="log_prior"):
        log_posterior(ll, np.zeros(CAP + 1))
    # several observations: (B, C)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), obs, aspects[0])
    idx, _ = map_aspect(log_likelihood(stacked, bank))
    assert idx.shape == (2,)
    # no finite slot: -inf everywhere, never NaN
    empty = log_posterior(jnp.full((4,), -jnp.inf))
    assert np.all(np.isneginf(np.asarray(empty)))


def test_similarity_symmetric_and_matrix(setup):
    rng, aspects, bank, obs = setup
    ab = float(aspect_similarity(aspects[0], aspects[1]))
    ba = float(aspect_similarity(aspects[1], aspects[0]))
    assert np.isclose(ab, ba, rtol=1e-5)
    other = AspectBank.from_aspects([obs, aspects[2]], 3)
    m = np.asarray(similarity_matrix(bank, other))
    assert m.shape == (CAP, 3)
    np.testing.assert_allclose(m[:5, 0], np.asarray(log_likelihood(obs, bank))[:5], rtol=1e-5)
    assert np.isclose(m[1, 1], float(aspect_similarity(aspects[1], aspects[2])), rtol=1e-5)
    assert np.all(np.isneginf(m[5:])) and np.all(np.isneginf(m[:, 2]))


def test_cpu_chunked_bank_equals_loop(setup, monkeypatch):
    # capacity 21 in chunks of 8: two chunks in the fori_loop plus a static remainder of 5
    rng, aspects, bank, obs = setup
    monkeypatch.setattr(likelihood_module, "CPU_CHUNK_MAX", 8)
    many = [rand_aspect(rng) for _ in range(19)]
    big = AspectBank.from_aspects(many, 21)
    ll = np.asarray(log_likelihood(obs, big))
    loop = np.array([float(aspect_similarity(obs, a)) for a in many])
    np.testing.assert_allclose(ll[:19], loop, rtol=1e-5)
    assert np.all(np.isneginf(ll[19:]))


def test_default_location_frames_are_the_papers_shoulders_and_palms():
    """Paper 001 §III-B measures l against the shoulders and palms; the names must be robot frames we sense."""
    from atgjax.aspects import DEFAULT_LOCATION_FRAMES
    from atgjax.sim.sensors import FRAME_INDEX
    from atgjax.perception import LOCATION_FRAMES

    assert sorted(DEFAULT_LOCATION_FRAMES) == sorted(["left_palm", "right_palm", "left_shoulder", "right_shoulder"])
    assert all(name in FRAME_INDEX for name in DEFAULT_LOCATION_FRAMES)
    assert LOCATION_FRAMES == DEFAULT_LOCATION_FRAMES
