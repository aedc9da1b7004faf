"""Pictures of the ratchet-task experiment: the Fig. 10 analogue (000 §IV-B), top-down initial poses.

Left panel: the tested initial poses (green) and the demonstrations' (blue): the tool holder's base and the
ratchet resting in it, the bolt platform's plate and its bolt. Right panel: the settings that failed, coloured
as the paper: pink = mating the socket failed, purple = putting the ratchet back failed, red = both; settings
where grasping failed (after the retries) are drawn in grey with a cross. PNG written atomically (Agg).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from atgjax.studies.plots import _figure, _save

HOLDER_HALF_M = (0.04, 0.03)  # the holder base's half-size in the table plane (ratchet_task.xml)
PLATE_HALF_M = (0.06, 0.06)  # the bolt plate's half-size
RATCHET_SPAN_M = (-0.045, 0.155)  # the ratchet along its handle axis from its grip point (handle start .. head)

COLOURS = {"tested": "#2ca02c", "demo": "#1f77b4", "mate": "#ff69b4", "replace": "#8e44ad", "both": "#d62728",
           "grasp": "#7f7f7f"}


def _rect(ax, centre, half, yaw, colour, alpha=0.35, lw=1.0):
    import matplotlib.patches as mp

    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    corners = np.array([[-half[0], -half[1]], [half[0], -half[1]], [half[0], half[1]], [-half[0], half[1]]])
    ax.add_patch(mp.Polygon(np.asarray(centre)[None] + corners @ rot.T, closed=True, fc=colour, ec=colour,
                            alpha=alpha, lw=lw))


def _pose(ax, p, colour, alpha=0.35):
    """One initial configuration p = dict(holder_xy, holder_yaw, bolt_xy, bolt_yaw, ratchet_xy, ratchet_yaw)."""
    _rect(ax, p["holder_xy"], HOLDER_HALF_M, p.get("holder_yaw", 0.0), colour, alpha)
    _rect(ax, p["bolt_xy"], PLATE_HALF_M, p.get("bolt_yaw", 0.0), colour, alpha * 0.6)
    ax.plot(*p["bolt_xy"], "o", color=colour, ms=3, alpha=min(1.0, alpha * 2.5))
    yaw = p.get("ratchet_yaw", 0.0)
    d = np.array([np.cos(yaw), np.sin(yaw)])
    a, b = np.asarray(p["ratchet_xy"]) + RATCHET_SPAN_M[0] * d, np.asarray(p["ratchet_xy"]) + RATCHET_SPAN_M[1] * d
    ax.plot([a[0], b[0]], [a[1], b[1]], "-", color=colour, lw=2.5, alpha=min(1.0, alpha * 2.5))


def _check_poses(name, poses):
    for i, p in enumerate(poses):
        for k in ("holder_xy", "bolt_xy", "ratchet_xy"):
            if np.shape(p.get(k)) != (2,):
                raise ValueError(f"{name}[{i}].{k}: expected an (x, y) pair in metres, got {p.get(k)!r}")


def plot_initial_poses(tested, demos, success: dict[str, np.ndarray], path: str | Path,
                       title: str = "Ratchet task: initial poses (top down)") -> Path:
    """The Fig. 10 analogue.

    Args:
      tested: per setting a dict of world-frame poses (metres / radians): holder_xy, bolt_xy, ratchet_xy and
        optional holder_yaw, bolt_yaw, ratchet_yaw.
      demos: the demonstrations' initial poses, same keys.
      success: subtask ("a".."e") -> (S,) bool per tested setting (its final attempt).
      path: PNG to write.

    Raises:
      ValueError: poses without the keys, or success arrays of another length.
    """
    tested, demos = list(tested), list(demos)
    _check_poses("tested", tested)
    _check_poses("demos", demos)
    n = len(tested)
    for k in ("a", "b", "e"):
        if k not in success or np.shape(success[k]) != (n,):
            raise ValueError(f"success[{k!r}]: expected a ({n},) bool array, got {np.shape(success.get(k))}")
    plt = _figure()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 5.2), sharex=True, sharey=True)
    for p in demos:
        _pose(ax0, p, COLOURS["demo"], 0.45)
    for p in tested:
        _pose(ax0, p, COLOURS["tested"], 0.18)
    ax0.set_title(f"{n} tested (green), {len(demos)} demonstrations (blue)")
    grasp = np.asarray(success["a"], bool)
    mate, back = np.asarray(success["b"], bool), np.asarray(success["e"], bool)
    counts = {"mate": 0, "replace": 0, "both": 0, "grasp": 0}
    for i, p in enumerate(tested):
        if not grasp[i]:
            key = "grasp"
        elif not mate[i] and not back[i]:
            key = "both"
        elif not mate[i]:
            key = "mate"
        elif not back[i]:
            key = "replace"
        else:
            _pose(ax1, p, COLOURS["tested"], 0.06)
            continue
        counts[key] += 1
        _pose(ax1, p, COLOURS[key], 0.4)
        if key == "grasp":
            ax1.plot(*p["ratchet_xy"], "x", color="k", ms=8)
    ax1.set_title(f"failed: mating {counts['mate']} (pink), putting back {counts['replace']} (purple), "
                  f"both {counts['both']} (red), grasp {counts['grasp']} (grey)", fontsize=9)
    for ax in (ax0, ax1):
        ax.set_aspect("equal")
        ax.set_xlabel("world x (m), away from the robot")
        ax.grid(alpha=0.3)
        ax.autoscale_view()
    ax0.set_ylabel("world y (m), robot's left")
    fig.suptitle(title)
    out = _save(fig, path)
    plt.close(fig)
    return out


__all__ = ["plot_initial_poses"]
