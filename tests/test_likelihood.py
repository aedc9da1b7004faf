"""log_likelihood against an independent plain-Python reference of ICRA'17 eqs. 1-8 (+ force, proprio).

The reference uses dicts keyed by feature tuples and plain loops, in float64; ours runs inside a
`jax.enable_x64` context (float64) for the tight comparison. x64 is never switched on globally.
"""

import math
from itertools import combinations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from atgjax.aspects import Aspect, AspectBank, LikelihoodParams, aspect_similarity, log_likelihood

try:  # a context manager; its home moved from jax.experimental to jax
    from jax.experimental import enable_x64
except ImportError:
    enable_x64 = jax.enable_x64

K, F, P, CAP = 10, 3, 2, 8
POOL = [(a, b, c) for a in range(3) for b in (-1, 0, 1) for c in (-1, 0, 1) if not (b == -1 and c != -1)]


# ------------------------------------------------------------------ independent reference

def reference_loglik(z, x, beta=0.1, c_q=0.1, c_l=0.1, c_f=1.0, c_p=0.1, eps=1e-6, empty_mismatch=10.0):
    """log p(z|x); z, x are dicts {"r": {tuple: r}, "xyz": {tuple: [x,y,z]}, "frames": {f: [x,y,z]},
    "force": [3] or None, "proprio": {p: [x,y,z]}}. An empty pose/location/force/proprio set scores
    GGD(empty_mismatch * alpha; alpha) (the appearance union, and a term neither side has, count 0)."""
    log_gamma = math.lgamma(1.0 / beta)

    def ggd(y, alpha):  # eq. 4 with mu = 0, Z = 2 alpha Gamma(1/beta) / beta
        return -((abs(y) / alpha) ** beta) - (math.log(2.0 * alpha / beta) + log_gamma)

    def mean(terms, alpha=None):
        if terms:
            return sum(terms) / len(terms)
        return 0.0 if alpha is None else ggd(empty_mismatch * alpha, alpha)

    # eqs. 2-3: union of tuples, missing response = 0, alpha = r^x + r^z (floored)
    union = set(z["r"]) | set(x["r"])
    total = mean([ggd(x["r"].get(t, 0.0) - z["r"].get(t, 0.0), max(x["r"].get(t, 0.0) + z["r"].get(t, 0.0), eps))
                  for t in union])
    # eqs. 5-6: pairs of tuples present in both, each of the 3 coordinates of the xyz difference
    common = sorted(set(z["r"]) & set(x["r"]))
    pose = []
    for a, b in combinations(common, 2):
        for c in range(3):
            q_x = x["xyz"][a][c] - x["xyz"][b][c]
            q_z = z["xyz"][a][c] - z["xyz"][b][c]
            pose.append(ggd(q_x - q_z, c_q))
    total += mean(pose, c_q)

    # eqs. 7-8: distance from the feature centroid to each robot frame known on both sides
    def location(d):
        if not d["xyz"]:
            return {}
        cen = [sum(v[c] for v in d["xyz"].values()) / len(d["xyz"]) for c in range(3)]
        return {f: math.dist(cen, pos) for f, pos in d["frames"].items()}

    lz, lx = location(z), location(x)
    total += mean([ggd(lx[f] - lz[f], c_l) for f in lz if f in lx], c_l if (lz or lx) else None)
    if z["force"] is not None and x["force"] is not None:
        total += mean([ggd(x["force"][c] - z["force"][c], c_f) for c in range(3)])
    elif z["force"] is not None or x["force"] is not None:
        total += mean([], c_f)
    proprio = [ggd(x["proprio"][p][c] - z["proprio"][p][c], c_p)
               for p in z["proprio"] if p in x["proprio"] for c in range(3)]
    total += mean(proprio, c_p if (z["proprio"] or x["proprio"]) else None)
    return total


def as_dict(raw):
    ids, resp, xyz, valid, frames, fvalid, force, proprio, pvalid = raw
    d = {"r": {}, "xyz": {}, "frames": {}, "force": None if force is None else [float(v) for v in force],
         "proprio": {}}
    for k in range(len(ids)):
        if valid[k]:
            t = tuple(int(v) for v in ids[k])
            d["r"][t] = float(resp[k])
            d["xyz"][t] = [float(v) for v in xyz[k]]
    for f in range(len(frames)):
        if fvalid[f]:
            d["frames"][f] = [float(v) for v in frames[f]]
    for p in range(len(proprio)):
        if pvalid[p]:
            d["proprio"][p] = [float(v) for v in proprio[p]]
    return d


