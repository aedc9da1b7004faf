"""`atgjax bench likelihood`: log p(z|x) of one 39-feature observation against n aspects.

Ours (jitted, over an `AspectBank`) beside a vectorized NumPy reference (chunked over aspects) and, for
n <= 10^3, a plain Python loop over dicts keyed by tuples; same process, same device. The production forms
(`atgjax.aspects.likelihood.IMPLS`: "obs", "search+gather", "flat") and the alternatives kept as references
(`atgjax._reference.likelihood_variants.VARIANTS`: other matchings / pose-pair sums) are timed side by side,
each with its max relative error vs NumPy (rows "loglik[<impl>]_vs_numpy", `production` true or false), plus
the host's per-call floor (a jitted x + 1). Sizes n = 31, 10^3, 10^4, 10^5 (quick: 31, 10^3, 10^4; NumPy at 10^5 only in the full run).
The random bank shares few tuples with the observation (at most 9 to 15 of 39 per slot); the worst case
for the CPU default's pair compaction, every slot holding all 39 of the observation's tuples, is timed
at n = 31 too ("loglik_all_matched_vs_numpy").
"""

from __future__ import annotations

import math
import time
from itertools import combinations

import numpy as np

from benchmarks._common import block, case, report, time_fn

N5 = N4 = N3 = 3
K = N5 + N5 * N4 + N5 * N4 * N3  # 39
N_FRAMES = 4  # shoulders and palms
VOCAB = 12  # filters drawn per layer from a small vocabulary, so tuples partly overlap


def random_trees(rng, n, invalid_frac=0.1):
    """n hierarchical feature trees (breadth-first slot order) as NumPy arrays; metres, camera frame."""
    ids = np.full((n, K, 3), -1, np.int32)
    f5 = np.argsort(rng.random((n, VOCAB)), axis=1)[:, :N5]
    f4 = np.argsort(rng.random((n, N5, VOCAB)), axis=2)[:, :, :N4]
    f3 = np.argsort(rng.random((n, N5, N4, VOCAB)), axis=3)[:, :, :, :N3]
    ids[:, :N5, 0] = f5
    s = N5
    ids[:, s:s + N5 * N4, 0] = np.repeat(f5, N4, axis=1)
    ids[:, s:s + N5 * N4, 1] = f4.reshape(n, -1)
    s += N5 * N4
    ids[:, s:, 0] = np.repeat(f5, N4 * N3, axis=1)
    ids[:, s:, 1] = np.repeat(f4.reshape(n, -1), N3, axis=1)
    ids[:, s:, 2] = f3.reshape(n, -1)
    centre = rng.normal(size=(n, 1, 3)) * 0.1 + np.array([0.0, 0.0, -0.8])
    xyz = centre + rng.normal(size=(n, K, 3)) * 0.05
    response = rng.gamma(2.0, 1.0, size=(n, K))
    valid = rng.random((n, K)) >= invalid_frac
    valid[:, 0] = True
    frames = rng.normal(size=(n, N_FRAMES, 3)) * 0.3
    force = rng.normal(size=(n, 3)) * 5.0
    force_valid = rng.random(n) < 0.5
    return dict(ids=ids, response=response.astype(np.float32), xyz=xyz.astype(np.float32), valid=valid,
                frames=frames.astype(np.float32), force=force.astype(np.float32), force_valid=force_valid)


def stacked_aspect(d):
    """The NumPy dict as a stacked `Aspect` (centroid = mean valid xyz)."""
    from atgjax.aspects import Aspect, level_from_ids

    n = d["ids"].shape[0]
    v = d["valid"]
    xyz = np.where(v[..., None], d["xyz"], 0.0).astype(np.float32)
    resp = np.where(v, d["response"], 0.0).astype(np.float32)
    centroid = (xyz.sum(1) / np.maximum(v.sum(1), 1)[:, None]).astype(np.float32)
    return Aspect(ids=d["ids"], level=np.asarray(level_from_ids(d["ids"])), response=resp, xyz=xyz, valid=v,
                  centroid=centroid, frames_xyz=d["frames"], frames_valid=np.ones((n, N_FRAMES), bool),
                  force=np.where(d["force_valid"][:, None], d["force"], 0.0).astype(np.float32),
                  force_valid=d["force_valid"], proprio=np.zeros((n, 0, 3), np.float32),
                  proprio_valid=np.zeros((n, 0), bool))


# ---------------------------------------------------------------- references (ICRA'17 eqs. 1-8)

