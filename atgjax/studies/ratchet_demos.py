"""Scripted demonstrations of the ratchet task's five subtasks (000 §IV-A), each with its keyframes and action types.

The scripted demonstrator stands in for the teleoperator (000 §III-B1): it reads ground truth (where the socket,
the bolt and the holder are), the learner does not (ground truth goes only into `Demonstration.meta["truth"]`).
Physics is C MuJoCo, perception the project's (`atgjax.perception.observe`: render -> plane + clusters ->
hierarchical CNN features, or the diagnostic oracle features), as in `atgjax.learn.demonstrators`.

Each demonstration starts where the previous subtask ends: the script of subtask k first replays the scripts of
subtasks a..k-1 (unrecorded, with the demonstration's own seeded variation), then records subtask k:

    subtask            keyframes (T)                                          steps (demonstration types)
    a grasp_ratchet    in holder (no hand), pregrasp, grasped in the holder,  a_RV, a_RP (hand), a_RP (hand)
                       grasped out of the holder (lifted 8 cm)
    b mate_socket      held above the holder, socket 8-12 mm above the bolt,  a_VV, a_RP (body frame, search)
                       handle at yaw 15-21°, mated (socket pressed on)
    c tighten_bolt     mated, turned clockwise, turned back                   a_RP (hand), a_RP (hand)
    d remove_socket    turned back, socket lifted off the bolt                a_RP (hand)
    e return_ratchet   held above the bolt, in the holder slot (held),        a_VV, a_RP (hand)
                       released (hand out of view)

The mating (b) turns the handle to a yaw of 15-21° (variation `mate_yaw`, bolt platform frame) during its a_VV and
its a_RP presses: the palm target `MATE_PRESS_M` (15 mm) below the seated pose. The held ratchet hangs 12-18°
tilted in the compliant grasp, and a socket only aimed at the seat stopped 2-3 mm up (4 mm without a press), where
a turn half-drives the nut or misses it; pressed, it seats 1.0-2.5 mm up (tilt 6-13° in three measured), within `mated`'s 3 mm.

The turns of (c) are the paper's type a_2 demonstrations: the palm moves on a circle about the socket axis while
it yaws by the same angle (`DemoSim.move_arc`, `TURN_STEPS` physics steps), so with the socket 0.13 m from the grip
along the handle each turn's a_RP, in the hand frame, has a position offset 0.13 (1 - cos θ, -sin θ, 0) m and a yaw
of θ (θ < 0: clockwise seen from above, the tightening direction of a right-hand thread). Each stroke is 57-63°
(variation `turn`): the nut turns by the stroke less the lugs' catch (0-10°) and the grasp's compliance, and
`tightened` needs 30° (0.45-0.55 rad strokes gave 17-31°). Starting at +15-21° the clockwise stroke ends at
-36..-48°: the palm stays inside the 0.75 m reach sphere (at most 0.741 m from the shoulder; from yaw 0 it would
end ~2 cm outside) and the handle clear of the holder's posts (reached at a seated yaw of about +52°). The engaged
socket turns the scene's nut (hinge `bolt_turn`, + = clockwise; its lugs ratchet, so the counter-clockwise stroke
leaves it): the demonstrator only moves the hand, the physics does the rest, and the ground truth records the nut's
angle and every keyframe's subtask predicates (`subtask_truth`). Measured (C MuJoCo, seeds 0 and 1, all 24
demonstrations of the paper's counts): every subtask's predicate holds at its end; the bolt at 47.8-57.6° after
(c) (the return stroke moves it less than 2°: tests/test_ratchet_atgs.py).

    >>> demos = record_ratchet_task(seed=0, width=67, height=67)        # {subtask: RecordedSubtask}
    >>> demos["mate_socket"].demos                                       # 4 Demonstrations, steps a_VV, a_RP
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from atgjax.learn.demonstration import Demonstration
from atgjax.learn.demonstrators import (
    RATCHET_IN_HOLDER_Z_M,
    SCRIPTS,
    DemoSim,
    record_scripted,
)
from atgjax.learn.tasks import PAPER_DEMOS, RATCHET_SUBTASKS, task_spec, variations
from atgjax.sim.ratchet import SUBTASKS as SIM_SUBTASKS

# Demonstrator geometry (metres); see atgjax/sim/assets/ratchet_task.xml and atgjax.sim.scenes.DIMENSIONS.
MATE_VIA_ABOVE_M = 0.03  # the a_VV's via point: the socket this much above its end pose, then straight down
MATE_PRESS_M = 0.015  # the mating drop aims the palm this far below the seated pose (the hand presses the socket)
VV_PASSES = 2  # corrective passes on the measured error (the held ratchet's weight sags the palm)
RETURN_ABOVE_M = 0.06  # putting back: the ratchet first above its slot, then straight down
RETURN_CLEARANCE_M = 0.002  # ... to this far above its resting height; it settles when released
RETREAT_UP_M = 0.06  # after the release the palm rises clear of the posts, ...
RETREAT_M = (-0.12, -0.06, 0.15)  # ... then moves by this in its own frame (back along the handle, up): out of view
TURN_SEGMENTS = 16  # chords of each turn's arc
TURN_STEPS = 320  # physics steps (5 ms) per turn: 1.6 s (a fast turn lags behind the hand's compliance)


# The simulator predicate (`atgjax.sim.ratchet.SUBTASKS`) that judges each subtask at its end (000 §IV-B, Table I).
SUBTASK_PREDICATE = dict(zip(RATCHET_SUBTASKS, SIM_SUBTASKS))


def _bolt_hinge_qpos(model) -> int | None:
    """qpos address of the bolt's hinge (a hinge joint whose name contains "bolt"), None if the scene has none."""
    import mujoco

    for j in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
        if "bolt" in name and int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE):
            return int(model.jnt_qposadr[j])
    return None


