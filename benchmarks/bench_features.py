"""Benchmark: hierarchical CNN features per image (masked forward + trace + guided-backprop localization + xyz).

    atgjax bench features [--quick] [--json benchmarks/results/features-<device>-<date>.json]

Ours: `jax.jit(jax.vmap(hierarchical_features))` over a batch of 227² CaffeNet views, N = (3, 3, 3) (39
features), receptive-field crops on (the default) and off ("whole grids"). Reference: the same trace in PyTorch
written the way a user would (`benchmarks/_torch_trace.py`: autograd, one backward per unit, guided-ReLU
`autograd.Function`), same device, same run. Inputs are synthetic (smooth random colour blobs, an elliptic
object mask, a tilted depth plane) and the weights the seeded default initialization.

Batches 1, 16, 125 (`--quick`: 131² views, batch 1 and 2, fewer repeats, to stay near a minute on 2 cores).
On the CPU the full run stops at batch 16, the whole-grid variant runs at batch 1 only and the reference at batch 1 and 2 (it takes seconds per
image there). Goals (issue 3): GPU ≥ 10x PyTorch, ≤ 2 ms per image at batch 1, ≥ 10,000 images/s at batch 125;
2-core CPU ≤ 0.5 s per image.
"""

from __future__ import annotations

import numpy as np

from benchmarks._common import block, case, device_name, report, time_fn

N_PER_LAYER = (3, 3, 3)


def _inputs(batch: int, seed: int = 0, size: int = 227):
    """rgb (B, H, W, 3) in [0, 1], depth (B, H, W) metres, mask (B, H, W) {0, 1}."""
    SIZE = size  # noqa: N806
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.arange(SIZE) + 0.5, np.arange(SIZE) + 0.5, indexing="ij")
    rgb = np.zeros((batch, SIZE, SIZE, 3), np.float32)
    for b in range(batch):
        img = np.full((SIZE, SIZE, 3), 0.4, np.float32)
        for _ in range(12):
            cy, cx = rng.uniform(30, SIZE - 30, 2)
            sigma = rng.uniform(6, 25)
            blob = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma ** 2))
            img += blob[..., None] * rng.uniform(-0.5, 0.5, 3)[None, None, :]
        rgb[b] = np.clip(img, 0, 1)
    cy, cx = SIZE / 2 + rng.uniform(-10, 10, (batch, 1, 1)), SIZE / 2 + rng.uniform(-10, 10, (batch, 1, 1))
    ry, rx = 0.31 * SIZE, 0.37 * SIZE
    mask = (((yy[None] - cy) / ry) ** 2 + ((xx[None] - cx) / rx) ** 2 < 1).astype(np.float32)
    depth = (0.6 + 0.0015 * (yy - SIZE / 2))[None].repeat(batch, 0).astype(np.float32)
    return rgb, depth, mask


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax
    import jax.numpy as jnp

    from atgjax.geometry import Camera
    from atgjax.vision import init_params, preprocess
    from atgjax.vision.hierarchical import hierarchical_features, masked_activations

    on_cpu = device_name() == "cpu"
    batches = (1, 2) if quick else ((1, 16) if on_cpu else (1, 16, 125))
    repeats = 2 if quick else (3 if on_cpu else 10)
    size = 131 if quick else 227
    params = init_params(jax.random.key(0), "caffenet", include_fc=False)
    camera = Camera.from_fovy(45.0, size, size)

    def make(crop):
        fn = jax.vmap(lambda r, d, m: hierarchical_features(params, r, d, m, camera, N_PER_LAYER, "caffenet",
                                                            crop=crop))
        return jax.jit(fn)

    ours = {True: make(True), False: make(False)}
    torch_run = None
    try:
        import torch

        from benchmarks._torch_trace import build

        torch_device = "cuda" if (not on_cpu and torch.cuda.is_available()) else "cpu"
        torch_run = build(params, "caffenet", torch_device)
        torch.set_grad_enabled(True)
    except ImportError:  # no PyTorch on this machine: ours only
        torch_device = None

    cases = []
    for batch in batches:
        rgb, depth, mask = _inputs(batch, size=size)
        rgb_j, depth_j, mask_j = jnp.asarray(rgb), jnp.asarray(depth), jnp.asarray(mask)
        results = {}
        for crop in (True, False):
            if crop is False and batch > 1 and (on_cpu or quick):
                continue  # whole-grid mode on 2 CPU cores at large batches: minutes, and not the fast path
            fn = ours[crop]
            t = time_fn(lambda: block(fn(rgb_j, depth_j, mask_j)), repeats=repeats, warmup=1)
            results[crop] = t
        hf = ours[True](rgb_j, depth_j, mask_j)
        ref = None
        agree = None
        if torch_run is not None and not (on_cpu and batch > 2):
            x = preprocess(rgb_j, "caffenet")
            lm = jax.vmap(lambda xi, mi: masked_activations(params, xi, mi, "caffenet")[1])(x, mask_j)
            imgs = torch.from_numpy(np.asarray(x).transpose(0, 3, 1, 2).copy()).to(torch_device)
            masks_t = [torch.from_numpy(np.array(lm[f"conv{j}"])).to(torch_device) for j in range(1, 6)]

            def run_ref():
                out = torch_run(imgs, masks_t, N_PER_LAYER)
                if torch_device == "cuda":
                    torch.cuda.synchronize()
                return out

            ref = time_fn(run_ref, repeats=1 if quick else 3, warmup=1)
            out = run_ref()
            agree = float(np.mean(np.all(out["ids"] == np.asarray(hf.ids), axis=-1)))
            uv_err = float(np.max(np.abs(out["uv"] - np.asarray(hf.uv))[np.asarray(hf.valid)]))
        per_image = results[True]["median_s"] / batch
        extra = dict(per_image_s=per_image, images_per_s=1.0 / per_image, n_features=int(hf.ids.shape[1]),
                     valid_fraction=float(np.mean(np.asarray(hf.valid))))
        if agree is not None:
            extra.update(ids_agreement=agree, max_uv_diff_px=uv_err)
        cases.append(case(f"features caffenet {size}² N=(3,3,3), RF crops", batch, results[True],
                          f"PyTorch {torch.__version__ if torch_run else '-'} autograd (1 backward per unit)",
                          ref, **extra))
        if False in results:
            cases.append(case(f"features caffenet {size}² N=(3,3,3), whole grids", batch, results[False],
                              "same PyTorch run", ref, per_image_s=results[False]["median_s"] / batch))
    return report("features", cases, json_out, torch_device=torch_device,
                  goals="GPU: >= 10x PyTorch, <= 2 ms/image at batch 1, >= 10,000 images/s at batch 125; "
                        "CPU: <= 0.5 s/image")