BETA, C_Q, C_L, C_F, EPS = 0.1, 0.1, 0.1, 1.0, 1e-6
EMPTY = 10.0  # an empty pose / location / force set scores GGD(EMPTY * alpha; alpha) (see atgjax.aspects.likelihood)


def _empty(alpha):
    return -(EMPTY ** BETA) - math.log(2.0 * alpha * math.gamma(1.0 / BETA) / BETA)


def _numpy_prepare(d):
    ids = d["ids"].astype(np.int64) + 1
    keys = np.where(d["valid"], (ids[..., 0] << 20) | (ids[..., 1] << 10) | ids[..., 2], -1)
    v = d["valid"]
    xyz = np.where(v[..., None], d["xyz"], 0.0)
    resp = np.where(v, d["response"], 0.0)
    centroid = xyz.sum(1) / np.maximum(v.sum(1), 1)[:, None]
    loc = np.linalg.norm(d["frames"] - centroid[:, None, :], axis=-1)
    return keys, resp, xyz, loc, np.where(d["force_valid"][:, None], d["force"], 0.0), d["force_valid"]


def numpy_loglik(obs, bank, chunk=1024):
    """Vectorized NumPy reference: (n,) log p(z|x); obs is a dict of one aspect (leading axis 1)."""
    log_zu = math.log(2.0) + math.lgamma(1.0 / BETA) - math.log(BETA)
    kz, rz, xz, lz, fz, fvz = (a[0] for a in _numpy_prepare(obs))
    kx_all, rx_all, xx_all, lx_all, fx_all, fvx_all = _numpy_prepare(bank)
    iu, ju = np.triu_indices(kz.shape[0], 1)
    out = []
    for s in range(0, kx_all.shape[0], chunk):
        kx, rx, xx = kx_all[s:s + chunk], rx_all[s:s + chunk], xx_all[s:s + chunk]
        eq = (kz[None, :, None] == kx[:, None, :]) & (kz[None, :, None] >= 0)  # (n, Kz, Kx)
        m = eq.any(2)
        rxm = np.einsum("nij,nj->ni", eq, rx)
        xxm = np.einsum("nij,njc->nic", eq, xx)
        vz, vx = kz >= 0, kx >= 0
        a = np.maximum(rxm + rz[None], EPS)
        t_obs = -(np.abs(rxm - rz[None]) / a) ** BETA - np.log(a)
        ax = np.maximum(rx, EPS)
        t_x = -(np.abs(rx) / ax) ** BETA - np.log(ax)
        axm = np.maximum(rxm, EPS)
        t_xm = -(np.abs(rxm) / axm) ** BETA - np.log(axm)
        n_r = vz.sum() + vx.sum(1) - m.sum(1)
        s_r = (t_obs * vz[None]).sum(1) + (t_x * vx).sum(1) - (t_xm * m).sum(1) - n_r * log_zu
        log_r = np.where(n_r > 0, s_r / np.maximum(n_r, 1), 0.0)
        delta = np.where(m[..., None], xz[None] - xxm, 0.0)
        d = np.abs(delta[:, iu, :] - delta[:, ju, :]) / C_Q
        pm = m[:, iu] & m[:, ju]
        s_q = ((d ** BETA).sum(2) * pm).sum(1)
        n_m = m.sum(1)
        n_q = 3 * (n_m * (n_m - 1) // 2)
        log_q = np.where(n_q > 0, (-s_q - n_q * (log_zu + math.log(C_Q))) / np.maximum(n_q, 1), _empty(C_Q))
        lx = lx_all[s:s + chunk]
        has_l = (vz.sum() > 0) & (vx.sum(1) > 0)
        log_l = np.where(has_l, -((np.abs(lx - lz[None]) / C_L) ** BETA).mean(1) - (log_zu + math.log(C_L)),
                         _empty(C_L))
        fx, fvx = fx_all[s:s + chunk], fvx_all[s:s + chunk]
        log_f = np.where(fvx & fvz, -((np.abs(fx - fz[None]) / C_F) ** BETA).mean(1) - (log_zu + math.log(C_F)),
                         np.where(fvx | fvz, _empty(C_F), 0.0))
        out.append(log_r + log_q + log_l + log_f)
    return np.concatenate(out)


def _as_dicts(d):
    """Per aspect: ({tuple: r}, {tuple: xyz}, [distances], force or None)."""
    out = []
    for i in range(d["ids"].shape[0]):
        r, p = {}, {}
        for k in range(K):
            if d["valid"][i, k]:
                t = tuple(int(v) for v in d["ids"][i, k])
                r[t] = float(d["response"][i, k])
                p[t] = [float(v) for v in d["xyz"][i, k]]
        cen = [sum(p[t][c] for t in p) / len(p) for c in range(3)]
        loc = [math.dist(cen, [float(v) for v in d["frames"][i, f]]) for f in range(N_FRAMES)]
        force = [float(v) for v in d["force"][i]] if d["force_valid"][i] else None
        out.append((r, p, loc, force))
    return out


def python_loglik(obs_dict, bank_dicts):
    """Plain Python loop reference over dicts keyed by tuples."""
    g = math.gamma(1.0 / BETA)

    def ggd(y, a):
        return -(abs(y) / a) ** BETA - math.log(2.0 * a * g / BETA)

    rz, pz, lz, fz = obs_dict
    out = []
    for rx, px, lx, fx in bank_dicts:
        union = set(rz) | set(rx)
        terms = [ggd(rx.get(t, 0.0) - rz.get(t, 0.0), max(rx.get(t, 0.0) + rz.get(t, 0.0), EPS)) for t in union]
        total = sum(terms) / len(terms) if terms else 0.0
        common = [t for t in rz if t in rx]
        pose = [ggd((px[a][c] - px[b][c]) - (pz[a][c] - pz[b][c]), C_Q)
                for a, b in combinations(common, 2) for c in range(3)]
        total += sum(pose) / len(pose) if pose else _empty(C_Q)
        total += sum(ggd(x - z, C_L) for x, z in zip(lx, lz)) / len(lz)
        if fx is not None and fz is not None:
            total += sum(ggd(x - z, C_F) for x, z in zip(fx, fz)) / 3.0
        elif fx is not None or fz is not None:
            total += _empty(C_F)
        out.append(total)
    return np.asarray(out)


def _timed_once(fn):
    """(value, {"median_s", "first_s", ...}) of one call (for the slow references)."""
    t0 = time.perf_counter()
    value = fn()
    dt = time.perf_counter() - t0
    return value, {"first_s": dt, "median_s": dt, "p99_s": dt, "min_s": dt, "n": 1}


def _all_matched_case(rng, obs_np, obs, n, impl):
    """The default impl and NumPy on a bank whose every slot holds all of the observation's tuples (the
    observation's features moved by 2 cm noise, in shuffled order): every pose pair counts."""
    from atgjax.aspects import AspectBank, log_likelihood

    bank_np = random_trees(rng, n, invalid_frac=0.0)
    order = np.argsort(rng.random((n, K)), axis=1)
    bank_np["ids"] = obs_np["ids"][0][order]
    bank_np["xyz"] = (obs_np["xyz"][0][order] + rng.normal(size=(n, K, 3)) * 0.02).astype(np.float32)
    bank = AspectBank.from_stacked(stacked_aspect(bank_np), n)
    fn = lambda: block(log_likelihood(obs, bank, impl=impl))  # noqa: E731
    t = time_fn(fn, repeats=20, warmup=3, min_time_s=0.3)
    ref = time_fn(lambda: numpy_loglik(obs_np, bank_np), repeats=10, warmup=1)
    ref_val = numpy_loglik(obs_np, bank_np)
    val = np.asarray(log_likelihood(obs, bank, impl=impl), np.float64)
    err = float(np.max(np.abs(val - ref_val) / np.abs(ref_val)))
    return case("loglik_all_matched_vs_numpy", n, t, "numpy_vectorized", ref, max_rel_err=err, impl=impl,
                features=K, matched_per_slot=K)


def main(quick: bool = False, json_out: str | None = None) -> dict:
    """Every likelihood form (production `IMPLS` and the references' `VARIANTS`) side by side at each size, each
    with its max relative error vs the NumPy reference; "loglik_vs_numpy" rows are the default impl="auto"."""
    import jax
    import jax.numpy as jnp

    from atgjax._reference import likelihood_variants as variants
    from atgjax.aspects import AspectBank
    from atgjax.aspects import likelihood as lk

    rng = np.random.default_rng(0)
    sizes = [31, 1000, 10_000] if quick else [31, 1000, 10_000, 100_000]
    obs_np = random_trees(rng, 1, invalid_frac=0.0)
    obs_np["force_valid"][:] = True
    obs = jax.tree.map(lambda x: jnp.asarray(x[0]), stacked_aspect(obs_np))
    auto_of = lambda n: lk._resolve_impl("auto", n).name  # noqa: E731  (per bank size: see AUTO_SMALL_BANK)
    # "flat+dense" only shows what the CPU form's pair compaction saves: timed on the CPU only (keeps the GPU run
    # short); every production form is timed on every backend
    cpu_only = ("flat+dense",)
    impls = [i for i in variants.NAMES if jax.default_backend() == "cpu" or i not in cpu_only]
    log_likelihood = variants.log_likelihood  # production and reference names
    cases, failed = [], []
    # The per-call floor of this host: a trivial jitted x + 1 on a pre-placed array.
    plus_one = jax.jit(lambda v: v + 1)
    x0 = jnp.zeros((31,), jnp.float32)
    floor = time_fn(lambda: block(plus_one(x0)), repeats=50, warmup=3, min_time_s=0.3)
    cases.append(case("dispatch_floor_jit_x_plus_1", 31, floor, "none", None))
    for n in sizes:
        bank_np = random_trees(rng, n)
        # make a quarter of the bank share the observation's conv5 filters (more tuple matches)
        share = rng.random(n) < 0.25
        bank_np["ids"][share, :, 0] = np.where(bank_np["ids"][share, :, 0] >= 0,
                                               obs_np["ids"][0, :, 0][None, :], -1)
        t0 = time.perf_counter()
        bank = AspectBank.from_stacked(stacked_aspect(bank_np), n)
        block(bank)
        build_s = time.perf_counter() - t0
        ref = None
        ref_val = None
        if not (quick and n > 10_000):
            if n >= 10_000:
                ref_val, ref = _timed_once(lambda: numpy_loglik(obs_np, bank_np))
            else:
                ref = time_fn(lambda: numpy_loglik(obs_np, bank_np), repeats=10, warmup=1)
                ref_val = numpy_loglik(obs_np, bank_np)
        rows = {}
        for impl in impls:
            fn = lambda impl=impl: block(log_likelihood(obs, bank, impl=impl))  # noqa: E731
            try:
                t1 = time.perf_counter()
                fn()  # compile + run
                first = time.perf_counter() - t1
                t1 = time.perf_counter()
                fn()
                once = time.perf_counter() - t1
                repeats = max(3, min(20 if n <= 10_000 else 10, int(1.5 / max(once, 1e-6))))  # ~1.5 s at most
                t = time_fn(fn, repeats=repeats, warmup=3, min_time_s=0.3 if n <= 1000 else 0.0)
                t["first_s"] = first  # so compile_s = the first call minus the median
                val = np.asarray(log_likelihood(obs, bank, impl=impl), np.float64)
            except Exception as e:  # one impl failing to compile on a backend must not lose the others
                print(f"[likelihood] impl {impl} n={n} failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
                failed.append({"impl": impl, "size": n, "error": f"{type(e).__name__}: {str(e)[:1000]}"})
                continue
            err = None if ref_val is None else float(np.max(np.abs(val - ref_val) / np.abs(ref_val)))
            rows[impl] = (t, val, err)
            cases.append(case(f"loglik[{impl}]_vs_numpy", n, t, "numpy_vectorized", ref, max_rel_err=err,
                              impl=impl, production=impl in lk.IMPLS, features=K))
        auto = auto_of(n)
        if auto not in rows:
            continue
        t, val, err = rows[auto]
        cases.append(case("loglik_vs_numpy", n, t, "numpy_vectorized", ref, bank_build_s=build_s,
                          max_rel_err=err, impl=auto, features=K))
        if n <= (31 if quick else 1000):
            obs_d, bank_d = _as_dicts(obs_np)[0], _as_dicts(bank_np)
            py = time_fn(lambda: python_loglik(obs_d, bank_d), repeats=3, warmup=1)
            py_err = float(np.max(np.abs(val - python_loglik(obs_d, bank_d)) / np.abs(val)))
            cases.append(case("loglik_vs_python_loop", n, t, "python_loop", py, max_rel_err=py_err, impl=auto,
                              features=K))
        if n == 31:
            # its own generator: the random banks of the other sizes stay those of earlier runs
            cases.append(_all_matched_case(np.random.default_rng(1), obs_np, obs, n, auto))
    best = {}
    for row in cases:
        if row.get("impl") and row["case"].startswith("loglik["):
            if row["size"] not in best or row["ours_s"] < best[row["size"]][1]:
                best[row["size"]] = (row["impl"], row["ours_s"])
    for size, (impl, sec) in sorted(best.items()):
        # auto should be the fastest form; a reference winning here is a reason to revisit AUTO_IMPL
        print(f"[likelihood] fastest impl at n={size}: {impl} ({sec * 1e3:.3f} ms); auto: {auto_of(size)}", flush=True)
    return report("likelihood", cases, json_out, quick=quick, auto_impl={n: auto_of(n) for n in sizes}, failed_impls=failed,
                  fastest_impl={str(k): v[0] for k, v in best.items()})


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
