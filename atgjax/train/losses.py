"""View-consistency losses on the masked AlexNet activations of a view pair with exact correspondences.

What the hierarchical trace (ICRA'17 §III-A, `atgjax.vision.hierarchical`) needs from the network, and the term
aimed at each:

* each traced channel's maximum unit lands on the same object point in both views, and the conv4/conv3
  partials below it pick the same channels and units: the activation vector at a cell of A should identify the
  corresponding cell of B among all object cells of B. `dense_nce`: a pixel-contrastive (InfoNCE, Dense Object
  Nets-style) cross-entropy of A's L2-normalised activation vector a_i against all of B's object cells j,

      L_nce = −(1/|V|) Σ_{i∈V} Σ_j w_ij log softmax_j(⟨â_i, b̂_j⟩ / τ),

  with w_ij the bilinear weights of where A's cell centre i lands in B (exact, from the renderer; neighbours
  off B's object dropped and the rest renormalised), for conv5, conv4 and conv3 (one 13×13 grid at 227 px).
* the top-N5 conv5 channels by S_c = Σ_mask log(1 + a5_c) are the same in both views: `rank_consistency`, a
  symmetric KL between softmax(z_A/τ_r) and softmax(z_B/τ_r), z the per-view z-scores of S_c over channels
  (S_c divided by the mask area first, so the object's apparent size does not matter).
* channels stay alive and distinct (the contrastive term alone can let most channels die): `variance_hinge`,
  VICReg's per-channel variance term on log(1 + a) over the object cells of the batch,
  L_var = mean_c max(0, γ − std_c).

Masked activations are computed exactly as the trace computes them (`masked_activations`: masked input, each
layer's response times its layer mask), so the statistics trained are the ones traced.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from atgjax.utils.config import check_known_fields
from atgjax.vision.hierarchical import masked_activations, receptive_field_grid
from atgjax.vision.preprocess import preprocess

NCE_LAYERS = ("conv5", "conv4", "conv3")
MASK_THRESHOLD = 0.5  # a cell takes part where its layer mask (the object's share of the cell) exceeds this


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Loss weights and temperatures (see the module docstring)."""

    nce_weights: tuple[float, float, float] = (1.0, 1.0, 0.5)  # conv5, conv4, conv3
    temperature: float = 0.1
    rank_weight: float = 0.5
    rank_temperature: float = 0.5
    var_weight: float = 1.0
    var_gamma: tuple[float, float, float] = (0.5, 0.5, 0.5)  # target std of log(1 + a) per channel
    arch: str = "caffenet"

    @classmethod
    def from_dict(cls, cfg: dict) -> "LossConfig":
        check_known_fields(cls, cfg, "loss")
        kw = {k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v for k, v in cfg.items()}
        out = cls(**kw)
        if len(out.nce_weights) != 3 or len(out.var_gamma) != 3:
            raise ValueError("loss.nce_weights / loss.var_gamma: expected 3 values (conv5, conv4, conv3)")
        if not out.temperature > 0 or not out.rank_temperature > 0:
            raise ValueError("loss.temperature / loss.rank_temperature: expected positive values")
        return out


def view_activations(params, rgb, mask, arch: str):
    """Masked activations of one view (unbatched): ({layer: (h, w, C)}, {layer: (h, w)})."""
    x = preprocess(rgb, arch)[0]
    return masked_activations(params, x, mask, arch)


def _normalise(x, eps=1e-6):
    return x / jnp.sqrt(jnp.sum(x * x, axis=-1, keepdims=True) + eps * eps)


def target_weights(uv_b, valid, mask_b, stride: float, offset: float):
    """Bilinear weights (G, h·w) of where A's G cell centres land (uv_b (G, 2) pixels) on B's (h, w) grid, over
    B's object cells (mask_b (h, w) > MASK_THRESHOLD), renormalised; and which rows are usable (G,) bool."""
    h, w = mask_b.shape
    g = (uv_b - offset) / stride  # (G, 2) continuous (col, row) on the grid
    c0, r0 = jnp.floor(g[:, 0]), jnp.floor(g[:, 1])
    fc, fr = g[:, 0] - c0, g[:, 1] - r0
    weights = jnp.zeros((uv_b.shape[0], h * w), jnp.float32)
    rows = jnp.arange(uv_b.shape[0])
    for dr, dc, wt in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r, c = (r0 + dr).astype(jnp.int32), (c0 + dc).astype(jnp.int32)
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        rc, cc = jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)
        ok = inside & (mask_b[rc, cc] > MASK_THRESHOLD)
        weights = weights.at[rows, rc * w + cc].add(jnp.where(ok, wt, 0.0))
    total = jnp.sum(weights, axis=1)
    usable = valid & (total > 1e-3)
    return weights / jnp.where(total > 0, total, 1.0)[:, None], usable


def dense_nce(feat_a, feat_b, mask_a, mask_b, weights, usable, temperature: float):
    """Dense InfoNCE of one pair and layer (module docstring). feat_*: (h, w, C); mask_*: (h, w) layer masks;
    weights (G, h·w), usable (G,) from `target_weights`. Returns (loss, match accuracy, number of queries)."""
    h, w, c = feat_a.shape
    qa = _normalise(feat_a.reshape(h * w, c))
    kb = _normalise(feat_b.reshape(h * w, c))
    query = usable & (mask_a.reshape(-1) > MASK_THRESHOLD)
    keys_ok = mask_b.reshape(-1) > MASK_THRESHOLD
    logits = jnp.where(keys_ok[None, :], qa @ kb.T / temperature, -1e9)
    logp = jax.nn.log_softmax(logits, axis=-1)
    ce = -jnp.sum(weights * jnp.where(keys_ok[None, :], logp, 0.0), axis=-1)
    n = jnp.sum(query)
    loss = jnp.sum(jnp.where(query, ce, 0.0)) / jnp.maximum(n, 1)
    hit = jnp.argmax(logits, axis=-1) == jnp.argmax(weights, axis=-1)
    acc = jnp.sum(query & hit) / jnp.maximum(n, 1)
    return loss, acc, n


