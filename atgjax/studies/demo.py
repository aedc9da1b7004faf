"""The interim main job: weights → conv activations of a synthetic image → a saved picture.

    atgjax demo --out results/demo
    atgjax run configs/demo.yaml --set arch=torchvision

Resolves the AlexNet weights (config `weights` → `$ATGJAX_WEIGHTS` → the seeded, untrained default), renders a
synthetic tabletop-like RGB image (a few coloured shapes on a textured background), runs the plain and the masked
forward pass (ICRA'17 §III-A; the mask is a box around one object), and saves a PNG: the image and mask, then per
conv layer the mean activation map and the strongest channels, plain above masked.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from atgjax.utils.config import deep_merge


def default_config() -> dict[str, Any]:
    """Every knob of the demo."""
    return {
        "experiment": "demo",
        "arch": "caffenet",  # "caffenet" | "torchvision"
        "weights": None,  # path to a weights file; None: $ATGJAX_WEIGHTS, then the embedded seeded default
        "image_size_px": 227,  # square synthetic image side (>= 63)
        "seed": 0,  # synthetic image layout
        "n_channels_shown": 4,  # strongest channels drawn per layer
        "mask_box_px": [60, 150, 40, 140],  # [row0, row1, col0, col1) of the masked forward pass's box
        "dpi": 110,
    }


def synthetic_image(size: int, seed: int) -> np.ndarray:
    """(size, size, 3) float32 RGB in [0, 1]: a smooth textured table with three coloured shapes."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:size, 0:size].astype(np.float32) / size
    image = 0.55 + 0.08 * np.sin(2 * np.pi * (3 * u + 5 * v))[..., None] * np.array([1.0, 0.9, 0.7], np.float32)
    colours = rng.uniform(0.1, 1.0, size=(3, 3)).astype(np.float32)
    # a disc, a square and a bar at fixed places (the default mask box encloses the disc)
    disc = (u - 0.42) ** 2 + (v - 0.45) ** 2 < 0.12 ** 2
    square = (np.abs(u - 0.78) < 0.09) & (np.abs(v - 0.3) < 0.09)
    bar = (np.abs(u - 0.6) < 0.25) & (np.abs(v - 0.82) < 0.04)
    for region, colour in zip((disc, square, bar), colours):
        image[region] = colour
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def run_from_config(config: dict[str, Any], out_dir) -> dict[str, Any]:
    """Run the demo; writes `activations.png` and `summary.json` into `out_dir`.

    Returns:
      {"picture": path of the PNG, "summary": path of the JSON, "weights": identity dict, "layers": {name: shape},
       "headline": one line for the CLI}.
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    import jax
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from atgjax import vision
    from atgjax.utils.io import atomic_write_bytes, atomic_write_json

    cfg = deep_merge(default_config(), dict(config), strict=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    arch, size = cfg["arch"], int(cfg["image_size_px"])
    params, identity = vision.resolve_weights(cfg["weights"], arch=arch, include_fc=False)

    rgb = synthetic_image(size, int(cfg["seed"]))
    r0, r1, c0, c1 = (int(x) for x in cfg["mask_box_px"])
    mask = np.zeros((1, size, size), np.float32)
    mask[:, r0:r1, c0:c1] = 1.0
    forward = jax.jit(vision.conv_activations, static_argnames=("arch", "dtype"))
    images = vision.preprocess(jnp.asarray(rgb)[None], arch)
    t0 = time.perf_counter()
    plain = jax.block_until_ready(forward(params, images, arch=arch))
    compile_and_run_s = time.perf_counter() - t0
    masked = jax.block_until_ready(forward(params, images, arch=arch, mask=jnp.asarray(mask)))

    n_show = int(cfg["n_channels_shown"])
    n_cols = 1 + n_show
    layers = vision.CONV_LAYERS
    fig, axes = plt.subplots(2 * len(layers) + 1, n_cols, figsize=(1.9 * n_cols, 1.9 * (2 * len(layers) + 1)))
    for ax in axes.ravel():
        ax.axis("off")
    axes[0, 0].imshow(rgb)
    axes[0, 0].set_title("synthetic image", fontsize=7)
    axes[0, 1].imshow(rgb * mask[0][..., None])
    axes[0, 1].set_title("masked region", fontsize=7)
    label = "TRAINED" if identity["trained"] else "UNTRAINED (seeded default)"
    axes[0, 2 if n_cols > 2 else 1].text(0, 0.5, f"{arch} weights: {label}\nsha256 {identity['sha256'][:16]}",
                                         fontsize=7, va="center")
    for li, name in enumerate(layers):
        for row, (kind, acts) in enumerate((("plain", plain), ("masked", masked))):
            a = np.asarray(acts[name][0])
            ax_row = axes[1 + 2 * li + row]
            ax_row[0].imshow(a.mean(axis=-1), cmap="viridis")
            ax_row[0].set_title(f"{name} {kind}: mean of {a.shape[-1]}", fontsize=6)
            top = np.argsort(-np.asarray(plain[name][0]).max(axis=(0, 1)))[:n_show]
            for k, ch in enumerate(top):
                ax_row[1 + k].imshow(a[..., ch], cmap="magma", vmin=0.0,
                                     vmax=max(float(np.asarray(plain[name][0, ..., ch]).max()), 1e-6))
                ax_row[1 + k].set_title(f"ch {int(ch)}", fontsize=6)
    fig.suptitle(f"atgjax demo: {arch} conv1-conv5 post-ReLU activations ({label})", fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=int(cfg["dpi"]))
    plt.close(fig)
    picture = atomic_write_bytes(out_dir / "activations.png", buf.getvalue())

    layer_shapes = {name: list(plain[name].shape) for name in layers}
    stats = {name: {"mean": float(jnp.mean(plain[name])), "active_fraction": float(jnp.mean(plain[name] > 0)),
                    "masked_mean": float(jnp.mean(masked[name]))} for name in layers}
    summary = {"config": cfg, "weights": identity, "layers": layer_shapes, "stats": stats,
               "first_call_s": compile_and_run_s, "device": str(jax.devices()[0].platform)}
    summary_path = atomic_write_json(out_dir / "summary.json", summary)
    headline = f"demo: {arch} weights {label}; conv5 {layer_shapes['conv5']}; picture {picture}"
    return {"picture": str(picture), "summary": str(summary_path), "weights": identity, "layers": layer_shapes,
            "headline": headline}
