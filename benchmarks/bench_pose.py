"""`atgjax bench pose`: per-frame cost of the pose estimation study (ICRA'17 §IV-A).

- features: hierarchical CNN features of one turntable frame, N5 = 30, N4 = 5, no conv3 (jitted
  `hierarchical_features`, warm). The paper reports about 3 s per frame on a GTX 780 for its aspect
  representation; that number is quoted as the reference ("reported", not measured here).
- matching: one observation's score against a memory of A aspects (K = 180 features each), for the
  normalized GGD (`atgjax.aspects.log_likelihood`) and the GGD kernel (`studies.pose_kernel`), beside a plain
  vectorized NumPy implementation of the kernel (same process, same device). The paper: "less than a second".

Frames come from a tiny synthetic turntable set rendered on the fly (MuJoCo, EGL).
"""

from __future__ import annotations

import tempfile

import numpy as np

from benchmarks._common import block, case, report, time_fn

PAPER_FEATURES_S = 3.0  # ICRA'17 §IV-B: "about 3 seconds on a desktop computer with the NVIDIA GTX 780"


def numpy_kernel_scores(z, mem, beta=0.1, c_q=0.1, w_q=1.0):
    """Reference: the GGD-kernel score of one observation against A memory aspects, NumPy.

    z: dict keys (K,) int (-1 invalid), feat (K, 4); mem: keys (A, K), feat (A, K, 4). Returns (A,).
    """
    zk, zf = z["keys"], z["feat"]
    out = np.empty(mem["keys"].shape[0])
    for a in range(mem["keys"].shape[0]):
        xk, xf = mem["keys"][a], mem["feat"][a]
        eq = (zk[:, None] == xk[None, :]) & (zk[:, None] >= 0)
        mz, mx = eq.any(1), eq.any(0)
        x_at_z = eq.astype(np.float64) @ xf
        rz, rxm, rx = zf[:, 0], x_at_z[:, 0], xf[:, 0]
        vz, vx = zk >= 0, xk >= 0
        t_obs = -(np.abs(rxm - rz) / np.maximum(rxm + rz, 1e-6)) ** beta
        t_x = -(np.abs(rx) / np.maximum(rx, 1e-6)) ** beta
        n_r = vz.sum() + (vx & ~mx).sum()
        log_r = (t_obs[vz].sum() + t_x[vx & ~mx].sum()) / max(n_r, 1)
        d = np.where(mz[:, None], zf[:, 1:] - x_at_z[:, 1:], 0.0)[mz]
        iu = np.triu_indices(len(d), 1)
        diff = np.abs(d[iu[1]] - d[iu[0]])
        log_q = -(diff / c_q) ** beta
        log_q = log_q.mean() if log_q.size else 0.0
        out[a] = log_r + w_q * log_q
    return out


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax
    import jax.numpy as jnp

    from atgjax.aspects import AspectBank, describe, log_likelihood
    from atgjax.data import TurntableSpec, generate_turntable, load_frame, scan_dataset
    from atgjax.studies.pose_features import extract_aspects, prepare_frame
    from atgjax.studies.pose_kernel import kernel_scores, memory_descriptors
    from atgjax.vision import resolve_weights

    sizes = (67,) if quick else (99, 227)
    memory_sizes = (96,) if quick else (96, 384)
    spec = TurntableSpec(categories=("mug", "box"), instances_per_category=1, frames_per_turn=10, label_every=5)
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        manifest = generate_turntable(tmp, spec)
        frames = [load_frame(r) for r in scan_dataset(tmp).records][:4]
    params, identity = resolve_weights(None, "caffenet", include_fc=False)
    for s in sizes:
        prepared = [prepare_frame(f, s, focal_px=manifest["camera"]["focal_px"], full_size=(spec.width, spec.height))
                    for f in frames]
        aspects, feats, seconds = extract_aspects(params, prepared, n_per_layer=(30, 5, 0))
        # seconds[0] includes the compile; the rest are warm single-frame calls.
        warm = sorted(seconds[1:])
        ours = {"first_s": seconds[0], "median_s": float(np.median(warm)), "p99_s": warm[-1]}
        ref = {"median_s": PAPER_FEATURES_S}
        cases.append(case(f"features/frame {s}px N=(30,5,0)", f"{s}x{s}", ours, "paper GTX 780 (reported)", ref,
                          reference_measured=False))
    k = aspects[0].num_features
    for a in memory_sizes:
        mem_aspects = [aspects[i % len(aspects)] for i in range(a)]
        bank = AspectBank.from_aspects(mem_aspects, capacity=a)
        memory = memory_descriptors(mem_aspects)
        obs = aspects[1]
        stack = jax.tree_util.tree_map(lambda x: x[None], obs)
        t_norm = time_fn(lambda: block(log_likelihood(obs, bank)), repeats=5)
        t_kern = time_fn(lambda: block(kernel_scores(stack, memory)), repeats=5)
        dz = describe(obs)
        z = {"keys": np.asarray(dz.keys), "feat": np.asarray(dz.feat, np.float64)}
        mem_np = {"keys": np.asarray(memory[0].keys).T, "feat": np.moveaxis(np.asarray(memory[0].feat, np.float64), -1, 0)}
        ref_out = numpy_kernel_scores(z, mem_np)
        np.testing.assert_allclose(np.asarray(kernel_scores(stack, memory))[0], ref_out, rtol=2e-3, atol=2e-3)
        t_ref = time_fn(lambda: numpy_kernel_scores(z, mem_np), repeats=3 if quick else 5)
        cases.append(case(f"matching/frame kernel A={a}", f"A={a},K={k}", t_kern, "numpy kernel", t_ref))
        cases.append(case(f"matching/frame normalized A={a}", f"A={a},K={k}", t_norm, "numpy kernel", t_ref))
    return report("pose", cases, json_out, weights=identity["source"],
                  note="features reference = the paper's reported ~3 s/frame (GTX 780), not measured here; "
                       "matching reference = plain NumPy GGD kernel, same run")