def random_raw(rng, k=K, n_valid=None, with_force=True, pool=POOL):
    idx = rng.choice(len(pool), k, replace=False)
    ids = np.array([pool[i] for i in idx], np.int32)
    valid = rng.random(k) > 0.25 if n_valid is None else np.arange(k) < n_valid
    xyz = rng.normal(size=(k, 3)) * 0.1 + np.array([0.0, 0.0, -0.7])
    xyz[~valid] = np.nan  # invalid features may hold garbage: must be masked
    resp = rng.gamma(2.0, 1.0, size=k)
    resp[rng.random(k) < 0.1] = 0.0  # zero responses exercise the alpha floor
    frames = rng.normal(size=(F, 3)) * 0.3
    fvalid = rng.random(F) > 0.3
    force = rng.normal(size=3) * 3.0 if with_force else None
    proprio = rng.normal(size=(P, 3)) * 0.2
    pvalid = rng.random(P) > 0.3
    return ids, resp, xyz, valid, frames, fvalid, force, proprio, pvalid


def make_aspect(raw):
    ids, resp, xyz, valid, frames, fvalid, force, proprio, pvalid = raw
    return Aspect.from_arrays(ids, resp, xyz, valid, frames_xyz=frames, frames_valid=fvalid, force=force,
                              proprio=proprio, proprio_valid=pvalid)


def bank_cases(rng):
    """Aspects with partly overlapping tuples, a missing force, an empty intersection, an empty aspect."""
    raws = [random_raw(rng) for _ in range(3)]
    raws.append(random_raw(rng, with_force=False))
    disjoint_pool = [(a, b, c) for a in (5, 6) for b in (-1, 0, 1) for c in (-1, 0, 1) if not (b == -1 and c != -1)]
    raws.append(random_raw(rng, pool=disjoint_pool))  # no tuple in common with any observation
    raws.append(random_raw(rng, n_valid=0))  # no valid feature at all
    raws.append(random_raw(rng, n_valid=1))  # one feature: no pairs
    return raws


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_python_reference_float64(seed):
    rng = np.random.default_rng(seed)
    with enable_x64(True):
        raws = bank_cases(rng)
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], CAP, atg_ids=range(len(raws)))
        obs_raws = [random_raw(rng), random_raw(rng, with_force=False)]
        obs = [make_aspect(r) for r in obs_raws]
        assert bank.slots.feat.dtype == jnp.float64
        for o_raw, o in zip(obs_raws, obs):
            ours = np.asarray(log_likelihood(o, bank))
            ref = np.array([reference_loglik(as_dict(o_raw), as_dict(r)) for r in raws])
            np.testing.assert_allclose(ours[: len(raws)], ref, rtol=1e-5, atol=0)
            assert np.all(np.isneginf(ours[len(raws):]))  # empty slots
        # several observations at once == one at a time
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *obs)
        both = np.asarray(log_likelihood(stacked, bank))
        for b, o in enumerate(obs):
            np.testing.assert_allclose(both[b], np.asarray(log_likelihood(o, bank)), rtol=1e-12)


def test_float32_default_close_to_reference():
    rng = np.random.default_rng(3)
    raws = bank_cases(rng)
    bank = AspectBank.from_aspects([make_aspect(r) for r in raws], CAP)
    o_raw = random_raw(rng)
    ours = np.asarray(log_likelihood(make_aspect(o_raw), bank))
    assert ours.dtype == np.float32
    ref = np.array([reference_loglik(as_dict(o_raw), as_dict(r)) for r in raws])
    np.testing.assert_allclose(ours[: len(raws)], ref, rtol=1e-4)


def test_nondefault_params_match_reference():
    rng = np.random.default_rng(4)
    kw = dict(beta=0.7, c_q=0.05, c_l=0.2, c_f=2.0, c_p=0.3)
    with enable_x64(True):
        raws = bank_cases(rng)
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], CAP)
        o_raw = random_raw(rng)
        ours = np.asarray(log_likelihood(make_aspect(o_raw), bank, LikelihoodParams.default(**kw)))
        ref = np.array([reference_loglik(as_dict(o_raw), as_dict(r), **kw) for r in raws])
        np.testing.assert_allclose(ours[: len(raws)], ref, rtol=1e-5)