def _site(sim: DemoSim, name: str) -> np.ndarray:
    return np.array(sim.data.site_xpos[sim._name_id("site", name)], np.float64)


def _truth(sim: DemoSim) -> dict:
    """Ground truth of the ratchet scene now (evaluation only: positions world metres, angles radians)."""
    from atgjax.sim.scenes import DIMENSIONS

    m, d = sim.model, sim.data
    p, r = sim.body_pose("ratchet")
    tip, top = _site(sim, "socket_tip"), _site(sim, "bolt_top")
    seat = top - np.array([0.0, 0.0, DIMENSIONS["bolt_height_above_plate"]])
    adr = _bolt_hinge_qpos(m)
    mocap = lambda body: np.array(d.mocap_pos[int(m.body_mocapid[sim._name_id("body", body)])])  # noqa: E731
    return {"ratchet_pos": p.tolist(), "ratchet_yaw": float(np.arctan2(r[1, 0], r[0, 0])),
            "palm_pos": sim.body_pose("right_palm")[0].tolist(), "holder_pos": mocap("tool_holder").tolist(),
            "bolt_platform_pos": mocap("bolt_platform").tolist(), "socket_tip": tip.tolist(), "bolt_top": top.tolist(),
            "socket_seat_error_m": float(np.linalg.norm(tip - seat)),
            "socket_axis_offset_m": float(np.linalg.norm(tip[:2] - top[:2])),
            "bolt_angle_rad": None if adr is None else float(d.qpos[adr]),
            "grasp_active": bool(d.eq_active[sim._name_id("equality", sim.spec.weld)])}


def subtask_truth(sim: DemoSim) -> dict:
    """The simulator's subtask predicates now (`atgjax.sim.ratchet.subtask_status` on a forwarded copy of the sim's
    MjData, so the simulation itself is untouched): {"grasped", "mated", "tightened", "removed", "replaced": bool,
    "bolt_angle_rad": float (radians, + = clockwise from above)}."""
    import copy

    import mujoco

    from atgjax.sim.ratchet import subtask_status

    d = copy.copy(sim.data)
    mujoco.mj_forward(sim.model, d)
    return {k: (float(v) if k == "bolt_angle_rad" else bool(v)) for k, v in subtask_status(sim.model, d).items()}


def _phase_mate(sim: DemoSim, var: dict):
    """(b) Mate the socket to the bolt; yields (holding, truth) per keyframe (3).

    The a_VV brings the socket tip onto the bolt axis, `approach_height` above the bolt top, with the handle turned
    to yaw `mate_yaw` in the bolt platform's frame (about +15°: the 60° clockwise stroke of (c) then stays inside
    the palm's reach and the handle clear of the holder's posts); the a_RP presses the socket down onto the plate:
    the palm target `MATE_PRESS_M` below the seated pose (measured: the position actuators and the lugs' springs
    leave a socket only aimed at the seat 2-3 mm up, where a turn half-drives the nut or misses it)."""
    yield True, _truth(sim)
    # a_VV: turn the handle about the palm to the mating yaw (the palm's rotation is a yaw), the tip onto the bolt
    # axis via a point above it, then corrective passes on the measured tip error.
    goal = _site(sim, "bolt_top") + np.array([0.0, 0.0, float(var["approach_height"])])
    _, r_platform = sim.body_pose("bolt_platform")
    _, r_ratchet = sim.body_pose("ratchet")
    yaw_platform = float(np.arctan2(r_platform[1, 0], r_platform[0, 0]))
    turn = _wrap(yaw_platform + float(var["mate_yaw"]) - float(np.arctan2(r_ratchet[1, 0], r_ratchet[0, 0])))
    pos, rot = sim.hand_target("right")
    palm = sim.body_pose("right_palm")[0]
    tip_turned = palm + _rot_z(turn) @ (_site(sim, "socket_tip") - palm)
    above = np.array([0.0, 0.0, MATE_VIA_ABOVE_M])
    sim.move("right", pos + goal + above - tip_turned, rot + np.array([0.0, 0.0, turn]))
    for _ in range(VV_PASSES):
        sim.move("right", sim.hand_target("right")[0] + goal - _site(sim, "socket_tip"))
    yield True, _truth(sim)
    # a_RP in the body frame with the structural search flagged: press the socket straight down onto the plate.
    drop = float(_site(sim, "socket_tip")[2] - _site(sim, "bolt_base")[2]) + MATE_PRESS_M
    sim.move("right", sim.hand_target("right")[0] - np.array([0.0, 0.0, drop]))
    yield True, _truth(sim)


