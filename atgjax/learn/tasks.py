"""The scripted demonstration tasks: what each demonstrates, in which scene, and how a teleoperator varies it.

Two grasping tasks (the socket-on-bolt demonstrations live in `atgjax.studies.socket_demos`):

- "grasp_ratchet" (000 §IV-A/B, subtask a): the ratchet rests in the tool holder of scene "ratchet_task";
  the right hand reaches a pregrasp above the handle (a_RV, relative to the ratchet's features), moves down
  and closes the fingers (a_RP, end-effector frame; the weld `grasp` is activated at the pose reached), and
  lifts the ratchet out of the holder (a_RP, end-effector frame). Keyframes: in holder (no hand), pregrasp,
  grasped in the holder, lifted (the four aspects of 000 Fig. 8's first ATG).
- "grasp_drill" (001 §IV-B, 002 §2): the drill stands on the table of scene "drill"; the left hand reaches a
  pregrasp behind the handle (a_RV), moves onto the handle and closes the fingers (a_RP, end-effector frame,
  the weld `grasp` added by `atgjax.sim.grasp.build_model_with_weld`), and lifts the drill (a_RP).

Variation is drawn per demonstration from a seeded generator, continuous and uniform in small ranges (what a
person resetting the scene by hand would produce): the holder's place on the table and the ratchet's place in
the holder (slide along the slot, small lateral shift and yaw); the drill's place and yaw; the hand's start.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atgjax.learn.demonstration import Step

TASKS = ("grasp_ratchet", "grasp_drill")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One scripted task.

    Attributes:
      name: task name (the `Demonstration.task`).
      scene: `atgjax.sim` scene; side: the active hand ("right" / "left"); camera: the perceiving camera.
      object_body: the grasped body; weld: the grasp weld's equality name.
      steps: the demonstrated steps, in order (kinds, hand, references, labels).
      max_clusters, cluster_distance_m: perception sizes for this scene.
    """

    name: str
    scene: str
    side: str
    camera: str
    object_body: str
    weld: str
    steps: tuple[Step, ...]
    max_clusters: int
    cluster_distance_m: float

    @property
    def palm(self) -> str:
        return f"{self.side}_palm"


def task_spec(name: str) -> TaskSpec:
    """The `TaskSpec` of task `name` (one of `TASKS`)."""
    if name == "grasp_ratchet":
        hand = "right_palm"
        return TaskSpec(name, "ratchet_task", "right", "overhead", "ratchet", "grasp", (
            Step("RV", hand=hand, label="pregrasp"),
            Step("RP", hand=hand, reference="end_effector", label="grasp (close fingers)"),
            Step("RP", hand=hand, reference="end_effector", label="lift out of the holder"),
        ), max_clusters=4, cluster_distance_m=0.035)
    if name == "grasp_drill":
        hand = "left_palm"
        return TaskSpec(name, "drill", "left", "head_rgbd", "drill", "grasp", (
            Step("RV", hand=hand, label="pregrasp behind the handle"),
            Step("RP", hand=hand, reference="end_effector", label="grasp the handle"),
            Step("RP", hand=hand, reference="end_effector", label="lift"),
        ), max_clusters=3, cluster_distance_m=0.035)
    raise ValueError(f"task: expected one of {TASKS}, got {name!r}")


def _disc(rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    rad = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    return np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)


def ratchet_variations(seed: int, n: int, *, holder_xy_max_m: float = 0.02, slide_max_m: float = 0.012,
                       lateral_max_m: float = 0.002, yaw_max_rad: float = 0.05,
                       hand_xy_max_m: float = 0.02) -> dict[str, np.ndarray]:
    """Seeded placements for n ratchet-grasp demonstrations.

    Returns:
      {"holder_xy": (n, 2) holder offset on the table, world, m; "slide": (n,) ratchet offset along the slot
       (holder x), m; "lateral": (n,) across the slot, m; "yaw": (n,) ratchet yaw in the holder, rad;
       "hand_xy": (n, 2) offset of the hand's start, m} float64.
    """
    if n < 1:
        raise ValueError(f"n: expected >= 1 demonstrations, got {n}")
    rng = np.random.default_rng(seed)
    return {"holder_xy": _disc(rng, holder_xy_max_m, n), "slide": rng.uniform(-slide_max_m, slide_max_m, n),
            "lateral": rng.uniform(-lateral_max_m, lateral_max_m, n), "yaw": rng.uniform(-yaw_max_rad, yaw_max_rad, n),
            "hand_xy": _disc(rng, hand_xy_max_m, n)}


def drill_variations(seed: int, n: int, *, xy_max_m: float = 0.03, yaw_max_rad: float = 0.4,
                     hand_xy_max_m: float = 0.02) -> dict[str, np.ndarray]:
    """Seeded placements for n drill-grasp demonstrations.

    Returns:
      {"drill_xy": (n, 2) drill offset on the table, world, m; "yaw": (n,) drill yaw, rad;
       "hand_xy": (n, 2) offset of the hand's start, m} float64.
    """
    if n < 1:
        raise ValueError(f"n: expected >= 1 demonstrations, got {n}")
    rng = np.random.default_rng(seed)
    return {"drill_xy": _disc(rng, xy_max_m, n), "yaw": rng.uniform(-yaw_max_rad, yaw_max_rad, n),
            "hand_xy": _disc(rng, hand_xy_max_m, n)}


def variations(task: str, seed: int, n: int, **kwargs) -> dict[str, np.ndarray]:
    """The seeded variations of `task` (`ratchet_variations` or `drill_variations`)."""
    if task == "grasp_ratchet":
        return ratchet_variations(seed, n, **kwargs)
    if task == "grasp_drill":
        return drill_variations(seed, n, **kwargs)
    raise ValueError(f"task: expected one of {TASKS}, got {task!r}")


__all__ = ["TASKS", "TaskSpec", "drill_variations", "ratchet_variations", "task_spec", "variations"]
