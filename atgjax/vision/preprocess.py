"""Turn RGB images in [0, 1] into the input each AlexNet variant expects.

- caffenet: ×255, RGB → BGR, minus the ImageNet mean pixel (B, G, R) = (104.00699, 116.66877, 122.67892)
  (the per-channel average of Caffe's `ilsvrc_2012_mean.npy`, as Yosinski's deep-visualization toolbox uses).
- torchvision: (x − mean) / std with mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225), RGB.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from atgjax.vision.alexnet import arch_spec

CAFFE_MEAN_BGR = (104.00699, 116.66877, 122.67892)
TORCHVISION_MEAN_RGB = (0.485, 0.456, 0.406)
TORCHVISION_STD_RGB = (0.229, 0.224, 0.225)


def preprocess(images_rgb01: jax.Array, arch: str = "caffenet", size: tuple[int, int] | str | None = None) -> jax.Array:
    """RGB images in [0, 1] → network-ready input for `conv_activations`.

    Args:
      images_rgb01: (B, H, W, 3) or (H, W, 3) float RGB in [0, 1].
      arch: "caffenet" or "torchvision".
      size: None keeps H, W (the conv layers work at any size ≥ 63, and masks stay aligned with the image);
        "native" resizes to the size the weights were trained at (227² caffenet, 224² torchvision);
        or an explicit (H, W). Resizing is bilinear with antialiasing.

    Returns:
      (B, H', W', 3) float32 (a leading batch axis is added for a single image).
    """
    spec = arch_spec(arch)
    x = jnp.asarray(images_rgb01, jnp.float32)
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"images_rgb01: expected shape (B, H, W, 3) or (H, W, 3), got {tuple(x.shape)}")
    if isinstance(size, str):
        if size != "native":
            raise ValueError(f"size: expected None, 'native' or (H, W), got {size!r}")
        size = spec.input_size
    if size is not None and tuple(size) != tuple(x.shape[1:3]):
        x = jax.image.resize(x, (x.shape[0], int(size[0]), int(size[1]), 3), "linear", antialias=True)
    if arch == "caffenet":
        mean = jnp.asarray(CAFFE_MEAN_BGR, jnp.float32)
        return x[..., ::-1] * jnp.float32(255.0) - mean[None, None, None, :]
    mean = jnp.asarray(TORCHVISION_MEAN_RGB, jnp.float32)
    std = jnp.asarray(TORCHVISION_STD_RGB, jnp.float32)
    return (x - mean[None, None, None, :]) / std[None, None, None, :]
