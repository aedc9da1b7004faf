"""Regenerate tests/data/alexnet_torchvision_fixture.npz: PyTorch's own conv1..conv5 activations of torchvision's
`alexnet` with seeded random weights, for the golden test in tests/test_weights.py.

    .venv/bin/python tests/data/make_alexnet_fixture.py

What is stored, and why it is honest but small:
- The conv part of the state_dict (features.0/3/6/8/10 weight and bias; 2.5M numbers, 10 MB as float32) is
  stored *losslessly*: each weight tensor is drawn as int8 codes q in [-3, 3] times a power-of-two scale 2^-e
  (chosen near He's std), so `q.astype(float32) * 2**-e` reproduces the exact float32 tensor PyTorch used, and
  the codes compress to ~1 MB. Biases are stored as float32. The fully-connected layers (58M parameters) are
  left out: the golden test covers conv1..conv5, the network's part atgjax uses.
- Two 67×67 RGB images (uint8, so their [0, 1] values k/255 are exact), made from smooth random patterns.
- conv1..conv5 post-ReLU activations PyTorch computed (NHWC float32), after torchvision's normalization.
- The SHA-256 of the float32 state_dict tensors, so the test can check the reconstruction is exact.

Builds the network with `torchvision.models.alexnet(weights=None)` when torchvision is installed, otherwise with a
replica of its module layout (same indices, so the same state_dict keys).
"""

from __future__ import annotations

import hashlib
import io
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

SEED = 20240601
SIZE = 67
N_IMAGES = 2
OUT = Path(__file__).with_name("alexnet_torchvision_fixture.npz")
CONV_INDICES = (0, 3, 6, 8, 10)  # features.<i> conv modules; activations taken after the ReLU at i + 1
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


class _AlexNetReplica(nn.Module):
    """torchvision.models.AlexNet's module layout (indices matter: they are the state_dict keys)."""

    def __init__(self):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, 4, 2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
        )
        self.avgpool = nn.AdaptiveAvgPool2d((6, 6))
        self.classifier = nn.Sequential(
            nn.Dropout(0.5), nn.Linear(256 * 36, 4096), nn.ReLU(inplace=True),
            nn.Dropout(0.5), nn.Linear(4096, 4096), nn.ReLU(inplace=True), nn.Linear(4096, 1000),
        )


def build_alexnet() -> tuple[nn.Module, str]:
    try:
        import torchvision

        return torchvision.models.alexnet(weights=None), f"torchvision {torchvision.__version__}"
    except ImportError:
        return _AlexNetReplica(), "replica of torchvision.models.AlexNet's layout (torchvision not installed)"


def state_dict_sha256(tensors: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for key in sorted(tensors):
        arr = np.ascontiguousarray(tensors[key], np.float32)
        h.update(f"{key}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def smooth_images(rng: np.random.Generator) -> np.ndarray:
    """(N, SIZE, SIZE, 3) uint8: sums of random low-frequency sinusoids plus a bright disc, like toy objects."""
    v, u = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    images = np.zeros((N_IMAGES, SIZE, SIZE, 3))
    for n in range(N_IMAGES):
        for c in range(3):
            for _ in range(4):
                fu, fv, phase = rng.uniform(0.5, 4.0), rng.uniform(0.5, 4.0), rng.uniform(0, 2 * np.pi)
                images[n, :, :, c] += np.sin(2 * np.pi * (fu * u + fv * v) + phase)
        cu, cv, r = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), rng.uniform(0.1, 0.25)
        images[n][(u - cu) ** 2 + (v - cv) ** 2 < r ** 2] += rng.uniform(1.0, 3.0, size=3)
    images -= images.min(axis=(1, 2, 3), keepdims=True)
    images /= images.max(axis=(1, 2, 3), keepdims=True)
    return np.round(images * 255).astype(np.uint8)


def main() -> int:
    rng = np.random.default_rng(SEED)
    model, built_with = build_alexnet()
    model.eval()
    arrays: dict[str, np.ndarray] = {}
    float_sd: dict[str, np.ndarray] = {}
    with torch.no_grad():
        for i in CONV_INDICES:
            conv = model.features[i]
            fan_in = conv.in_channels * conv.kernel_size[0] * conv.kernel_size[1]
            # codes uniform on [-3, 3] have std sqrt((7^2 - 1) / 12) = 2; aim at He's std sqrt(2 / fan_in)
            exponent = int(round(-np.log2(np.sqrt(2.0 / fan_in) / 2.0)))
            codes = rng.integers(-3, 4, size=tuple(conv.weight.shape), dtype=np.int8)
            weight = codes.astype(np.float32) * np.float32(2.0 ** -exponent)
            bias = (rng.standard_normal(conv.out_channels) * 0.05 + 0.02).astype(np.float32)
            conv.weight.copy_(torch.from_numpy(weight))
            conv.bias.copy_(torch.from_numpy(bias))
            arrays[f"features.{i}.weight_codes"] = codes
            arrays[f"features.{i}.weight_exponent"] = np.array(exponent, np.int32)
            arrays[f"features.{i}.bias"] = bias
            float_sd[f"features.{i}.weight"] = model.state_dict()[f"features.{i}.weight"].numpy()
            float_sd[f"features.{i}.bias"] = model.state_dict()[f"features.{i}.bias"].numpy()

        images = smooth_images(rng)
        x = torch.from_numpy(images.astype(np.float32) / 255.0).permute(0, 3, 1, 2)
        x = (x - torch.tensor(MEAN).view(1, 3, 1, 1)) / torch.tensor(STD).view(1, 3, 1, 1)
        layer = 0
        for i, module in enumerate(model.features):
            x = module(x)
            if i - 1 in CONV_INDICES:  # the ReLU right after a conv
                layer += 1
                arrays[f"conv{layer}"] = x.permute(0, 2, 3, 1).contiguous().numpy().astype(np.float32)

    arrays["images_uint8"] = images
    arrays["state_dict_sha256"] = np.frombuffer(state_dict_sha256(float_sd).encode(), np.uint8)
    arrays["provenance"] = np.frombuffer(f"torch {torch.__version__}; {built_with}; seed {SEED}".encode(), np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    OUT.write_bytes(buf.getvalue())
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.2f} MB); " + ", ".join(
        f"{k} {arrays[k].shape}" for k in ("conv1", "conv2", "conv3", "conv4", "conv5")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
