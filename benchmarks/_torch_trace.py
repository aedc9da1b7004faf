"""PyTorch reference of the hierarchical-feature trace, written the way a PyTorch user would.

Same semantics as `atgjax.vision.hierarchical_features` (ICRA'17 §III-A): masked forward, top-N filters by
Σ log(1 + ·), `torch.autograd.grad` from each selected unit one layer down (the graph is kept), and for the
localization a second forward with a guided-ReLU `autograd.Function`, then one backward pass to the whole image
per feature slot (batched over the images: slot k of every image in one backward). Used by
`benchmarks/bench_features.py` (timing and a result check) and, as the independent reference of the trace, by
`tests/test_hierarchical.py`.
"""

from __future__ import annotations

import numpy as np


def build(params: dict, arch: str, device: str):
    """A callable (images (B, 3, H, W) preprocessed, masks_by_layer, n_per_layer, guided_maps=False) -> dict of
    numpy arrays per slot: ids (B, K, 3), response (B, K), uv (B, K, 2) px, and with guided_maps=True also
    guided_map (B, K, H, W), Σ_colour |∂unit/∂image| (the map whose weighted mean pixel centre is uv)."""
    import torch
    import torch.nn.functional as F

    from atgjax.vision import arch_spec

    spec = arch_spec(arch)
    weights = {name: (torch.from_numpy(np.asarray(params[name]["w"]).transpose(3, 2, 0, 1).copy()).to(device),
                      torch.from_numpy(np.asarray(params[name]["b"]).copy()).to(device)) for name in spec.convs}

    class GuidedReLU(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            ctx.save_for_backward(x)
            return x.clamp(min=0)

        @staticmethod
        def backward(ctx, g):
            (x,) = ctx.saved_tensors
            return g * (x > 0) * (g > 0)

    def forward(x, masks, relu):
        acts = []
        for j, (name, c) in enumerate(spec.convs.items()):
            if "pool" in c.pool_lrn_before:
                x = F.max_pool2d(x, 3, 2, ceil_mode=spec.ceil_pool)
            if "lrn" in c.pool_lrn_before:
                x = F.local_response_norm(x, 5, alpha=1e-4, beta=0.75, k=1.0)
            w, b = weights[name]
            x = relu(F.conv2d(x, w, b, c.stride, c.pad, groups=c.groups)) * masks[j][:, None]
            acts.append(x)
        return acts

    def unit_cotangent(like, channels, yx, values):
        cot = torch.zeros_like(like)
        idx = torch.arange(like.shape[0], device=like.device)
        cot[idx, channels, yx[:, 0], yx[:, 1]] = values
        return cot

    def argmax_2d(maps):  # (B, h, w) -> (B, 2), (B,)
        flat = maps.flatten(1)
        val, i = flat.max(1)
        return torch.stack([i // maps.shape[2], i % maps.shape[2]], 1), val

    def run(images, masks, n_per_layer, guided_maps=False):
        n5, n4, n3 = n_per_layer
        b = images.shape[0]
        a = forward(images.requires_grad_(False), masks, torch.relu)
        # The trace needs gradients w.r.t. a3 and a4: recompute with those as leaves of their own layers.
        a3 = a[2].detach().requires_grad_(True)
        a4 = F.relu(F.conv2d(a3, *weights["conv4"], 1, 1, groups=spec.convs["conv4"].groups)) * masks[3][:, None]
        a5 = F.relu(F.conv2d(a4, *weights["conv5"], 1, 1, groups=spec.convs["conv5"].groups)) * masks[4][:, None]
        slots = []  # (layer, channel (B,), yx (B, 2), response (B,), ids (B, 3))
        f5 = torch.log1p(a5).sum((2, 3)).topk(n5, 1).indices  # (B, n5)
        level4, level3 = [], []
        bidx = torch.arange(b, device=images.device)
        for i5 in range(n5):
            yx5, r5 = argmax_2d(a5[bidx, f5[:, i5]])
            minus = torch.full((b,), -1, device=images.device)
            slots.append((5, f5[:, i5], yx5, r5, torch.stack([f5[:, i5], minus, minus], 1)))
            if not n4:
                continue
            (g4,) = torch.autograd.grad(a5, a4, unit_cotangent(a5, f5[:, i5], yx5, r5), retain_graph=True)
            g4 = torch.where(a4 > 0, g4, torch.zeros_like(g4))
            f4 = torch.log1p(g4.clamp(min=0)).sum((2, 3)).topk(n4, 1).indices
            for i4 in range(n4):
                yx4, r4 = argmax_2d(g4[bidx, f4[:, i4]])
                level4.append((4, f4[:, i4], yx4, r4, torch.stack([f5[:, i5], f4[:, i4], minus], 1)))
                if not n3:
                    continue
                (g3,) = torch.autograd.grad(a4, a3, unit_cotangent(a4, f4[:, i4], yx4, r4), retain_graph=True)
                g3 = torch.where(a3 > 0, g3, torch.zeros_like(g3))
                f3 = torch.log1p(g3.clamp(min=0)).sum((2, 3)).topk(n3, 1).indices
                for i3 in range(n3):
                    yx3, r3 = argmax_2d(g3[bidx, f3[:, i3]])
                    level3.append((3, f3[:, i3], yx3, r3, torch.stack([f5[:, i5], f4[:, i4], f3[:, i3]], 1)))
        slots += level4 + level3
        # Localization: guided backprop of each slot's unit to the image, one backward per slot.
        img = images.detach().requires_grad_(True)
        g_acts = forward(img, masks, GuidedReLU.apply)
        h, w = images.shape[2:]
        rows = torch.arange(h, device=images.device, dtype=torch.float32) + 0.5
        cols = torch.arange(w, device=images.device, dtype=torch.float32) + 0.5
        uvs, maps = [], []
        for layer, ch, yx, _, _ in slots:
            act = g_acts[layer - 1]
            (g,) = torch.autograd.grad(act, img, unit_cotangent(act, ch, yx, torch.ones(b, device=img.device)),
                                       retain_graph=True)
            wgt = g.abs().sum(1)  # (B, H, W)
            total = wgt.sum((1, 2)).clamp(min=1e-30)
            u = (wgt * cols[None, None, :]).sum((1, 2)) / total
            v = (wgt * rows[None, :, None]).sum((1, 2)) / total
            uvs.append(torch.stack([u, v], 1))
            if guided_maps:
                maps.append(wgt)
        out = {
            "ids": torch.stack([s[4] for s in slots], 1).cpu().numpy(),
            "response": torch.stack([s[3] for s in slots], 1).detach().cpu().numpy(),
            "uv": torch.stack(uvs, 1).cpu().numpy(),
        }
        if guided_maps:
            out["guided_map"] = torch.stack(maps, 1).cpu().numpy()
        return out

    return run
