"""Benchmark: AlexNet conv1..conv5 forward (all five post-ReLU activations), ours (JAX) vs PyTorch, same device.

    atgjax bench alexnet [--quick] [--json benchmarks/results/alexnet-<device>-<date>.json]

Cases: both architectures at their native input size (caffenet 227², torchvision 224²), batch 1, 16 and 125, float32;
plus bfloat16 at batch 16 and 125 (ours `dtype=jnp.bfloat16`; PyTorch under `torch.autocast(bfloat16)`).
`--quick` (CPU, under a minute): batch 1 and 4, float32 only, fewer repeats.

The reference is written the way a PyTorch user would: an `nn.Module` in NCHW, `torch.inference_mode()`,
returning the five activations. Both sides use each library's default float32 conv precision (on H100/H200 both
PyTorch's cuDNN convolutions and XLA's default precision may use TF32).
"""

from __future__ import annotations

import functools

import numpy as np

from benchmarks._common import block, case, report, time_fn

BATCHES_FULL = (1, 16, 125)
BATCHES_QUICK = (1, 4)
BF16_BATCHES = (16, 125)


def _torch_reference(arch: str, params: dict, device: str):
    """A plain PyTorch AlexNet conv stack (weights copied from ours), returning the five post-ReLU activations."""
    import torch
    from torch import nn

    from atgjax.vision import arch_spec

    spec = arch_spec(arch)

    class ConvStack(nn.Module):
        def __init__(self):
            super().__init__()
            self.convs = nn.ModuleList(
                nn.Conv2d(c.in_channels, c.out, c.kernel, c.stride, c.pad, groups=c.groups) for c in spec.convs.values())
            self.pool = nn.MaxPool2d(3, 2, ceil_mode=spec.ceil_pool)
            self.lrn = nn.LocalResponseNorm(5, alpha=1e-4, beta=0.75, k=1.0)
            self.between = [c.pool_lrn_before for c in spec.convs.values()]

        def forward(self, x):
            outs = []
            for conv, between in zip(self.convs, self.between):
                if "pool" in between:
                    x = self.pool(x)
                if "lrn" in between:
                    x = self.lrn(x)
                x = torch.relu(conv(x))
                outs.append(x)
            return outs

    model = ConvStack()
    with torch.no_grad():
        for conv, name in zip(model.convs, spec.convs):
            conv.weight.copy_(torch.from_numpy(np.asarray(params[name]["w"]).transpose(3, 2, 0, 1).copy()))
            conv.bias.copy_(torch.from_numpy(np.asarray(params[name]["b"])))
    return model.to(device).eval()


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax
    import jax.numpy as jnp
    import torch

    from atgjax import vision

    on_gpu = jax.devices()[0].platform == "gpu"
    torch_device = "cuda" if on_gpu and torch.cuda.is_available() else "cpu"

    def sync():
        if torch_device == "cuda":
            torch.cuda.synchronize()

    batches = BATCHES_QUICK if quick else BATCHES_FULL
    repeats = 3 if quick else 20
    cases = []
    for arch in vision.ARCHS:
        params = vision.init_params(jax.random.PRNGKey(0), arch, include_fc=False)
        size = vision.arch_spec(arch).input_size
        model = _torch_reference(arch, params, torch_device)
        dtypes = [("float32", None)] + ([] if quick else [("bfloat16", jnp.bfloat16)])
        for dtype_name, dtype in dtypes:
            forward = jax.jit(functools.partial(vision.conv_activations, arch=arch, dtype=dtype))
            for batch in batches:
                if dtype is not None and batch not in BF16_BATCHES:
                    continue
                rgb = np.random.default_rng(batch).uniform(size=(batch, *size, 3)).astype(np.float32)
                images = jax.device_put(vision.preprocess(rgb, arch))
                ours = time_fn(lambda: block(forward(params, images)), repeats=repeats)

                x_t = torch.from_numpy(np.asarray(images).transpose(0, 3, 1, 2).copy()).to(torch_device)

                def run_ref():
                    with torch.inference_mode():
                        if dtype is None:
                            outs = model(x_t)
                        else:
                            with torch.autocast(torch_device, dtype=torch.bfloat16):
                                outs = model(x_t)
                    sync()
                    return outs

                ref = time_fn(run_ref, repeats=repeats)
                # Same numbers on both sides (checked once per case; float32 only, bf16 differs by rounding).
                max_rel = None
                if dtype is None:
                    a = np.asarray(forward(params, images)["conv5"])
                    b = run_ref()[-1].float().cpu().numpy().transpose(0, 2, 3, 1)
                    max_rel = float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-30))
                cases.append(case(f"{arch} conv1-5 {dtype_name}", batch, ours, f"pytorch {torch.__version__} "
                                  f"({torch_device})", ref, images_per_s=batch / ours["median_s"],
                                  reference_images_per_s=batch / ref["median_s"], input_hw=list(size),
                                  conv5_max_rel_diff=max_rel, torch_threads=torch.get_num_threads()))
    return report("alexnet", cases, json_out, quick=quick,
                  note="conv1..conv5 forward returning all five post-ReLU activations; random He weights")


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv, json_out=None)
