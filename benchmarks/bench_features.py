"""Benchmark: hierarchical CNN features per image (masked forward + trace + guided-backprop localization + xyz).

    atgjax bench features [--quick] [--json benchmarks/results/features-<device>-<date>.json]

Ours: `jax.jit(jax.vmap(hierarchical_features))` over a batch of 227² CaffeNet views, N = (3, 3, 3) (39
features), in variants side by side (the "variant" field of each row):

- "windows": production (`hierarchical_features`: exact-window guided backprop batched over units,
  `atgjax.vision.guided_windows`, transposes "auto"); at the largest batch (on the CPU the largest up to 16) also
  the reference forms' knobs (`atgjax._reference.localisation.hierarchical_features_variant`): "windows matmul"
  (conv1 space-to-depth, the rest matmul + col2im: auto on the CPU), "windows bf16" (auto, bfloat16 transposed
  convolutions; error in pixels vs float32 reported), "windows s2d+conv" (auto elsewhere), "windows conv"
  (every transpose an XLA transposed convolution, conv1 lhs-dilated); the one equal to auto here is left out;
- "crops": the reference's per-unit receptive-field crops (`backprop="crops"`, session 1's path), batch 1 / 16 /
  125 (CPU: 1 / 16);
- stages at that batch: "stage forward" (masked forward only) and "stage forward+trace" (the reference with
  `backprop="none"`: no localization).

Each row reports ids agreement and the max pixel difference against the "crops" path (same device, same
inputs) as `vs_crops_ids` / `vs_crops_max_uv_px`. Optional variants stop once the run passes `BUDGET_S` (75 s,
env ATGJAX_FEATURES_BUDGET_S; the GPU run must stay near 90 s with compiles). Reference: the same trace in PyTorch
written the way a user would (`benchmarks/_torch_trace.py`: autograd, one backward per unit, guided-ReLU
`autograd.Function`), same device, same run. Inputs are synthetic (smooth random colour blobs, an elliptic
object mask, a tilted depth plane) and the weights the seeded default initialization.

Batches 1, 16, 125 (`--quick`: 131² views, batch 1 and 2, fewer repeats, to stay near a minute on 2 cores).
On the CPU the default path ("windows") runs at 1, 16 and 125 (at batches above 16 one timed run after the
warm-up: ~1 min per run there), "crops", the knobs and the stages only up to batch 16, and the PyTorch
reference at batch 1 only (it takes seconds per image there; rows at larger batches say so in their
`reference` field). Env ATGJAX_FEATURES_BATCHES="1,125" picks the batches. The masked input
(`hierarchical.masked_input`: the preprocessed image times the mask) is what the reference is fed too.
Goals (issue 3): GPU ≥ 10x PyTorch, ≤ 2 ms per image at batch 1, ≥ 10,000 images/s at batch 125;
2-core CPU ≤ 0.5 s per image.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks._common import block, case, device_name, report, time_fn

N_PER_LAYER = (3, 3, 3)
BUDGET_S = float(os.environ.get("ATGJAX_FEATURES_BUDGET_S", 75.0))  # optional variants skipped past this (s)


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
    from atgjax._reference.localisation import hierarchical_features_variant
    from atgjax.vision.hierarchical import hierarchical_features, masked_activations, masked_input

    t_start = time.perf_counter()
    on_cpu = device_name() == "cpu"
    batches = (1, 2) if quick else (1, 16, 125)
    if os.environ.get("ATGJAX_FEATURES_BATCHES"):  # e.g. "1": a batch-1 CPU timing while the machine is quiet
        batches = tuple(sorted(int(b) for b in os.environ["ATGJAX_FEATURES_BATCHES"].split(",")))
    repeats = 2 if quick else (3 if on_cpu else 10)
    size = 131 if quick else 227
    # The largest batch of the optional variants and stages: on the CPU at most 16 (batch 125 there is the
    # default path only: ~1 min per run).
    top = max([b for b in batches if b <= 16] or batches[:1]) if on_cpu else batches[-1]
    cpu_small = tuple(b for b in batches if b <= 16)
    params = init_params(jax.random.key(0), "caffenet", include_fc=False)
    camera = Camera.from_fovy(45.0, size, size)

    # (name, hierarchical_features_variant keywords (none: production), batches it runs at, required); optional
    # ones in priority order, leaving out the knob setting that equals "auto" on this platform (CPU: s2d + matmul,
    # else s2d + conv).
    knobs = [("windows matmul", dict(transpose=("s2d", "matmul", "matmul", "matmul", "matmul"))),
             ("windows bf16", dict(backward_dtype=jnp.bfloat16)),
             ("windows s2d+conv", dict(transpose=("s2d", "conv", "conv", "conv", "conv"))),
             ("windows conv", dict(transpose="conv"))]
    knobs = [k for k in knobs if k[0] != ("windows matmul" if on_cpu else "windows s2d+conv")]
    variants = [
        ("crops", dict(backprop="crops"), batches if not on_cpu else (batches[:1] if quick else cpu_small), True),
        ("windows", dict(), batches, True),
        ("stage forward+trace", dict(backprop="none"), (top,), False),
        *[(name, kw, (top,), False) for name, kw in knobs],
    ]
    fns = {}

    def fn_for(name, kw):
        if name not in fns:
            fn = hierarchical_features_variant if kw else hierarchical_features
            fns[name] = jax.jit(jax.vmap(lambda r, d, m: fn(params, r, d, m, camera, N_PER_LAYER, "caffenet", **kw)))
        return fns[name]

    forward_only = jax.jit(jax.vmap(lambda r, m: masked_activations(params, preprocess(r, "caffenet")[0], m,
                                                                    "caffenet")[0]))
    torch_run = None
    try:
        import torch

        from benchmarks._torch_trace import build

        torch_device = "cuda" if (not on_cpu and torch.cuda.is_available()) else "cpu"
        torch_run = build(params, "caffenet", torch_device)
        torch.set_grad_enabled(True)
    except ImportError:  # no PyTorch on this machine: ours only
        torch_device = None
    ref_label = f"PyTorch {torch.__version__ if torch_run else '-'} autograd (1 backward per unit)"
    ref_label_cpu_big = ref_label + ": run at batch 1 only on the CPU (see the batch-1 rows)"

    cases, skipped = [], []
    for batch in batches:
        rgb, depth, mask = _inputs(batch, size=size)
        rgb_j, depth_j, mask_j = jnp.asarray(rgb), jnp.asarray(depth), jnp.asarray(mask)
        ref = None
        if torch_run is not None and not (on_cpu and batch > 1):
            x = preprocess(rgb_j, "caffenet")
            lm = jax.vmap(lambda xi, mi: masked_activations(params, xi, mi, "caffenet")[1])(x, mask_j)
            x = jax.vmap(masked_input)(x, mask_j)  # the network input: 0 outside the mask
            imgs = torch.from_numpy(np.asarray(x).transpose(0, 3, 1, 2).copy()).to(torch_device)
            masks_t = [torch.from_numpy(np.array(lm[f"conv{j}"])).to(torch_device) for j in range(1, 6)]

            def run_ref():
                out = torch_run(imgs, masks_t, N_PER_LAYER)
                if torch_device == "cuda":
                    torch.cuda.synchronize()
                return out

            ref = time_fn(run_ref, repeats=1 if (quick or on_cpu) else 3, warmup=1)
            ref_out = run_ref()
        if batch == top:
            t = time_fn(lambda: block(forward_only(rgb_j, mask_j)), repeats=repeats, warmup=1)
            cases.append(case(f"features caffenet {size}² stage forward (masked forward only)", batch, t, "-", None,
                              variant="stage forward", per_image_s=t["median_s"] / batch))
        base = None  # the "crops" result at this batch, for agreement
        for name, kw, at, required in variants:
            if batch not in at:
                continue
            if not required and time.perf_counter() - t_start > BUDGET_S:
                skipped.append(f"{name} @ {batch}")
                continue
            fn = fn_for(name, kw)
            reps = 1 if (on_cpu and batch > 16) else repeats
            t = time_fn(lambda fn=fn: block(fn(rgb_j, depth_j, mask_j)), repeats=reps, warmup=1)
            hf = fn(rgb_j, depth_j, mask_j)
            extra = dict(variant=name, per_image_s=t["median_s"] / batch, images_per_s=batch / t["median_s"],
                         repeats=t["n"])
            if name == "crops":
                base = hf
            if kw.get("backprop") != "none":
                extra.update(n_features=int(hf.ids.shape[1]), valid_fraction=float(np.mean(np.asarray(hf.valid))))
                if ref is not None:
                    extra.update(ids_agreement=float(np.mean(np.all(ref_out["ids"] == np.asarray(hf.ids), axis=-1))),
                                 max_uv_diff_px=_uv_diff(ref_out["uv"], hf, ref_out["ids"]))
                if base is not None and name != "crops":
                    extra.update(vs_crops_ids=float(np.mean(np.all(np.asarray(base.ids) == np.asarray(hf.ids), -1))),
                                 vs_crops_max_uv_px=_uv_diff(np.asarray(base.uv), hf, np.asarray(base.ids)))
            if name == "windows bf16" and "windows" in fns:
                f32 = fns["windows"](rgb_j, depth_j, mask_j)
                extra.update(vs_float32_max_uv_px=_uv_diff(np.asarray(f32.uv), hf, np.asarray(f32.ids)))
            stage = name.startswith("stage")
            label = "-" if stage else (ref_label_cpu_big if (ref is None and torch_run and on_cpu) else ref_label)
            cases.append(case(f"features caffenet {size}² N=(3,3,3), {name}", batch, t, label,
                              None if stage else ref, **extra))
    return report("features", cases, json_out, torch_device=torch_device, skipped=skipped,
                  wall_s=time.perf_counter() - t_start,
                  goals="GPU: >= 10x PyTorch, <= 2 ms/image at batch 1, >= 10,000 images/s at batch 125; "
                        "CPU: <= 0.5 s/image")


def _uv_diff(uv_ref, hf, ids_ref) -> float:
    """Max |uv − uv_ref| (px) over features valid here whose ids agree (0 if none)."""
    same = np.all(np.asarray(hf.ids) == ids_ref, axis=-1) & np.asarray(hf.valid)
    if not same.any():
        return 0.0
    return float(np.max(np.abs(np.asarray(hf.uv) - uv_ref)[same]))
