"""The 22 settings of the ratchet-task experiment (ratchet paper 000 §IV-B, Fig. 10) and the paper's Table I.

"For the first 16 settings, the bolt platform is moved away 5 cm from the demonstrated position and the tool
holder is placed at 16 different locations on a four by four grid that are 1 cm apart. For the other 6
settings, different bolt platform positions and orientations and one randomly chosen tool holder position on
the four by four grid are set."

A setting is an offset of the tool holder (with the ratchet resting in it) in the table plane from its
demonstrated position, and an offset + yaw of the bolt platform from its demonstrated pose (world frame,
metres / radians). The paper does not say in which direction the platform moved by 5 cm, nor how far the 6
other poses are; those are config values (`bolt_shift_m`, `other_bolt_radius_m`, `other_bolt_yaw_rad`) with
the defaults below. The 4 x 4 holder grid is centred on the demonstrated holder position (offsets ±0.5 and
±1.5 cm on world x and y). The 6 other settings draw their platform pose and holder cell from a seeded
generator.

    settings = paper_settings(seed=0)                  # (22,) Setting rows, as the paper
    rows = settings_array(settings)                    # (22, 5): holder x, y; bolt x, y, yaw
"""

from __future__ import annotations

import dataclasses

import numpy as np

SUBTASKS = ("a", "b", "c", "d", "e")
SUBTASK_NAMES = {
    "a": "grasp the ratchet",
    "b": "mate the socket to the bolt",
    "c": "tighten the bolt",
    "d": "remove the socket",
    "e": "put the ratchet back",
}

# Table I (000 §IV-B): successful trials / total trials per subtask, and the complete task. Totals differ from
# the 22 settings because grasping was retried twice (24 attempts) and tightening was skipped where mating failed.
PAPER_TABLE_I = {"a": (22, 24), "b": (19, 22), "c": (18, 19), "d": (22, 22), "e": (18, 22)}
PAPER_COMPLETE = (14, 24)

N_GRID = 16  # the first 16 settings: holder on the 4 x 4 grid, platform shifted by bolt_shift_m
N_OTHER = 6  # the other 6: other platform poses, one random holder cell each
GRID_SIDE = 4
GRID_STEP_M = 0.01  # "1 cm apart"
BOLT_SHIFT_M = (0.0, 0.05)  # "moved away 5 cm": +y (to the robot's left, away from the holder), metres
OTHER_BOLT_RADIUS_M = 0.05  # the 6 other platform positions: uniform in a disc of this radius around the demo
OTHER_BOLT_YAW_RAD = 0.35  # ... and yaw uniform in [-this, this] (about 20 degrees)

COLUMNS = ("holder_x_m", "holder_y_m", "bolt_x_m", "bolt_y_m", "bolt_yaw_rad")


@dataclasses.dataclass(frozen=True)
class Setting:
    """One initial configuration (offsets from the demonstrated poses, world frame).

    Attributes:
      index: 0..21; group: "grid" (the 16) or "other" (the 6); cell: the holder's grid cell (row, col).
      holder_xy_m: (2,) tool-holder offset; bolt_xy_m: (2,) bolt-platform offset; bolt_yaw_rad: its yaw.
    """

    index: int
    group: str
    cell: tuple[int, int]
    holder_xy_m: tuple[float, float]
    bolt_xy_m: tuple[float, float]
    bolt_yaw_rad: float

    def row(self) -> np.ndarray:
        return np.array([*self.holder_xy_m, *self.bolt_xy_m, self.bolt_yaw_rad], np.float64)


def holder_grid(side: int = GRID_SIDE, step_m: float = GRID_STEP_M) -> np.ndarray:
    """(side², 2) holder offsets of the grid, row-major over (x row, y column), centred on (0, 0), metres."""
    if int(side) < 1:
        raise ValueError(f"side: expected a grid side >= 1, got {side!r}")
    if not step_m > 0:
        raise ValueError(f"step_m: expected a positive spacing in metres, got {step_m!r}")
    c = (np.arange(int(side)) - (int(side) - 1) / 2.0) * float(step_m)
    gx, gy = np.meshgrid(c, c, indexing="ij")
    return np.stack([gx.reshape(-1), gy.reshape(-1)], 1)


