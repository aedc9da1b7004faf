"""Scripted stand-ins for the teleoperator: seeded variation of object placement and in-hand pose per task,
drawn the way a person teleoperating would vary them (never on the evaluation grid).

A scripted demonstrator may read ground-truth poses (to place the socket on the bolt); the learner may not:
ground truth goes only into `Demonstration.meta`.
"""

from __future__ import annotations

import numpy as np

TASK_STEPS = {
    # task name -> the step kinds (with labels) its demonstrations contain, in order
    "socket_on_bolt": (("VV", "place socket on bolt"),),
    "grasp_ratchet": (("RV", "pregrasp"), ("RP", "close/lift")),
}


def socket_demo_variations(seed: int, n: int, *, r_xy_max_m: float = 0.02, r_theta_max_rad: float = 0.2,
                           b_xy_max_m: float = 0.03) -> dict[str, np.ndarray]:
    """Seeded in-hand ratchet poses and bolt-platform offsets for n socket-on-bolt demonstrations.

    Drawn uniformly in a disc of radius r_xy_max_m (in-hand xy), in [−r_theta_max_rad, r_theta_max_rad]
    (in-hand angle about z) and a disc of radius b_xy_max_m (platform xy): continuous draws, so almost surely
    none lies on the paper's 125-trial grid (000 §IV-D), which is reserved for evaluation.

    Returns:
      {"r_xy": (n, 2) m, "r_theta": (n,) rad, "b_xy": (n, 2) m} float32.
    """
    if n < 1:
        raise ValueError(f"n: expected >= 1 demonstrations, got {n}")
    rng = np.random.default_rng(seed)

    def disc(radius):
        ang = rng.uniform(0, 2 * np.pi, n)
        rad = radius * np.sqrt(rng.uniform(0, 1, n))
        return np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)

    r_xy = disc(r_xy_max_m)
    r_theta = rng.uniform(-r_theta_max_rad, r_theta_max_rad, n)
    b_xy = disc(b_xy_max_m)
    return {"r_xy": r_xy.astype(np.float32), "r_theta": r_theta.astype(np.float32), "b_xy": b_xy.astype(np.float32)}
