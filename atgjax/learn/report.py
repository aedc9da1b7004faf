"""What a learned (or distilled) action chose and why: a JSON-able table and a picture of the selected features
drawn on the aspect images (like 000 Fig. 5 and Fig. 12)."""

from __future__ import annotations

import io
import os

import numpy as np

from atgjax.learn.distill import RVSelection, VVSelection
from atgjax.utils import atomic_write_bytes

_WHY = {
    "stability+proximity": "one demonstration: tool features that keep their place in the hand frame (rigid grasp), "
                           "nearest the hand first; each paired with the target feature nearest to it after the action "
                           "(000 §III-B2)",
    "lowest_variance": "several demonstrations: the pairs whose XYZ offsets vary least across demonstrations "
                       "(000 §III-C2); only pairs seen in every demonstration are eligible",
    "proximity": "one demonstration: the features of the required level nearest each robot frame after the action "
                 "(000 §III-B2)",
}


def selection_report(selection) -> dict:
    """A JSON-able summary of a `VVSelection` or `RVSelection`: the rule, why, and one row per chosen pair."""
    if isinstance(selection, VVSelection):
        rows = [{"tool_id": selection.tool_ids[m].tolist(), "target_id": selection.target_ids[m].tolist(),
                 "offset_m": selection.offsets[m].tolist(), "variance_m2": float(selection.variance_m2[m]),
                 "std_m": float(np.sqrt(selection.variance_m2[m])), "count": int(selection.count[m]),
                 "stability_m": float(selection.stability_m[m]), "hand_distance_m": float(selection.hand_distance_m[m])}
                for m in np.flatnonzero(selection.valid)]
        return {"action": "a_VV", "step": selection.step, "rule": selection.rule, "why": _WHY[selection.rule],
                "n_demos": int(selection.tool_xyz.shape[0]), "candidates": {
                    "tool_tuples": selection.n_candidates[0], "target_tuples": selection.n_candidates[1],
                    "eligible_pairs": selection.n_candidates[2]}, "pairs": rows}
    if isinstance(selection, RVSelection):
        rows = []
        for r, name in enumerate(selection.frame_names):
            for k in np.flatnonzero(selection.valid[r]):
                rows.append({"frame": name, "feature_id": selection.feature_ids[r, k].tolist(),
                             "variance_m2": float(selection.variance_m2[r, k]),
                             "distance_m": float(selection.distance_m[r, k])})
        return {"action": "a_RV", "step": selection.step, "rule": selection.rule, "why": _WHY[selection.rule],
                "n_demos": int(selection.feature_xyz.shape[0]),
                "offsets_m": {n: selection.offsets[r].tolist() for r, n in enumerate(selection.frame_names)},
                "pairs": rows}
    raise TypeError(f"selection: expected a VVSelection or RVSelection, got {type(selection).__name__}")


def draw_selection(selection, demos, path: str | os.PathLike | None = None, *, max_panels: int = 5):
    """Draw the chosen features on each demonstration's keyframe image (before the step).

    All features of the clusters involved are grey dots; for a_VV the chosen tool features are green and the
    target features purple, joined by a line (one per pair); for a_RV the chosen features are yellow (conv5) /
    cyan (conv4). Without images the features are drawn at their pixel positions on a blank canvas.

    Returns:
      The matplotlib figure; written atomically as PNG to `path` when given.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    demos = list(demos) if not hasattr(demos, "keyframes") else [demos]
    n = min(len(demos), max_panels)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.4), squeeze=False)
    is_vv = isinstance(selection, VVSelection)
    for d in range(n):
        ax, demo = axes[0, d], demos[d]
        obs = demo.keyframe(selection.step)
        nodes = selection.nodes[d]
        clusters = [nodes.src] + ([nodes.target] if is_vv else [])
        if obs.rgb is not None:
            ax.imshow(np.clip(np.asarray(obs.rgb), 0, 1))
        for c in clusters:
            uv = np.asarray(obs.feature_uv[c])[np.asarray(obs.feature_valid[c])]
            ax.scatter(uv[:, 0], uv[:, 1], s=8, c="0.6", label="features" if c == clusters[0] else None)
        if is_vv:
            ok = selection.valid
            tu, gu = selection.tool_uv[d][ok], selection.target_uv[d][ok]
            for a, b in zip(tu, gu):
                ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=0.6)
            ax.scatter(tu[:, 0], tu[:, 1], s=30, c="limegreen", edgecolors="k", label="tool (chosen)")
            ax.scatter(gu[:, 0], gu[:, 1], s=30, c="purple", edgecolors="k", label="target (chosen)")
        else:
            uv = selection.feature_uv[d][selection.valid]
            lvl5 = selection.feature_ids[selection.valid][:, 1] < 0
            ax.scatter(uv[lvl5, 0], uv[lvl5, 1], s=30, c="yellow", edgecolors="k", label="conv5 (chosen)")
            ax.scatter(uv[~lvl5, 0], uv[~lvl5, 1], s=30, c="cyan", edgecolors="k", label="conv4 (chosen)")
        if obs.rgb is None:
            ax.invert_yaxis()
            ax.set_aspect("equal")
        ax.set_title(f"demo {d}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle(f"{'a_VV' if is_vv else 'a_RV'} step {selection.step}: {selection.rule}, {len(demos)} demo(s)",
                 fontsize=10)
    fig.tight_layout()
    if path is not None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        atomic_write_bytes(path, buf.getvalue())
    return fig