def paper_settings(seed: int = 0, *, bolt_shift_m=BOLT_SHIFT_M, grid_side: int = GRID_SIDE,
                   grid_step_m: float = GRID_STEP_M, n_other: int = N_OTHER,
                   other_bolt_radius_m: float = OTHER_BOLT_RADIUS_M,
                   other_bolt_yaw_rad: float = OTHER_BOLT_YAW_RAD) -> list[Setting]:
    """The paper's settings: grid_side² with the platform shifted by `bolt_shift_m` and the holder on the grid,
    then `n_other` with a seeded platform pose (offset uniform in a disc of `other_bolt_radius_m`, yaw uniform
    in [-other_bolt_yaw_rad, other_bolt_yaw_rad]) and a seeded holder cell. Defaults: the paper's 16 + 6 = 22.

    Raises:
      ValueError: a bad argument (named).
    """
    shift = np.asarray(bolt_shift_m, np.float64)
    if shift.shape != (2,) or not np.all(np.isfinite(shift)):
        raise ValueError(f"bolt_shift_m: expected a finite (x, y) pair in metres, got {bolt_shift_m!r}")
    if int(n_other) < 0:
        raise ValueError(f"n_other: expected >= 0 settings, got {n_other!r}")
    if not other_bolt_radius_m >= 0 or not other_bolt_yaw_rad >= 0:
        raise ValueError("other_bolt_radius_m and other_bolt_yaw_rad: expected >= 0, got "
                         f"{other_bolt_radius_m!r}, {other_bolt_yaw_rad!r}")
    grid = holder_grid(grid_side, grid_step_m)
    side = int(grid_side)
    out = []
    for i, h in enumerate(grid):
        out.append(Setting(i, "grid", (i // side, i % side), (float(h[0]), float(h[1])),
                           (float(shift[0]), float(shift[1])), 0.0))
    rng = np.random.default_rng(int(seed))
    for k in range(int(n_other)):
        ang = rng.uniform(-np.pi, np.pi)
        rad = float(other_bolt_radius_m) * np.sqrt(rng.uniform())
        yaw = rng.uniform(-float(other_bolt_yaw_rad), float(other_bolt_yaw_rad))
        cell = int(rng.integers(0, len(grid)))
        h = grid[cell]
        out.append(Setting(len(grid) + k, "other", (cell // side, cell % side), (float(h[0]), float(h[1])),
                           (float(rad * np.cos(ang)), float(rad * np.sin(ang))), float(yaw)))
    return out


def settings_array(settings) -> np.ndarray:
    """(S, 5) float64 rows in `COLUMNS` order."""
    settings = list(settings)
    if not settings:
        raise ValueError("settings: expected at least one setting")
    return np.stack([s.row() for s in settings])


def settings_perturbation(settings):
    """The settings as an `atgjax.sim.Perturbation` of scene "ratchet_task": the holder offset moves the tool
    holder with the ratchet resting in it (`obj_xy`), the platform offset and yaw are `b_xy` / `b_theta`; no
    in-hand part (the ratchet starts in the holder)."""
    from atgjax.sim.worlds import Perturbation

    rows = settings_array(settings).astype(np.float32)
    n = rows.shape[0]
    return Perturbation.create(np.zeros((n, 2)), np.zeros(n), rows[:, 2:4], obj_xy=rows[:, 0:2],
                               obj_theta=np.zeros(n), b_theta=rows[:, 4])


__all__ = [
    "COLUMNS", "N_GRID", "N_OTHER", "PAPER_COMPLETE", "PAPER_TABLE_I", "SUBTASKS", "SUBTASK_NAMES", "Setting",
    "holder_grid", "paper_settings", "settings_array", "settings_perturbation",
]
