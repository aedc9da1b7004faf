"""Pictures of the pose study: a bar chart of the methods (ours, baselines, the paper's Table I) and a few
matches (observation beside its MAP aspect, features drawn by level)."""

from __future__ import annotations

import io
import os

import numpy as np

from atgjax.utils import atomic_write_bytes

PAPER_TABLE_I = {  # ICRA'17 Table I, measured on the REAL Washington RGB-D dataset: (median, mean) degrees
    "OPTree (Lai et al.)": (30.2, 57.1),
    "HMP (Bo et al.)": (18.0, 44.8),
    "CNN RGB-D (Schwarz et al.)": (18.7, 42.8),
    "hierarchical CNN (paper)": (16.3, 38.1),
}


def _save(fig, path) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return str(path)


def plot_methods(methods: dict, path: str | os.PathLike, *, dataset_label: str) -> str:
    """Median and mean error per method; the paper's numbers hatched and labelled as real-dataset numbers.

    Args:
      methods: {name: {"median_deg", "mean_deg"}} measured here.
      path: PNG to write.
      dataset_label: what "here" is (e.g. "synthetic turntable, 8 objects").
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(methods) + list(PAPER_TABLE_I)
    med = [methods[n]["median_deg"] for n in methods] + [v[0] for v in PAPER_TABLE_I.values()]
    mean = [methods[n]["mean_deg"] for n in methods] + [v[1] for v in PAPER_TABLE_I.values()]
    ours = [True] * len(methods) + [False] * len(PAPER_TABLE_I)
    y = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(names) + 1.4))
    for i, (m, a, here) in enumerate(zip(med, mean, ours)):
        hatch = None if here else "//"
        ax.barh(i - 0.2, m, 0.4, color="tab:blue", hatch=hatch, edgecolor="white" if here else "k",
                label="median" if i == 0 else None)
        ax.barh(i + 0.2, a, 0.4, color="tab:orange", hatch=hatch, edgecolor="white" if here else "k",
                label="mean" if i == 0 else None)
        ax.text(max(m, a) + 1, i, f"{m:.1f} / {a:.1f}", va="center", fontsize=8)
    ax.set_yticks(y, [n if h else n + " *" for n, h in zip(names, ours)], fontsize=8)
    ax.invert_yaxis()
    ax.axhline(len(methods) - 0.5, color="k", lw=0.8)
    ax.set_xlabel("absolute turntable angle error, degrees (median / mean)")
    ax.set_xlim(0, max(max(mean), 100) * 1.15)
    ax.set_title(f"Instance pose estimation: {dataset_label}\n* = paper's Table I, measured on the real "
                 "Washington RGB-D dataset (not comparable)", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def plot_matches(examples: list[dict], path: str | os.PathLike) -> str:
    """Each row: the 45° observation and its MAP aspect, features drawn (conv5 level large, conv4 small).

    Args:
      examples: [{"obs_rgb" (S,S,3), "obs_uv" (K,2), "obs_level" (K,), "obs_valid" (K,), "obs_title",
                  "mem_rgb", "mem_uv", "mem_level", "mem_valid", "mem_title"}].
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(examples))
    fig, axes = plt.subplots(n, 2, figsize=(5.2, 2.6 * n), squeeze=False)
    for row, ex in zip(axes, examples):
        for ax, side in zip(row, ("obs", "mem")):
            ax.imshow(np.clip(ex[f"{side}_rgb"], 0, 1))
            uv, lvl, ok = (np.asarray(ex[f"{side}_{k}"]) for k in ("uv", "level", "valid"))
            for level, size, colour in ((5, 36, "yellow"), (4, 10, "cyan"), (3, 4, "magenta")):
                sel = ok & (lvl == level)
                if sel.any():
                    ax.scatter(uv[sel, 0] - 0.5, uv[sel, 1] - 0.5, s=size, facecolors="none", edgecolors=colour,
                               linewidths=0.8, label=f"conv{level}")
            ax.set_title(ex[f"{side}_title"], fontsize=8)
            ax.set_axis_off()
    axes[0, 0].legend(loc="lower left", fontsize=6, framealpha=0.6)
    fig.suptitle("observation (45°)  |  MAP aspect (30°/60° memory)", fontsize=9)
    return _save(fig, path)
