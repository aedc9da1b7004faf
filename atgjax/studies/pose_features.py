"""Per-frame inputs of the pose study: square network-sized crops with their intrinsics, hierarchical
features -> aspects (ICRA'17 §III-A/B, N5 = 30, N4 = 5, no conv3), and the baselines' global descriptors.

A Washington crop (H, W) is padded to a square (object centred, RGB edge-replicated, depth edge-replicated,
mask 0), then resized to `input_size`² (bilinear for RGB, nearest for depth and mask). The pinhole
intrinsics follow: the full frame's principal point shifted by the crop's `loc` and the padding, everything
scaled by input_size / side.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.geometry.camera import Camera


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """One frame ready for the network.

    Attributes:
      rgb: (S, S, 3) float32 in [0, 1].
      depth: (S, S) float32 metres (holes already filled).
      mask: (S, S) float32 in {0, 1}, dilated by `mask_dilate_px` (the masked forward pass).
      camera: intrinsics of the S x S image.
      point_mask: (S, S) float32 in {0, 1}, the undilated object mask (pixels that may localize a feature).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    camera: Camera
    point_mask: np.ndarray


def prepare_frame(frame, input_size: int, *, focal_px: float, full_size=(640, 480), mask_dilate_px: int = 2):
    """Square, resize and dilate one `WashingtonFrame` (see the module docstring).

    Args:
      frame: `atgjax.data.WashingtonFrame` (depth filled).
      input_size: S, the network input side in pixels (>= 67 for caffenet).
      focal_px: focal length of the full frame, pixels.
      full_size: (width, height) of the full frame the crop was cut from.
      mask_dilate_px: dilation of the object mask at the S x S resolution (the paper dilates it).

    Returns:
      `PreparedFrame`.
    """
    from PIL import Image
    from scipy import ndimage

    h, w = frame.rgb.shape[:2]
    side = max(h, w)
    pad_y, pad_x = (side - h) // 2, (side - w) // 2
    pads = ((pad_y, side - h - pad_y), (pad_x, side - w - pad_x))
    rgb = np.pad(frame.rgb, pads + ((0, 0),), mode="edge")
    depth = np.pad(frame.depth, pads, mode="edge")
    mask = np.pad(frame.mask.astype(np.uint8), pads)
    s = int(input_size)
    rgb_s = np.asarray(Image.fromarray((rgb * 255).round().astype(np.uint8)).resize((s, s), Image.BILINEAR),
                       np.float32) / np.float32(255.0)
    depth_s = np.asarray(Image.fromarray(depth.astype(np.float32), mode="F").resize((s, s), Image.NEAREST), np.float32)
    point_s = np.asarray(Image.fromarray(mask * 255).resize((s, s), Image.NEAREST)) > 0
    mask_s = point_s
    if mask_dilate_px > 0:
        mask_s = ndimage.binary_dilation(point_s, iterations=int(mask_dilate_px))
    scale = s / side
    cx = (full_size[0] / 2.0 - float(frame.loc[0]) + pad_x) * scale
    cy = (full_size[1] / 2.0 - float(frame.loc[1]) + pad_y) * scale
    f = float(focal_px) * scale
    cam = Camera(fx=jnp.float32(f), fy=jnp.float32(f), cx=jnp.float32(cx), cy=jnp.float32(cy), width=s, height=s)
    return PreparedFrame(rgb=rgb_s, depth=depth_s, mask=mask_s.astype(np.float32), camera=cam,
                         point_mask=point_s.astype(np.float32))


