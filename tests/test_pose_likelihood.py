"""The pose study's likelihood readings (ICRA'17 eqs. 1-8, `studies/pose_kernel.py`) against plain NumPy.

"scaled_difference": eq. 3 is the GGD density of u = (r^x - r^z) / (r^x + r^z), partition function Z(1, beta);
"as_written": Z(r^x + r^z, beta) per appearance value (= atgjax.aspects.log_likelihood). Both: appearance over
the union of tuples (missing response = 0), pose over pairs of tuples present in both (three xyz values per
pair, Z(C_q, beta)), an empty pose set scores log GGD(10 C_q; C_q, beta).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.aspects import Aspect
from atgjax.studies.pose_kernel import likelihood_form


def _np_log_z(alpha, beta):
    return math.log(2.0 * alpha) + math.lgamma(1.0 / beta) - math.log(beta)


def _np_log_likelihood(z, x, reading, beta, c_q, empty_mismatch=10.0):
    """Plain NumPy / Python: z, x = (ids (K, 3), response (K,), xyz (K, 3)), all features valid."""
    tz, tx = [tuple(int(v) for v in t) for t in z[0]], [tuple(int(v) for v in t) for t in x[0]]
    rz, rx = dict(zip(tz, map(float, z[1]))), dict(zip(tx, map(float, x[1])))
    pz = {t: np.asarray(p, float) for t, p in zip(tz, z[2])}
    px = {t: np.asarray(p, float) for t, p in zip(tx, x[2])}
    union = sorted(set(rz) | set(rx))
    app = []
    for t in union:
        a, b = rx.get(t, 0.0), rz.get(t, 0.0)
        alpha = a + b
        log_z = _np_log_z(1.0, beta) if reading == "scaled_difference" else _np_log_z(alpha, beta)
        app.append(-(abs(a - b) / alpha) ** beta - log_z)
    log_r = float(np.mean(app)) if app else 0.0
    common = [t for t in union if t in rz and t in rx]
    pose = []
    for i in range(len(common)):
        for j in range(i + 1, len(common)):
            qz = pz[common[j]] - pz[common[i]]
            qx = px[common[j]] - px[common[i]]
            pose += [-(abs(v) / c_q) ** beta - _np_log_z(c_q, beta) for v in (qx - qz)]
    log_q = float(np.mean(pose)) if pose else -(empty_mismatch ** beta) - _np_log_z(c_q, beta)
    return log_r + log_q


def _aspect(case):
    ids, resp, xyz = case
    return Aspect.from_arrays(np.asarray(ids), np.asarray(resp, float), np.asarray(xyz, float))


def _scores(reading, obs, memory, beta, c_q):
    score_fn, _, mem = likelihood_form("normalized", reading, [_aspect(m) for m in memory], beta=beta, c_q=c_q)
    params = {"beta": jnp.asarray(beta, jnp.float32), "c_q": jnp.asarray(c_q, jnp.float32)}
    return np.asarray(jax.jit(score_fn)(params, _aspect(obs), mem), np.float64)


# z: A (r 2 at 0,0,0), B (r 1 at 1,0,0); x: A (r 2 at 0,0,0), C (r 3), B (r 3 at 1,0.5,0); y: D, E, F (r 1).
Z = ([[1, -1, -1], [2, -1, -1]], [2.0, 1.0], [[0.0, 0, 0], [1.0, 0, 0]])
X = ([[1, -1, -1], [3, -1, -1], [2, -1, -1]], [2.0, 3.0, 3.0], [[0.0, 0, 0], [5.0, 5, 5], [1.0, 0.5, 0]])
Y = ([[7, -1, -1], [8, -1, -1], [9, -1, -1]], [1.0, 1.0, 1.0], np.zeros((3, 3)))


@pytest.mark.parametrize("reading", ["scaled_difference", "as_written"])
def test_readings_hand_worked(reading):
    # beta = 1, C_q = 0.5: log Z(alpha, 1) = log(2 alpha), so log Z(1, 1) = log 2 and log Z(0.5, 1) = 0.
    # (z, x): union {A, B, C}: |2-2|/4 = 0, |3-1|/4 = 0.5, |3-0|/3 = 1 -> kernel mean -(0 + 0.5 + 1)/3 = -0.5.
    #   scaled_difference: -0.5 - log 2.  as_written: -0.5 - (log 8 + log 8 + log 6)/3 = -0.5 - log(384)/3.
    #   pose over (A, B): q^z = (1, 0, 0), q^x = (1, 0.5, 0), |diff|/0.5 = (0, 1, 0) -> -1/3 - 0 (both readings).
    # (z, y): union {A, B, D, E, F}, every value unmatched -> kernel -1 each, mean -1.
    #   scaled_difference: -1 - log 2.  as_written: -1 - (log 4 + log 2 + 3 log 2)/5 = -1 - 1.2 log 2.
    #   no common pair: empty pose set -> -(10)^1 - log Z(0.5, 1) = -10.
    hand = {"scaled_difference": [-0.5 - math.log(2) - 1 / 3, -11.0 - math.log(2)],
            "as_written": [-0.5 - math.log(384) / 3 - 1 / 3, -11.0 - 1.2 * math.log(2)]}[reading]
    ref = [_np_log_likelihood(Z, m, reading, beta=1.0, c_q=0.5) for m in (X, Y)]
    np.testing.assert_allclose(ref, hand, rtol=1e-12)
    np.testing.assert_allclose(_scores(reading, Z, [X, Y], beta=1.0, c_q=0.5), hand, rtol=1e-5)


@pytest.mark.parametrize("reading", ["scaled_difference", "as_written"])
def test_readings_match_numpy_paper_constants(reading):
    # Random aspects drawing tuples from a small pool (so they overlap partly), the paper's beta = C_q = 0.1.
    rng = np.random.default_rng(3)
    pool = [[a, b, -1] for a in range(4) for b in range(-1, 3)]

    def draw():
        pick = rng.choice(len(pool), size=6, replace=False)
        return ([pool[i] for i in pick], rng.uniform(0.5, 80.0, 6), rng.normal(0.0, 0.05, (6, 3)))

    obs, memory = draw(), [draw() for _ in range(5)]
    ref = [_np_log_likelihood(obs, m, reading, beta=0.1, c_q=0.1) for m in memory]
    np.testing.assert_allclose(_scores(reading, obs, memory, beta=0.1, c_q=0.1), ref, rtol=2e-5)


def test_as_written_prefers_a_weak_disjoint_aspect_over_an_exact_copy():
    # beta = C_q = 0.1, c = log Gamma(10) - log 0.1, log Z(alpha) = log(2 alpha) + c.
    # z: two tuples, r = 1 each. copy = z; weak: two OTHER tuples, r = 0.001 each.
    #   scaled_difference: copy = 0 - log Z(1) + 0 - log Z(0.1); weak = -1 - log Z(1) - 10^0.1 - log Z(0.1):
    #   the copy wins by 1 + 1.2589 = 2.2589.
    #   as_written: copy = -log Z(2) - log Z(0.1) = -log 4 - c - log Z(0.1);
    #   weak = -1 - c - (2 log 2 + 2 log 0.002)/4 - 10^0.1 - log Z(0.1) = 1.7608 - c - 1.2589 - log Z(0.1):
    #   the weak, disjoint aspect wins by 1.7608 - 1.2589 + 1.3863 = 1.8882.
    z = ([[1, -1, -1], [2, -1, -1]], [1.0, 1.0], [[0.0, 0, 0], [0.1, 0, 0]])
    weak = ([[3, -1, -1], [4, -1, -1]], [1e-3, 1e-3], [[0.0, 0, 0], [0.1, 0, 0]])
    s = _scores("scaled_difference", z, [z, weak], beta=0.1, c_q=0.1)
    assert s[0] - s[1] == pytest.approx(1.0 + 10 ** 0.1, rel=1e-4)
    w = _scores("as_written", z, [z, weak], beta=0.1, c_q=0.1)
    assert w[1] - w[0] == pytest.approx(-1.0 - 0.5 * math.log(0.004) - 10 ** 0.1 + math.log(4.0), rel=1e-4)


def test_reading_config_key():
    from atgjax.studies.pose_estimation import default_config, resolve_config, run_from_config

    assert default_config()["likelihood"]["reading"] == "scaled_difference"
    assert resolve_config({"likelihood": {"reading": "as_written"}})["likelihood"]["reading"] == "as_written"
    with pytest.raises(ValueError, match="likelihood.reading"):
        run_from_config({"likelihood": {"reading": "literal"}}, "/tmp/unused")
    with pytest.raises(ValueError, match="likelihood.reading"):
        likelihood_form("normalized", "literal", [_aspect(Z)])


def test_scaled_difference_is_kernel_plus_constant():
    # With at least two common tuples per aspect (no empty pose set), the scaled-difference reading is the
    # kernel form (w_q = 1) plus -log Z(1, beta) - log Z(C_q, beta), the same for every aspect: its normaliser
    # never changes the MAP aspect. beta = C_q = 0.1: log Z(1) = log 2 + log Gamma(10) - log 0.1 = 15.7973,
    # log Z(0.1) = 15.7973 + log 0.1 = 13.4947.
    rng = np.random.default_rng(5)
    shared = [[0, -1, -1], [1, -1, -1]]

    def draw(extra):
        ids = shared + [[2 + e, 0, -1] for e in extra]
        return (ids, rng.uniform(1.0, 50.0, len(ids)), rng.normal(0.0, 0.05, (len(ids), 3)))

    obs, memory = draw([0, 1, 2]), [draw([0, 1]), draw([1, 5]), draw([6, 7])]  # equal K per memory
    aspects = [_aspect(m) for m in memory]
    params = {"beta": jnp.asarray(0.1, jnp.float32), "c_q": jnp.asarray(0.1, jnp.float32),
              "w_q": jnp.asarray(1.0, jnp.float32)}
    out = {}
    for form in ("normalized", "kernel"):
        score_fn, _, mem = likelihood_form(form, "scaled_difference", aspects)
        out[form] = np.asarray(score_fn(params, _aspect(obs), mem), np.float64)
    np.testing.assert_allclose(out["normalized"] - out["kernel"], -_np_log_z(1.0, 0.1) - _np_log_z(0.1, 0.1),
                               rtol=1e-5)
    assert np.argmax(out["normalized"]) == np.argmax(out["kernel"])
