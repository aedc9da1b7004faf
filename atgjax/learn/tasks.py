"""The scripted demonstration tasks: what each demonstrates, in which scene, and how a teleoperator varies it.

Two grasping tasks (the socket-on-bolt demonstrations of the socket study live in `atgjax.studies.socket_demos`),
and the five subtasks of the ratchet task (000 §IV-A, `RATCHET_SUBTASKS`; scripted in
`atgjax.studies.ratchet_demos`):

- "grasp_ratchet" (000 §IV-A/B, subtask a): the ratchet rests in the tool holder of scene "ratchet_task";
  the right hand reaches a pregrasp above the handle (a_RV, relative to the ratchet's features), moves down
  and closes the fingers (a_RP, end-effector frame; the weld `grasp` is activated at the pose reached), and
  lifts the ratchet out of the holder (a_RP, end-effector frame). Keyframes: in holder (no hand), pregrasp,
  grasped in the holder, lifted (the four aspects of 000 Fig. 8's first ATG).
- "grasp_drill" (001 §IV-B, 002 §2): the drill stands on the table of scene "drill"; the left hand reaches a
  pregrasp behind the handle (a_RV), moves onto the handle and closes the fingers (a_RP, end-effector frame,
  the weld `grasp` added by `atgjax.sim.grasp.build_model_with_weld`), and lifts the drill (a_RP).

- The ratchet task's later subtasks, scene "ratchet_task", right hand; each demonstration starts where the
  previous subtask ends (its scripted demonstrator first replays the earlier subtasks, unrecorded):
  "mate_socket" (b): ratchet held and lifted above the holder -> socket above the bolt (a_VV) -> mated (a_RP, body
  frame, with the structural search); "tighten_bolt" (c): mated -> turned clockwise -> turned back
  counter-clockwise (two a_RP, end-effector frame: the paper's type a_2 turns about the socket axis);
  "remove_socket" (d): turned back -> socket lifted off the bolt (a_RP, end-effector frame); "return_ratchet" (e):
  ratchet held above the bolt -> in the holder slot, still held (a_VV between ratchet and holder features) ->
  released, hand retreated out of view (a_RP, end-effector frame).

Variation is drawn per demonstration from a seeded generator, continuous and uniform in small ranges (what a
person resetting the scene by hand would produce): the holder's place on the table and the ratchet's place in
the holder (slide along the slot, small lateral shift and yaw); the drill's place and yaw; the hand's start;
for the ratchet subtasks also the bolt platform's place, the socket's height above the bolt at the a_VV's end,
the handle's yaw at the mating, the turn angle, the removal lift and the ratchet's place along the slot when it is
put back.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atgjax.learn.demonstration import Step

# The ratchet task's five subtasks in order (000 §IV-A: a to e) and the paper's demonstrations of each.
RATCHET_SUBTASKS = ("grasp_ratchet", "mate_socket", "tighten_bolt", "remove_socket", "return_ratchet")
PAPER_DEMOS = {"grasp_ratchet": 2, "mate_socket": 4, "tighten_bolt": 1, "remove_socket": 1, "return_ratchet": 4}
TASKS = ("grasp_ratchet", "grasp_drill") + RATCHET_SUBTASKS[1:]
MATE_SEARCH_SIGMA_M = 0.002  # the mating a_RP's structural-search std per axis (2 x the socket's radial clearance)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One scripted task.

    Attributes:
      name: task name (the `Demonstration.task`).
      scene: `atgjax.sim` scene; side: the active hand ("right" / "left"); camera: the perceiving camera.
      object_body: the grasped body; weld: the grasp weld's equality name.
      steps: the demonstrated steps, in order (kinds, hand, references, labels).
      max_clusters, cluster_distance_m: perception sizes for this scene.
      oracle_points: the diagnostic oracle's features for this scene, ((body, ((x, y, z), ...)), ...) object
        frame, metres, tool first (`atgjax.perception.PerceptionConfig.features = "oracle"`); None: the
        perception's default `atgjax.perception.ORACLE_POINTS` (ratchet and bolt platform).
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
    oracle_points: tuple | None = None

    @property
    def palm(self) -> str:
        return f"{self.side}_palm"


# The oracle's features in scene "ratchet_task" (object frames, metres; atgjax/sim/assets/ratchet_task.xml):
# the ratchet (grip point and handle top, head, socket centre and tip), the bolt platform (bolt top and base, plate
# centre and corners) as in the socket scene, and the tool holder (base top corners, post outer faces). The oracle's
# clusters are bodies, so the ratchet resting in the holder is its own cluster; the grip point makes it the cluster
# nearest the hand at the pregrasp (the a_RV's source, `atgjax.learn.identify`), ahead of the holder's posts.
RATCHET_TASK_ORACLE_POINTS = (
    ("ratchet", ((0.0, 0.0, 0.007), (-0.04, 0.0, 0.007), (0.06, 0.0, 0.007), (0.13, 0.0, 0.01),
                 (0.13, 0.02, 0.01), (0.13, -0.02, 0.01), (0.13, 0.0, -0.03), (0.13, 0.0, -0.0465))),
    ("bolt_platform", ((0.0, 0.0, 0.030), (0.0, 0.0, 0.010), (-0.05, 0.0, 0.010), (0.05, 0.05, 0.010),
                       (0.05, -0.05, 0.010), (-0.05, 0.05, 0.010), (-0.05, -0.05, 0.010), (0.05, 0.0, 0.010))),
    ("tool_holder", ((0.04, 0.03, 0.045), (0.04, -0.03, 0.045), (-0.04, 0.03, 0.045), (-0.04, -0.03, 0.045),
                     (0.02, 0.026, 0.06), (-0.02, 0.026, 0.06), (0.02, -0.026, 0.06), (-0.02, -0.026, 0.06))),
)


def _ratchet_subtask(name: str, steps: tuple[Step, ...]) -> TaskSpec:
    return TaskSpec(name, "ratchet_task", "right", "overhead", "ratchet", "grasp", steps, max_clusters=4,
                    cluster_distance_m=0.035, oracle_points=RATCHET_TASK_ORACLE_POINTS)


def task_spec(name: str) -> TaskSpec:
    """The `TaskSpec` of task `name` (one of `TASKS`)."""
    hand = "right_palm"
    if name == "mate_socket":
        return _ratchet_subtask(name, (
            Step("VV", hand=hand, label="socket above the bolt"),
            Step("RP", hand=hand, reference="body", structural_search=True, search_sigma_m=MATE_SEARCH_SIGMA_M,
                 label="mate the socket"),
        ))
    if name == "tighten_bolt":
        return _ratchet_subtask(name, (
            Step("RP", hand=hand, reference="end_effector", label="turn clockwise"),
            Step("RP", hand=hand, reference="end_effector", label="turn counter-clockwise"),
        ))
    if name == "remove_socket":
        return _ratchet_subtask(name, (
            Step("RP", hand=hand, reference="end_effector", label="lift the socket off the bolt"),
        ))
    if name == "return_ratchet":
        return _ratchet_subtask(name, (
            Step("VV", hand=hand, label="ratchet into the holder"),
            Step("RP", hand=hand, reference="end_effector", label="release and retreat"),
        ))
    if name == "grasp_ratchet":
        hand = "right_palm"
        return TaskSpec(name, "ratchet_task", "right", "overhead", "ratchet", "grasp", (
            Step("RV", hand=hand, label="pregrasp"),
            Step("RP", hand=hand, reference="end_effector", label="grasp (close fingers)"),
            Step("RP", hand=hand, reference="end_effector", label="lift out of the holder"),
        ), max_clusters=4, cluster_distance_m=0.035, oracle_points=RATCHET_TASK_ORACLE_POINTS)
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
    return _grasp_draws(np.random.default_rng(seed), n, holder_xy_max_m, slide_max_m, lateral_max_m, yaw_max_rad,
                        hand_xy_max_m)


def _grasp_draws(rng, n, holder_xy_max_m, slide_max_m, lateral_max_m, yaw_max_rad, hand_xy_max_m):
    return {"holder_xy": _disc(rng, holder_xy_max_m, n), "slide": rng.uniform(-slide_max_m, slide_max_m, n),
            "lateral": rng.uniform(-lateral_max_m, lateral_max_m, n), "yaw": rng.uniform(-yaw_max_rad, yaw_max_rad, n),
            "hand_xy": _disc(rng, hand_xy_max_m, n)}


def ratchet_subtask_variations(task: str, seed: int, n: int, *, holder_xy_max_m: float = 0.02,
                               slide_max_m: float = 0.012, lateral_max_m: float = 0.002, yaw_max_rad: float = 0.05,
                               hand_xy_max_m: float = 0.02, bolt_xy_max_m: float = 0.02,
                               approach_height_m: tuple[float, float] = (0.008, 0.012),
                               turn_rad: tuple[float, float] = (1.00, 1.10),
                               remove_lift_m: tuple[float, float] = (0.07, 0.09),
                               return_slide_max_m: float = 0.008,
                               mate_yaw_rad: tuple[float, float] = (0.26, 0.36)) -> dict[str, np.ndarray]:
    """Seeded placements for n demonstrations of a later ratchet subtask (one of `RATCHET_SUBTASKS[1:]`).

    A demonstration of subtask k replays subtasks a..k-1 first (unrecorded), so it draws the variation of the
    whole chain: the grasp's (as `ratchet_variations`) plus the keys below, from one generator seeded by
    (seed, k), so each subtask's demonstrations differ from the others'. Ranges are uniform; (lo, hi) pairs
    are intervals.

    Returns:
      the keys of `ratchet_variations` and {"bolt_xy": (n, 2) bolt platform offset on the table, world, m;
       "approach_height": (n,) socket tip above the bolt top at the a_VV's end, m; "turn": (n,) magnitude of each
       tightening turn about the socket axis, rad (about 60°: the nut turns by it less a 0-10° catch and the grasp's
       compliance, and must reach 30°); "remove_lift": (n,) hand lift removing the socket, m;
       "return_slide": (n,) the ratchet's place along the holder slot (holder x) when put back, m; "mate_yaw": (n,)
       the handle's yaw in the bolt platform's frame at the mating, rad (+ = counter-clockwise from above: the
       clockwise strokes then keep the palm within reach and the handle clear of the holder's posts)} float64.
    """
    if task not in RATCHET_SUBTASKS[1:]:
        raise ValueError(f"task: expected one of {RATCHET_SUBTASKS[1:]}, got {task!r}")
    if n < 1:
        raise ValueError(f"n: expected >= 1 demonstrations, got {n}")
    rng = np.random.default_rng([int(seed), RATCHET_SUBTASKS.index(task)])
    out = _grasp_draws(rng, n, holder_xy_max_m, slide_max_m, lateral_max_m, yaw_max_rad, hand_xy_max_m)
    out.update({"bolt_xy": _disc(rng, bolt_xy_max_m, n), "approach_height": rng.uniform(*approach_height_m, n),
                "turn": rng.uniform(*turn_rad, n), "remove_lift": rng.uniform(*remove_lift_m, n),
                "return_slide": rng.uniform(-return_slide_max_m, return_slide_max_m, n),
                "mate_yaw": rng.uniform(*mate_yaw_rad, n)})
    return out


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
    """The seeded variations of `task` (`ratchet_variations`, `drill_variations` or
    `ratchet_subtask_variations`)."""
    if task == "grasp_ratchet":
        return ratchet_variations(seed, n, **kwargs)
    if task == "grasp_drill":
        return drill_variations(seed, n, **kwargs)
    if task in RATCHET_SUBTASKS:
        return ratchet_subtask_variations(task, seed, n, **kwargs)
    raise ValueError(f"task: expected one of {TASKS}, got {task!r}")


__all__ = ["MATE_SEARCH_SIGMA_M", "PAPER_DEMOS", "RATCHET_SUBTASKS", "RATCHET_TASK_ORACLE_POINTS", "TASKS", "TaskSpec",
           "drill_variations", "ratchet_subtask_variations", "ratchet_variations", "task_spec", "variations"]