def extract_aspects(params, prepared, *, n_per_layer=(30, 5, 0), arch="caffenet", feature_fn=None, batch: int = 1):
    """Hierarchical CNN features of every frame -> `Aspect`s (no robot frames: no location descriptor).

    Args:
      params: AlexNet parameters.
      prepared: sequence of `PreparedFrame` (all the same size).
      n_per_layer: (N5, N4, N3); the paper's pose study uses (30, 5, 0).
      arch: "caffenet" or "torchvision".
      feature_fn: the feature extractor, default `atgjax.vision.hierarchical_features` (jitted here); a test
        double may be passed (same signature, `point_mask` keyword included).
      batch: frames per call; > 1 vmaps the extractor over frames (for accelerators). The last batch is
        padded by repeating a frame, so shapes never change.

    Returns:
      (aspects list, features list (HierarchicalFeatures, host NumPy), seconds per frame list: the time of
      each call divided by the frames it held).
    """
    from atgjax.aspects import Aspect

    n_per_layer = tuple(int(n) for n in n_per_layer)
    if feature_fn is None:
        from atgjax.vision import hierarchical_features as feature_fn
    one = functools.partial(feature_fn, n_per_layer=n_per_layer, arch=arch)

    def call(p, rgb, depth, mask, camera, point_mask):
        return one(p, rgb, depth, mask, camera, point_mask=point_mask)

    batch = max(1, int(batch))
    fn = jax.jit(call) if batch == 1 else jax.jit(jax.vmap(call, in_axes=(None, 0, 0, 0, 0, 0)))
    conv_params = {k: v for k, v in params.items() if k.startswith("conv")}
    aspects, feats, seconds = [], [], []
    for i in range(0, len(prepared), batch):
        chunk = list(prepared[i:i + batch])
        n_real = len(chunk)
        chunk += [chunk[-1]] * (batch - n_real) if batch > 1 else []
        fields = [np.stack([getattr(p, k) for p in chunk]) for k in ("rgb", "depth", "mask", "point_mask")]
        cams = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[p.camera for p in chunk])
        if batch == 1:
            fields, cams = [f[0] for f in fields], chunk[0].camera
        t0 = time.perf_counter()
        out = fn(conv_params, *(jnp.asarray(f) for f in fields[:3]), cams, jnp.asarray(fields[3]))
        out = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))
        dt = (time.perf_counter() - t0) / n_real
        for j in range(n_real):
            hf = out if batch == 1 else jax.tree_util.tree_map(lambda x: x[j], out)
            seconds.append(dt)
            feats.append(hf)
            aspects.append(Aspect.from_features(hf))
    return aspects, feats, seconds


def global_descriptors(params, prepared, *, arch="caffenet", batch: int = 16, include_fc7: bool = True) -> dict:
    """Global CNN descriptors for the nearest-neighbour baseline.

    - "conv5_max": masked conv5, max over space, (N, C5).
    - "conv5_mean": masked conv5, mean over the mask footprint, (N, C5).
    - "fc7": fc7 of the masked forward (only when the params have fc6/fc7 and the input size allows it).

    Returns:
      {name: (N, D) float32 L2-normalized}; cosine similarity is then a dot product.
    """
    from atgjax.vision import conv_activations, fc_features, preprocess, resize_mask

    conv_params = {k: v for k, v in params.items() if k.startswith("conv")}

    @jax.jit
    def conv5_pools(conv_params, images, masks):
        c5 = conv_activations(conv_params, preprocess(images, arch), arch, mask=masks)["conv5"]
        m5 = resize_mask(masks, c5.shape[1:3])
        mx = jnp.max(c5, axis=(1, 2))
        mean = jnp.sum(c5, axis=(1, 2)) / jnp.maximum(jnp.sum(m5, axis=(1, 2)), 1e-6)[:, None]
        return mx, mean

    fc7_ok = include_fc7 and "fc6" in params and "fc7" in params
    out = {"conv5_max": [], "conv5_mean": []}
    if fc7_ok:
        out["fc7"] = []
    for i in range(0, len(prepared), batch):
        chunk = prepared[i:i + batch]
        images = jnp.asarray(np.stack([p.rgb for p in chunk]))
        masks = jnp.asarray(np.stack([p.mask for p in chunk]))
        mx, mean = conv5_pools(conv_params, images, masks)
        out["conv5_max"].append(np.asarray(mx))
        out["conv5_mean"].append(np.asarray(mean))
        if fc7_ok:
            try:
                out["fc7"].append(np.asarray(fc_features(params, preprocess(images, arch), arch, mask=masks)))
            except ValueError:  # pool5 not 6x6 at this input size (caffenet needs 227)
                fc7_ok = False
                del out["fc7"]
    return {k: _l2n(np.concatenate(v, 0)) for k, v in out.items()}


def depth_descriptors(prepared, size: int = 24) -> np.ndarray:
    """Depth-only baseline descriptor: the object's depth relative to its median, masked, resized to size².

    Returns:
      (N, size * size) float32, metres (0 outside the mask); compare with Euclidean distance.
    """
    from PIL import Image

    out = []
    for p in prepared:
        m = p.mask > 0
        rel = np.where(m, p.depth - (np.median(p.depth[m]) if m.any() else 0.0), 0.0).astype(np.float32)
        out.append(np.asarray(Image.fromarray(rel, mode="F").resize((size, size), Image.BILINEAR)).reshape(-1))
    return np.stack(out).astype(np.float32)


def _l2n(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return (x / np.maximum(n, 1e-12)).astype(np.float32)
