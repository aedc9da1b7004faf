"""Pictures of hierarchical CNN features: on the image (paper 001 Fig. 2), a guided-backprop map (paper 000
Fig. 7), and the 3-D feature points with the point cloud. Host-side (matplotlib, Agg); PNGs are written
atomically.
"""

from __future__ import annotations

import io
import os

import numpy as np

from atgjax.utils.io import atomic_write_bytes

LEVEL_COLOURS = {5: "#d62728", 4: "#2ca02c", 3: "#1f77b4"}  # conv5 red, conv4 green, conv3 blue
LEVEL_SIZES = {5: 120, 4: 60, 3: 28}


def _figure(figsize):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=figsize)


def _save(plt, fig, path: str | os.PathLike | None, dpi: int):
    if path is None:
        return fig
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _tuple_label(ids_row) -> str:
    names = [f"f{5 - i}={int(v)}" for i, v in enumerate(ids_row) if v >= 0]
    return "(" + ", ".join(names) + ")"


def draw_features(rgb, features, path=None, *, title: str | None = None, legend: int = 12, dpi: int = 110):
    """Features on the image, coloured by level, with a legend of the tuple ids of the strongest ones.

    Args:
      rgb: (H, W, 3) float in [0, 1] (or uint8).
      features: a `HierarchicalFeatures` of this image (unbatched).
      path: PNG file to write (atomically); None returns the matplotlib figure.
      legend: how many features (highest response first) are listed with their tuple ids.

    Returns:
      `path`, or the figure when `path` is None.
    """
    ids = np.asarray(features.ids)
    level = np.asarray(features.level)
    uv = np.asarray(features.uv)
    valid = np.asarray(features.valid)
    response = np.asarray(features.response)
    plt, fig = _figure((6.4, 5.2))
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(np.asarray(rgb))
    for lv in (5, 4, 3):
        sel = valid & (level == lv)
        if sel.any():
            ax.scatter(uv[sel, 0] - 0.5, uv[sel, 1] - 0.5, s=LEVEL_SIZES[lv], c=LEVEL_COLOURS[lv],
                       edgecolors="white", linewidths=0.8, label=f"conv{lv} ({int(sel.sum())})", zorder=3)
    order = [k for k in np.argsort(-response) if valid[k]][:legend]
    handles = []
    for rank, k in enumerate(order):
        ax.annotate(str(rank + 1), (uv[k, 0] - 0.5, uv[k, 1] - 0.5), color="white", fontsize=7,
                    xytext=(4, 4), textcoords="offset points", zorder=4)
        handles.append(f"{rank + 1}: {_tuple_label(ids[k])}  r={response[k]:.3g}")
    first = ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax.add_artist(first)
    if handles:
        ax.text(1.02, 1.0, "\n".join(handles), transform=ax.transAxes, fontsize=7, va="top", family="monospace")
    ax.set_axis_off()
    ax.set_title(title or f"{int(valid.sum())} valid hierarchical features")
    return _save(plt, fig, path, dpi)


def draw_guided_map(rgb, gmap, path=None, *, feature_ids=None, dpi: int = 110):
    """A guided-backprop map beside the image (paper 000 Fig. 7): grey = no contribution.

    Args:
      rgb: (H, W, 3) the input image.
      gmap: (H, W) from `atgjax.vision.guided_map` (Σ_colour |gradient|).
      feature_ids: the feature's tuple (f5, f4, f3) for the title.
    """
    g = np.asarray(gmap, np.float64)
    scale = np.percentile(g[g > 0], 99.5) if np.any(g > 0) else 1.0
    vis = 0.5 + 0.5 * np.clip(g / scale, 0, 1)  # grey background, bright = contributes
    plt, fig = _figure((8.0, 4.0))
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    ax1.imshow(vis, cmap="gray", vmin=0, vmax=1)
    ax2.imshow(np.asarray(rgb))
    for ax in (ax1, ax2):
        ax.set_axis_off()
    label = "" if feature_ids is None else " " + _tuple_label(np.asarray(feature_ids))
    ax1.set_title("guided backpropagation" + label, fontsize=9)
    ax2.set_title("input", fontsize=9)
    return _save(plt, fig, path, dpi)


def draw_points_3d(points, point_valid, features, path=None, *, rgb=None, max_points: int = 6000, dpi: int = 110,
                   seed: int = 0):
    """The point cloud (subsampled, coloured by `rgb` if given) with the valid features' xyz by level.

    Args:
      points: (H, W, 3) camera frame, metres (`depth_to_points`).
      point_valid: (H, W) bool.
      features: `HierarchicalFeatures` (xyz in the same camera frame).
    """
    pts = np.asarray(points).reshape(-1, 3)
    ok = np.asarray(point_valid).reshape(-1)
    idx = np.nonzero(ok)[0]
    rng = np.random.default_rng(seed)
    if idx.size > max_points:
        idx = rng.choice(idx, max_points, replace=False)
    colours = "0.6" if rgb is None else np.asarray(rgb).reshape(-1, 3)[idx]
    plt, fig = _figure((6.0, 5.0))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    # Camera frame: x right, y up, looking down -z; plot depth (-z) into the screen.
    ax.scatter(pts[idx, 0], -pts[idx, 2], pts[idx, 1], s=1, c=colours, alpha=0.5, depthshade=False)
    xyz, level, valid = np.asarray(features.xyz), np.asarray(features.level), np.asarray(features.valid)
    for lv in (5, 4, 3):
        sel = valid & (level == lv)
        if sel.any():
            ax.scatter(xyz[sel, 0], -xyz[sel, 2], xyz[sel, 1], s=LEVEL_SIZES[lv] / 3, c=LEVEL_COLOURS[lv],
                       edgecolors="k", linewidths=0.4, label=f"conv{lv}", depthshade=False)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("depth −z (m)")
    ax.set_zlabel("y (m)")
    ax.legend(fontsize=8)
    ax.view_init(elev=20, azim=-70)
    return _save(plt, fig, path, dpi)
