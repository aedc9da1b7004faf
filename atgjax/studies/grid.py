"""The socket-placement test grid (ratchet paper 000 §IV-D, Fig. 11) and the demonstration distribution.

A perturbation P = (r_x, r_y, r_theta, b_x, b_y) is added to the scene's nominal configuration:
r_xy is the ratchet's offset in the hand's XY plane (metres), r_theta its angle about the hand's Z axis
(radians), b_xy the bolt platform's offset in the table plane (metres). The paper tests every combination of

    r_xy    in {(0, 0), (2, 0), (0, 2), (-2, 0), (0, -2)} cm
    r_theta in {-0.2, -0.1, 0, 0.1, 0.2} rad
    b_xy    in {(0, 0), (3, 0), (0, 3), (-3, 0), (0, -3)} cm

i.e. 5 x 5 x 5 = 125 trials. Trial index = 25 * i_rxy + 5 * i_rtheta + i_bxy (r_xy slowest, b_xy fastest).

Demonstrations are drawn from a *different*, continuous distribution (uniform discs / intervals, seeded), so
nothing the learner sees lies on the test grid.
"""

from __future__ import annotations

import numpy as np

# The paper's values, converted to metres / radians (000 §IV-D); one home: atgjax.sim.worlds.
from atgjax.sim.worlds import PAPER_B_XY_M, PAPER_R_THETA_RAD, PAPER_R_XY_M, grid_rows  # noqa: F401

# Column order of a perturbation row.
PERTURBATION_COLUMNS = ("r_x_m", "r_y_m", "r_theta_rad", "b_x_m", "b_y_m")


def paper_grid(r_xy_m=PAPER_R_XY_M, r_theta_rad=PAPER_R_THETA_RAD, b_xy_m=PAPER_B_XY_M) -> np.ndarray:
    """All combinations of the grid values, as perturbation rows.

    Args:
      r_xy_m: sequence of (x, y) ratchet in-hand offsets, metres, hand frame.
      r_theta_rad: sequence of ratchet in-hand angles about the hand's z axis, radians.
      b_xy_m: sequence of (x, y) bolt-platform offsets, metres, world (table) frame.

    Returns:
      (len(r_xy) * len(r_theta) * len(b_xy), 5) float64 rows (r_x, r_y, r_theta, b_x, b_y);
      r_xy varies slowest, b_xy fastest. With the defaults: the paper's 125 trials.

    Raises:
      ValueError: an xy entry is not a pair, or a list is empty.
    """
    r_xy = np.asarray(r_xy_m, dtype=np.float64)
    r_theta = np.asarray(r_theta_rad, dtype=np.float64).reshape(-1)
    b_xy = np.asarray(b_xy_m, dtype=np.float64)
    for name, arr in (("r_xy_m", r_xy), ("b_xy_m", b_xy)):
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
            raise ValueError(f"{name}: expected a non-empty list of (x, y) pairs, got shape {arr.shape}")
    if r_theta.size == 0:
        raise ValueError("r_theta_rad: expected a non-empty list of angles")
    return grid_rows(r_xy, r_theta, b_xy)


def select_trials(grid: np.ndarray, max_trials: int | None, seed: int = 0) -> np.ndarray:
    """Indices of the trials to run: all of them, or a seeded subset of `max_trials` (sorted).

    A subset is for smoke runs (the quick config); the full study always runs the whole grid.
    """
    n = grid.shape[0]
    if max_trials is None or int(max_trials) >= n:
        return np.arange(n)
    if int(max_trials) <= 0:
        raise ValueError(f"max_trials: expected a positive count or null, got {max_trials!r}")
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=int(max_trials), replace=False))


def sample_demo_perturbations(
    n: int,
    seed: int,
    r_xy_radius_m: float = 0.025,
    r_theta_range_rad: float = 0.25,
    b_xy_radius_m: float = 0.04,
) -> np.ndarray:
    """Seeded perturbations for the scripted demonstrations (never the test grid).

    r_xy and b_xy are uniform in discs of the given radii, r_theta uniform in
    [-r_theta_range_rad, r_theta_range_rad]. Continuous draws, so a demonstration coincides with a grid
    point with probability zero.

    Returns:
      (n, 5) float64 rows (r_x, r_y, r_theta, b_x, b_y).
    """
    if n <= 0:
        raise ValueError(f"n: expected a positive number of demonstrations, got {n}")
    rng = np.random.default_rng(seed)

    def disc(radius):
        rad = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
        ang = rng.uniform(-np.pi, np.pi, n)
        return np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)

    r_xy = disc(r_xy_radius_m)
    r_theta = rng.uniform(-r_theta_range_rad, r_theta_range_rad, n)
    b_xy = disc(b_xy_radius_m)
    return np.concatenate([r_xy, r_theta[:, None], b_xy], axis=1)