def _wrap(a: float) -> float:
    """Angle a (radians) wrapped to (-pi, pi]."""
    return float(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _phase_tighten(sim: DemoSim, var: dict):
    """(c) Two tightening turns about the socket axis (clockwise, then back); yields 3 keyframes."""
    yield True, _truth(sim)
    axis = _site(sim, "bolt_top")[:2]  # the mated socket's axis is the bolt's
    sim.move_arc("right", axis, -float(var["turn"]), TURN_SEGMENTS, move_steps=TURN_STEPS)
    yield True, _truth(sim)
    sim.move_arc("right", axis, float(var["turn"]), TURN_SEGMENTS, move_steps=TURN_STEPS)
    yield True, _truth(sim)


def _phase_remove(sim: DemoSim, var: dict):
    """(d) Lift the socket off the bolt along the palm's z (hand frame: the palm's rotation is a yaw)."""
    yield True, _truth(sim)
    pos, _ = sim.hand_target("right")
    palm_z = sim.body_pose("right_palm")[1][:, 2]
    sim.move("right", pos + float(var["remove_lift"]) * palm_z)
    yield True, _truth(sim)


def _phase_return(sim: DemoSim, var: dict):
    """(e) Put the ratchet back into the holder slot and let go; yields 3 keyframes."""
    yield True, _truth(sim)
    holder, holder_rot = sim.body_pose("tool_holder")
    goal = holder + holder_rot @ np.array([float(var["return_slide"]), 0.0, RATCHET_IN_HOLDER_Z_M + RETURN_CLEARANCE_M])
    # a_VV: the ratchet aligned with the slot above it, then straight down into it (re-aimed on the measured pose).
    for k in range(1 + VV_PASSES):
        up = np.array([0.0, 0.0, RETURN_ABOVE_M if k < VV_PASSES else 0.0])
        palm, rot = sim.palm_pose_for("right", "ratchet", goal + up, holder_rot)
        sim.move("right", palm, rot)
    yield True, _truth(sim)
    # a_RP (hand frame): release, rise clear of the posts, leave the overhead camera's view.
    sim.release("right", sim.spec.weld)
    pos, _ = sim.hand_target("right")
    palm_rot = sim.body_pose("right_palm")[1]
    sim.move("right", pos + palm_rot @ np.array([0.0, 0.0, RETREAT_UP_M]))
    sim.move("right", pos + palm_rot @ np.asarray(RETREAT_M))
    yield False, _truth(sim)


PHASES = {"grasp_ratchet": SCRIPTS["grasp_ratchet"], "mate_socket": _phase_mate, "tighten_bolt": _phase_tighten,
          "remove_socket": _phase_remove, "return_ratchet": _phase_return}


def subtask_script(task: str):
    """The demonstrator of subtask `task`: replays the earlier subtasks (unrecorded), then records `task`.

    Returns a generator function (sim, variation row) -> yields (holding, truth) per keyframe of `task`; each truth
    has "status": `subtask_truth` at that keyframe (the simulator's predicates: evaluation only)."""
    if task not in RATCHET_SUBTASKS:
        raise ValueError(f"task: expected one of {RATCHET_SUBTASKS}, got {task!r}")
    k = RATCHET_SUBTASKS.index(task)

    def script(sim: DemoSim, var: dict):
        for earlier in RATCHET_SUBTASKS[:k]:
            for _ in PHASES[earlier](sim, var):
                pass
        for holding, truth in PHASES[task](sim, var):
            yield holding, {**truth, "status": subtask_truth(sim)}

    return script


def ratchet_sim(*, width: int | None = None, height: int | None = None, features: str = "cnn",
                n_per_layer=None, cnn_params=None, seed: int = 0, **kwargs) -> DemoSim:
    """One `DemoSim` of scene "ratchet_task" for all five subtasks, with the project's default perception:
    `atgjax.perception.PerceptionConfig`'s image size and features per layer (8 conv5 features: the untrained
    embedded weights' conv4/conv3 tuples do not repeat across views) unless given; features "cnn" or "oracle"."""
    from atgjax.perception import PerceptionConfig

    pc = PerceptionConfig()
    return DemoSim(task_spec("grasp_ratchet"), cnn_params=cnn_params, width=pc.width if width is None else width,
                   height=pc.height if height is None else height,
                   n_per_layer=pc.n_per_layer if n_per_layer is None else tuple(n_per_layer), seed=seed,
                   features=features, **kwargs)


@dataclasses.dataclass
class RecordedSubtask:
    """The demonstrations of one subtask and how they were made.

    Attributes:
      task: subtask name; demos: its D `Demonstration`s; geom_ids: (D, T, H, W) int32 renderer segmentation
        per keyframe (evaluation and drawings only); seconds: wall time of the recording; physics_s,
        perception_s: the sim's time in C MuJoCo and in the JAX perception (first call includes its compile).
    """

    task: str
    demos: list[Demonstration]
    geom_ids: np.ndarray
    seconds: float
    physics_s: float
    perception_s: float

    @property
    def end_status(self) -> list[dict]:
        """Per demonstration, the simulator's predicates at its last keyframe (`subtask_truth`)."""
        return [demo.meta["truth"][-1]["status"] for demo in self.demos]


def record_subtask(task: str, seed: int, n_demos: int | None = None, *, sim: DemoSim | None = None,
                   variation_kwargs: dict | None = None, **sim_kwargs) -> RecordedSubtask:
    """Record `n_demos` scripted demonstrations of ratchet subtask `task` (same seed, same demonstrations).

    Args:
      task: one of `atgjax.learn.tasks.RATCHET_SUBTASKS`.
      seed: seeds the variations (`atgjax.learn.tasks.variations`) and the perception's RANSAC keys.
      n_demos: D (default the paper's: `PAPER_DEMOS`).
      sim: a `ratchet_sim` to reuse (its compiled perception); else one is built from `sim_kwargs`.
      variation_kwargs: ranges passed to the variation sampler.

    Raises:
      ValueError: unknown task, n_demos < 1, or a keyframe where perception found no cluster.
    """
    spec = task_spec(task)
    if task not in RATCHET_SUBTASKS:
        raise ValueError(f"task: expected one of {RATCHET_SUBTASKS}, got {task!r}")
    n_demos = PAPER_DEMOS[task] if n_demos is None else int(n_demos)
    var = variations(task, seed, n_demos, **(variation_kwargs or {}))
    sim = ratchet_sim(seed=seed, **sim_kwargs) if sim is None else sim
    before = dict(sim.timings)
    t0 = time.perf_counter()
    demos, geom = record_scripted(sim, subtask_script(task), var, seed, spec=spec, return_views=True)
    return RecordedSubtask(task, demos, geom, time.perf_counter() - t0,
                           sim.timings["physics_s"] - before["physics_s"],
                           sim.timings["perception_s"] - before["perception_s"])


def record_ratchet_task(seed: int = 0, n_demos: dict | None = None, *, sim: DemoSim | None = None,
                        tasks=RATCHET_SUBTASKS, **sim_kwargs) -> dict[str, RecordedSubtask]:
    """Record the demonstrations of the ratchet task's subtasks (default all five, the paper's counts: 2, 4, 1, 1,
    4) with one `DemoSim`.

    Args:
      seed: the master seed (each subtask draws its variations from (seed, subtask index)).
      n_demos: {subtask: D} overriding `PAPER_DEMOS`; tasks: the subtasks recorded, in order.
      sim_kwargs: for `ratchet_sim` (width, height, features, n_per_layer, cnn_params, ...).

    Returns:
      {subtask: `RecordedSubtask`} in `tasks` order.
    """
    counts = {**PAPER_DEMOS, **(n_demos or {})}
    unknown = sorted(set(counts) - set(RATCHET_SUBTASKS)) + [t for t in tasks if t not in RATCHET_SUBTASKS]
    if unknown:
        raise ValueError(f"n_demos/tasks: unknown subtasks {unknown}, expected names from {RATCHET_SUBTASKS}")
    sim = ratchet_sim(seed=seed, **sim_kwargs) if sim is None else sim
    return {t: record_subtask(t, seed, counts[t], sim=sim) for t in tasks}


__all__ = ["PHASES", "SUBTASK_PREDICATE", "RecordedSubtask", "ratchet_sim", "record_ratchet_task", "record_subtask",
           "subtask_script", "subtask_truth"]
