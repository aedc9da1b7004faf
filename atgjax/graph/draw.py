"""Draw an ATG like the ratchet paper's Fig. 8: one row per ATG (sub-task), nodes left to right in action order,
each node an aspect thumbnail (cluster crop) or a labelled box, edges labelled with the action type, equivalence
links dashed. PNG or SVG (by extension), written atomically.
"""

from __future__ import annotations

import io
import os
from collections import deque
from pathlib import Path

import numpy as np

from atgjax.actions.types import KIND_VV, kind_name
from atgjax.graph.atg import ATG
from atgjax.utils.io import atomic_write_bytes

_KIND_COLOURS = {"a_RV": "tab:red", "a_RP": "tab:blue", "a_VV": "tab:green"}


def edge_label(edge) -> str:
    """An edge's label: always its action type, then its name when it says more (e.g. "a_VV: insert")."""
    kind = kind_name(edge.kind)
    return f"{kind}: {edge.name}" if edge.name and edge.name != kind else kind


def layout(atg: ATG) -> dict[int, tuple[float, float]]:
    """Node positions: x = hop depth from the ATG's start nodes (within the ATG), one band of rows
    per ATG (nodes at the same depth stacked), background ATGs last."""
    order = sorted(atg.atg_ids(), key=lambda a: (any(atg.nodes[i].background for i in atg.nodes_of(a)), a))
    pos: dict[int, tuple[float, float]] = {}
    y_top = 0.0
    for aid in order:
        mine = set(atg.nodes_of(aid))
        depth = {s: 0 for s in atg.start_nodes(aid)}
        queue = deque(depth)
        while queue:
            u = queue.popleft()
            for e in atg.edges:
                if e.src == u and e.dst in mine and e.dst not in depth:
                    depth[e.dst] = depth[u] + 1
                    queue.append(e.dst)
        used: dict[int, int] = {}
        for i in sorted(mine, key=lambda i: (depth.get(i, 0), i)):
            d = depth.get(i, 0)
            k = used.get(d, 0)
            used[d] = k + 1
            pos[i] = (float(d), y_top - 0.8 * k)
        y_top -= 0.8 * max(used.values(), default=1) + 0.4
    return pos


def _thumb01(img) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype.kind in "iu":
        return a.astype(np.float32) / 255.0
    return np.clip(a.astype(np.float32), 0.0, 1.0)


def draw_atg(atg: ATG, path: str | os.PathLike | None = None, *, title: str | None = None, thumb_zoom: float | None = None,
             highlight_nodes=(), highlight_edges=(), figsize=None):
    """Draw `atg`; save to `path` (.png or .svg) if given. Returns the matplotlib Figure.

    Args:
      highlight_nodes / highlight_edges: ids drawn in orange (e.g. the MAP nodes and the planned path).
      thumb_zoom: scale of the thumbnails (default: fit ~0.6 of a grid cell at 100 dpi).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    pos = layout(atg)
    xs = [p[0] for p in pos.values()] or [0.0]
    ys = [p[1] for p in pos.values()] or [0.0]
    width, height = max(xs) - min(xs) + 1, max(ys) - min(ys) + 1
    fig, ax = plt.subplots(figsize=figsize or (min(2.0 + 1.8 * width, 40), min(1.5 + 1.6 * height, 40)), dpi=100)
    ax.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.6)
    ax.axis("off")
    hn, he = set(int(i) for i in highlight_nodes), set(int(i) for i in highlight_edges)

    seen_pairs: dict[tuple[int, int], int] = {}
    for i, e in enumerate(atg.edges):
        (x0, y0), (x1, y1) = pos[e.src], pos[e.dst]
        k = seen_pairs.get((e.src, e.dst), 0)
        seen_pairs[(e.src, e.dst)] = k + 1
        rad = 0.15 * k + (0.25 if e.src == e.dst else 0.0)
        colour = "tab:orange" if i in he else _KIND_COLOURS.get(kind_name(e.kind), "black")
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle="-|>", color=colour, lw=2.0 if i in he else 1.2, shrinkA=22, shrinkB=22,
                                    connectionstyle=f"arc3,rad={rad}", linestyle="--" if e.kind == KIND_VV else "-"))
        # above the thumbnails (drawn later), on a light box so that a label crossing one stays readable
        ax.text((x0 + x1) / 2, (y0 + y1) / 2 + 0.08 + 0.1 * k, edge_label(e), fontsize=7, ha="center", color=colour,
                zorder=6, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
    for a, b in atg.equivalences:
        (x0, y0), (x1, y1) = pos[a], pos[b]
        ax.plot([x0, x1], [y0, y1], ls=":", color="grey", lw=1.0)
        ax.text((x0 + x1) / 2, (y0 + y1) / 2, "equiv", fontsize=6, color="grey", ha="center")
    for i, n in enumerate(atg.nodes):
        x, y = pos[i]
        edge_colour = "tab:orange" if i in hn else ("lightgrey" if n.background else "black")
        if n.thumbnail is not None:
            img = _thumb01(n.thumbnail)
            zoom = thumb_zoom if thumb_zoom is not None else 60.0 / max(img.shape[:2])
            box = AnnotationBbox(OffsetImage(img, zoom=zoom), (x, y), frameon=True,
                                 bboxprops=dict(edgecolor=edge_colour, lw=2.0 if i in hn else 1.0), pad=0.1)
            ax.add_artist(box)
            ax.text(x, y - 0.3, n.name, fontsize=7, ha="center", va="top")
        else:
            ax.text(x, y, n.name, fontsize=8, ha="center", va="center",
                    bbox=dict(boxstyle="round", fc="white", ec=edge_colour, lw=2.0 if i in hn else 1.0))
    ax.set_title(title or f"{atg.name}: {atg.num_nodes} aspects, {atg.num_edges} actions", fontsize=10)
    if path is not None:
        save_figure(fig, path)
    return fig


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save a matplotlib figure as .png or .svg atomically."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("png", "svg"):
        raise ValueError(f"path: expected a .png or .svg file, got {path.name!r}")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())