def test_hand_worked_single_feature():
    # One shared tuple, r^z = r^x = 1: y = 0, alpha = 2 -> log p_r = -log(2 * 2 * Gamma(10) / 0.1).
    # One feature: no pairs, so the pose set is empty and scores the empty-set value
    # GGD(10 * 0.1; alpha = 0.1) = -(10)^0.1 - log(2 * 0.1 * Gamma(10) / 0.1) = -1.2589 - 13.4947.
    # No frames on either side (F = 0), no force, no proprio: those terms are 0 for every slot.
    empty_pose = -(10.0**0.1) - math.log(2.0 * 0.1 * math.gamma(10.0) / 0.1)
    ids = np.array([[3, 1, -1]], np.int32)
    a = Aspect.from_arrays(ids, np.array([1.0]), np.array([[0.0, 0.0, -1.0]]))
    b = Aspect.from_arrays(ids, np.array([1.0]), np.array([[0.5, 0.0, -1.0]]))
    expected = -math.log(2.0 * 2.0 * math.gamma(10.0) / 0.1) + empty_pose
    assert float(aspect_similarity(a, b)) == pytest.approx(expected, rel=1e-6)
    # A disjoint tuple instead: union of 2, each missing on one side: y = r, alpha = r -> -1 - log Z(1).
    c = Aspect.from_arrays(np.array([[4, -1, -1]], np.int32), np.array([1.0]), np.array([[0.0, 0.0, -1.0]]))
    expected = -1.0 - math.log(2.0 * 1.0 * math.gamma(10.0) / 0.1) + empty_pose
    assert float(aspect_similarity(a, c)) == pytest.approx(expected, rel=1e-6)


def test_sharing_nothing_never_beats_a_perfect_match():
    # Why the empty-set rule is not log 1 = 0: an aspect with no tuple in common must score below the
    # observation's own aspect (a perfect match), with robot frames and force on both sides.
    rng = np.random.default_rng(3)
    raw = random_raw(rng, n_valid=K)
    same = make_aspect(raw)
    ids_other = raw[0].copy()
    ids_other[:, 0] += 100  # disjoint tuples
    other = make_aspect((ids_other,) + raw[1:])
    assert float(aspect_similarity(same, same)) > float(aspect_similarity(same, other))


def test_invalid_features_masked_inside_jit():
    rng = np.random.default_rng(5)
    raws = bank_cases(rng)
    bank = AspectBank.from_aspects([make_aspect(r) for r in raws], CAP)
    obs = make_aspect(random_raw(rng))
    # Bypass the host checks: garbage (NaN) in invalid features and invalid frames must not leak.
    dirty = obs.replace(xyz=jnp.where(obs.valid[:, None], obs.xyz, jnp.nan),
                        response=jnp.where(obs.valid, obs.response, jnp.nan),
                        frames_xyz=jnp.where(obs.frames_valid[:, None], obs.frames_xyz, jnp.nan))
    clean = np.asarray(log_likelihood(obs, bank))
    got = np.asarray(log_likelihood(dirty, bank))
    np.testing.assert_array_equal(got, clean)
    assert not np.any(np.isnan(got))


def test_check_grads_xyz_beta_cq():
    rng = np.random.default_rng(6)
    with enable_x64(True):
        raws = [random_raw(rng, n_valid=K) for _ in range(3)]
        # share tuples with the observation so that the pose and location terms are non-empty
        o_raw = list(random_raw(rng, n_valid=K))
        o_raw[0] = raws[0][0].copy()
        bank = AspectBank.from_aspects([make_aspect(r) for r in raws], 4)
        ids, resp, xyz0, valid, frames, fvalid, force, proprio, pvalid = o_raw

        def f_xyz(xyz):
            a = Aspect.from_arrays(ids, resp, xyz, valid, frames_xyz=frames, frames_valid=fvalid, force=force,
                                   proprio=proprio, proprio_valid=pvalid)
            return log_likelihood(a, bank)[:3]

        check_grads(f_xyz, (jnp.asarray(xyz0),), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-4, rtol=1e-4)
        obs = make_aspect(tuple(o_raw))

        def f_params(beta, c_q):
            return log_likelihood(obs, bank, LikelihoodParams.default().replace(beta=beta, c_q=c_q))[:3]

        check_grads(f_params, (jnp.asarray(0.1), jnp.asarray(0.1)), order=1, modes=("fwd", "rev"), eps=1e-6,
                    atol=1e-4, rtol=1e-4)
        g = jax.grad(lambda xyz: jnp.sum(f_xyz(xyz)))(jnp.asarray(xyz0))
        assert np.all(np.isfinite(np.asarray(g)))