def channel_scores(feat, mask):
    """S_c / area: Σ log(1 + a_c) over the (h, w) grid (zero off the mask) divided by Σ mask. feat (h, w, C)."""
    return jnp.sum(jnp.log1p(feat), axis=(0, 1)) / jnp.maximum(jnp.sum(mask), 1e-3)


def rank_consistency(feat_a, mask_a, feat_b, mask_b, temperature: float):
    """Symmetric KL between the channel distributions softmax(z/τ_r) of the two views (module docstring)."""
    def logp(feat, mask):
        s = channel_scores(feat, mask)
        z = (s - jnp.mean(s)) / (jnp.std(s) + 1e-6)
        return jax.nn.log_softmax(z / temperature)

    la, lb = logp(feat_a, mask_a), logp(feat_b, mask_b)
    return 0.5 * jnp.sum(jnp.exp(la) * (la - lb)) + 0.5 * jnp.sum(jnp.exp(lb) * (lb - la))


def variance_hinge(feats, masks, gamma: float):
    """VICReg variance term: mean_c max(0, γ − std_c), std over all object cells of feats (N, h, w, C),
    masks (N, h, w)."""
    x = jnp.log1p(feats).reshape(-1, feats.shape[-1])
    wt = (masks.reshape(-1) > MASK_THRESHOLD).astype(jnp.float32)
    n = jnp.maximum(jnp.sum(wt), 1.0)
    mean = jnp.sum(x * wt[:, None], axis=0) / n
    var = jnp.sum(jnp.square(x - mean[None, :]) * wt[:, None], axis=0) / n
    std = jnp.sqrt(var + 1e-6)
    return jnp.mean(jax.nn.relu(gamma - std)), jnp.mean(std)


def pair_batch_loss(params, batch, cfg: LossConfig):
    """Total loss and metrics of a `PairBatch` (B pairs): Σ_l w_l L_nce,l + w_r L_rank + w_v Σ_l L_var,l.

    Returns:
      (loss scalar, metrics dict of scalars: per-layer nce / acc / std, rank, var, n_queries).
    """
    acts_a, masks_a = jax.vmap(lambda r, m: view_activations(params, r, m, cfg.arch))(batch.rgb_a, batch.mask_a)
    acts_b, masks_b = jax.vmap(lambda r, m: view_activations(params, r, m, cfg.arch))(batch.rgb_b, batch.mask_b)
    grid = receptive_field_grid(cfg.arch)
    metrics = {}
    total = 0.0
    for layer, w_nce, gamma in zip(NCE_LAYERS, cfg.nce_weights, cfg.var_gamma):
        stride, offset = grid[layer]
        weights, usable = jax.vmap(lambda uv, v, mb, s=stride, o=offset: target_weights(uv, v, mb, s, o))(
            batch.uv_b, batch.corr_valid, masks_b[layer])
        if acts_a[layer].shape[1:3] != masks_b[layer].shape[1:3] or weights.shape[1] != batch.uv_b.shape[1]:
            raise ValueError(f"{layer}: its grid differs from conv5's; the correspondences are on conv5's grid")
        nce, acc, n = jax.vmap(lambda fa, fb, ma, mb, wt, us: dense_nce(fa, fb, ma, mb, wt, us, cfg.temperature))(
            acts_a[layer], acts_b[layer], masks_a[layer], masks_b[layer], weights, usable)
        # pairs weighted by their number of queries (a pair with none adds nothing)
        n_tot = jnp.maximum(jnp.sum(n), 1)
        nce_mean = jnp.sum(nce * n) / n_tot
        var, std = variance_hinge(jnp.concatenate([acts_a[layer], acts_b[layer]]),
                                  jnp.concatenate([masks_a[layer], masks_b[layer]]), gamma)
        total = total + w_nce * nce_mean + cfg.var_weight * var
        metrics[f"nce_{layer}"] = nce_mean
        metrics[f"acc_{layer}"] = jnp.sum(acc * n) / n_tot
        metrics[f"std_{layer}"] = std
        metrics[f"var_{layer}"] = var
        metrics["n_queries"] = jnp.sum(n)
    rank = jnp.mean(jax.vmap(lambda fa, ma, fb, mb: rank_consistency(fa, ma, fb, mb, cfg.rank_temperature))(
        acts_a["conv5"], masks_a["conv5"], acts_b["conv5"], masks_b["conv5"]))
    total = total + cfg.rank_weight * rank
    metrics["rank"] = rank
    top_a = jax.lax.top_k(jax.vmap(channel_scores)(acts_a["conv5"], masks_a["conv5"]), 3)[1]
    top_b = jax.lax.top_k(jax.vmap(channel_scores)(acts_b["conv5"], masks_b["conv5"]), 3)[1]
    metrics["top3_overlap"] = jnp.mean(jnp.sum(top_a[:, :, None] == top_b[:, None, :], axis=(1, 2)) / 3.0)
    metrics["loss"] = total
    return total, metrics


__all__ = ["LossConfig", "NCE_LAYERS", "channel_scores", "dense_nce", "pair_batch_loss", "rank_consistency",
           "target_weights", "variance_hinge"]
