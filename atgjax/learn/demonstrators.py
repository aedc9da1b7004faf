"""Scripted stand-ins for the teleoperator (000 §III-B1): they move the robot through a task with seeded
variation of object placement and in-hand pose, and mark the keyframes with `Recorder.keyframe(kind=...)`.

A scripted demonstrator may read ground-truth poses (where the ratchet lies, where the drill handle is); the
learner may not: ground truth goes only into `Demonstration.meta["truth"]`; observations hold only what the
robot perceives (`atgjax.perception.observe`: render -> table plane + Euclidean clusters ->
hierarchical CNN features -> world frame, plus robot frames, grasp flags and the wrist force).

Physics: C MuJoCo (`mujoco.mj_step`, host side, like a teleoperation session) driving the scene's position
actuators through `atgjax.actions.controllers.hand_ctrl`; every motion interpolates the hand targets
linearly over `move_steps` physics steps (5 ms each) and then holds them for `settle_steps`. Perception runs
the JAX renderer and CNN on `mjx.put_data` of the current state (one compile per scene and image size).

    >>> demos = record_task("grasp_ratchet", seed=0, n_demos=2, width=67, height=67)
    >>> res = build_atg(demos)   # distilled ATG: a_RV pregrasp, a_RP grasp, a_RP lift
"""

from __future__ import annotations

import functools
import time

import jax
import numpy as np

from atgjax.learn.demonstration import Demonstration
from atgjax.learn.recorder import Recorder
from atgjax.learn.tasks import RATCHET_SUBTASKS, TaskSpec, task_spec, variations

TASK_STEPS = {
    # task name -> the step kinds (with labels) its demonstrations contain, in order
    "socket_on_bolt": (("VV", "place socket on bolt"),),
    "grasp_ratchet": tuple((s.kind, s.label) for s in task_spec("grasp_ratchet").steps),
    "grasp_drill": tuple((s.kind, s.label) for s in task_spec("grasp_drill").steps),
    **{t: tuple((s.kind, s.label) for s in task_spec(t).steps) for t in RATCHET_SUBTASKS[1:]},
}

# Geometry the scripts use (metres; see atgjax.sim.scenes.DIMENSIONS and the scene XMLs).
RATCHET_IN_HOLDER_Z_M = 0.0525  # ratchet grip point above the holder origin when resting on its base
RATCHET_PREGRASP_HEIGHT_M = 0.05  # pregrasp: palm this far above the grasp pose
RATCHET_LIFT_M = 0.08
RATCHET_START_M = (0.40, -0.30, 0.95)  # right palm start, outside the overhead camera's view
DRILL_HOME_M = (0.6, 0.05, 0.84)  # drill origin (handle centre) resting on its battery
DRILL_GRASP_BACK_M = 0.030  # palm body behind the handle centre at the grasp (handle half depth + palm + gap)
DRILL_PREGRASP_BACK_M = 0.06  # pregrasp: this much further back along the drill's -x axis
DRILL_PALM_DROP_M = 0.005  # palm centre below the handle centre (clear of the drill body above)
DRILL_LIFT_M = 0.08
DRILL_START_M = (0.42, 0.32, 0.95)  # left palm start
DRILL_PARK_RIGHT_M = (0.25, -0.45, 0.95)  # the idle right hand, out of the head camera's view
FINGERS_OPEN, FINGERS_CLOSED = 0.0, 1.2  # finger joint targets, radians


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


def euler_xyz(rot: np.ndarray) -> np.ndarray:
    """Hinge angles (a, b, c) with rot = Rx(a)·Ry(b)·Rz(c) (the floating hand's rx, ry, rz joints), radians."""
    r = np.asarray(rot, np.float64)
    b = np.arcsin(np.clip(r[0, 2], -1.0, 1.0))
    return np.array([np.arctan2(-r[1, 2], r[2, 2]), b, np.arctan2(-r[0, 1], r[0, 0])])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _yaw_quat(a: float) -> np.ndarray:
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


@functools.lru_cache(maxsize=8)
def _observe_fn(pcfg):
    from atgjax.perception import observe

    return jax.jit(lambda mm, d, pp, k: observe(mm, d, pp, k, pcfg, holding=False))


class DemoSim:
    """One scene in C MuJoCo plus its JAX perception, for scripted demonstrations (host side).

    Args:
      spec: the `TaskSpec`.
      cnn_params: AlexNet conv parameters (default: `atgjax.vision.resolve_weights`, i.e. `$ATGJAX_WEIGHTS` or
        the seeded untrained default).
      width, height: image size, pixels; arch, n_per_layer, ransac_iters, dilate_px, min_cluster_px: perception.
      move_steps, settle_steps, start_settle_steps: physics steps per motion / hold / initial settling.
      cluster_distance_m: Euclidean cluster tolerance (default the task's).
      seed: RANSAC key seed.
      features: "cnn" (hierarchical CNN features) or "oracle" (the diagnostic ground-truth features of
        `spec.oracle_points`, one cluster per body; max_clusters becomes their count).
    """

    def __init__(self, spec: TaskSpec, *, cnn_params=None, width: int = 67, height: int = 67,
                 arch: str = "caffenet", n_per_layer=(3, 3, 3), ransac_iters: int = 64, dilate_px: int = 2,
                 min_cluster_px: int = 15, move_steps: int = 60, settle_steps: int = 40,
                 start_settle_steps: int = 200, cluster_distance_m: float | None = None, seed: int = 0,
                 features: str = "cnn"):
        import mujoco
        from mujoco import mjx

        from atgjax.sim.grasp import build_model_with_weld
        from atgjax.sim.scenes import build_model, name_id
        from atgjax.perception import ORACLE_POINTS, PerceptionConfig, perception_params

        if features not in ("cnn", "oracle"):
            raise ValueError(f"features: expected 'cnn' or 'oracle', got {features!r}")
        oracle_points = ORACLE_POINTS if spec.oracle_points is None else spec.oracle_points

        self.spec = spec
        if spec.scene == "drill":
            self.model = build_model_with_weld("drill", spec.palm, spec.object_body, spec.weld)
        else:
            self.model = build_model(spec.scene)
        self.data = mujoco.MjData(self.model)
        self._eq_data0 = np.array(self.model.eq_data)
        self.mjx_model = mjx.put_model(self.model)
        self.weights_identity = None
        if cnn_params is None:
            from atgjax.vision import resolve_weights

            cnn_params, self.weights_identity = resolve_weights(None, arch, include_fc=False)
        max_clusters = len(oracle_points) if features == "oracle" else spec.max_clusters
        self.pcfg = PerceptionConfig(camera=spec.camera, width=int(width), height=int(height),
                                     n_per_layer=tuple(n_per_layer), arch=arch, max_clusters=max_clusters,
                                     cluster_distance_m=float(spec.cluster_distance_m if cluster_distance_m is None
                                                              else cluster_distance_m), ransac_iters=int(ransac_iters),
                                     dilate_px=int(dilate_px), min_cluster_px=int(min_cluster_px), features=features)
        self.pparams = perception_params(self.model, cnn_params, oracle_points)
        self.move_steps, self.settle_steps, self.start_settle_steps = move_steps, settle_steps, start_settle_steps
        self.key = jax.random.PRNGKey(seed)
        self._name_id = functools.partial(name_id, self.model)
        self._force_adr = int(self.model.sensor_adr[name_id(self.model, "sensor", f"{spec.side}_wrist_force")])
        self._wrist_site = name_id(self.model, "site", f"{spec.side}_wrist")
        self._body_site = name_id(self.model, "site", "body")
        self.force_history: list[np.ndarray] = []
        self.timings = {"physics_s": 0.0, "perception_s": 0.0}

    # ------------------------------------------------------------------ physics
    def reset(self):
        import mujoco

        self.model.eq_data[:] = self._eq_data0
        mujoco.mj_resetData(self.model, self.data)
        self.force_history = []

    def _wrist_force(self) -> np.ndarray:
        f_site = np.array(self.data.sensordata[self._force_adr:self._force_adr + 3])
        r_site = np.asarray(self.data.site_xmat[self._wrist_site]).reshape(3, 3)
        r_body = np.asarray(self.data.site_xmat[self._body_site]).reshape(3, 3)
        return r_body.T @ (r_site @ f_site)

    def step(self, n: int):
        import mujoco

        t0 = time.perf_counter()
        for _ in range(int(n)):
            mujoco.mj_step(self.model, self.data)
            self.force_history.append(self._wrist_force())
        self.timings["physics_s"] += time.perf_counter() - t0

    def _targets(self, side, palm_pos=None, rot_xyz=None, fingers=None) -> np.ndarray:
        from atgjax.actions.controllers import hand_ctrl

        f = None if fingers is None else np.full(3, float(fingers))
        return np.asarray(hand_ctrl(self.model, np.array(self.data.ctrl), side, palm_pos, rot_xyz, f), np.float64)

    def place_hand(self, side: str, palm_pos, rot_xyz=(0.0, 0.0, 0.0), fingers: float = FINGERS_OPEN):
        """Put a hand at a pose instantly (scene reset: joints and targets), palm-body position world metres."""
        import mujoco

        from atgjax.sim.scenes import hand_joint_names

        ctrl = self._targets(side, palm_pos, rot_xyz, fingers)
        for name in hand_joint_names(side):
            a = self._name_id("actuator", name)
            self.data.qpos[self.model.jnt_qposadr[self._name_id("joint", name)]] = ctrl[a]
        self.data.ctrl[:] = ctrl
        mujoco.mj_forward(self.model, self.data)

    def move(self, side: str, palm_pos=None, rot_xyz=None, fingers=None, move_steps: int | None = None,
             settle_steps: int | None = None):
        """Drive a hand to new targets (None keeps each): linear interpolation, then hold (`settle_steps`)."""
        start = np.array(self.data.ctrl)
        goal = self._targets(side, palm_pos, rot_xyz, fingers)
        n = self.move_steps if move_steps is None else int(move_steps)
        for i in range(1, n + 1):
            self.data.ctrl[:] = start + (goal - start) * (i / n)
            self.step(1)
        self.step(self.settle_steps if settle_steps is None else int(settle_steps))

    def hand_target(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """The hand's current actuator targets: palm-body position (3,) world metres and hinge angles (3,) rad.

        The palm sags below its target under a held tool's weight (position actuators), so a teleoperator who
        corrects a measured error adds it to the target, not to the measured pose."""
        from atgjax.sim.scenes import ARM_JOINTS, hand_joint_names

        joints = hand_joint_names(side)[ARM_JOINTS]
        ctrl = np.array([self.data.ctrl[self._name_id("actuator", j)] for j in joints], np.float64)
        home = np.array(self.model.body_pos[self._name_id("body", f"{side}_hand")], np.float64)
        return ctrl[:3] + home, ctrl[3:]

    def move_arc(self, side: str, axis_xy, angle_rad: float, n_segments: int = 8, move_steps: int | None = None):
        """Turn the hand about the vertical axis through `axis_xy` (world, metres) by `angle_rad` (positive =
        counter-clockwise seen from above): the palm's target moves on the circle about the axis while its yaw
        hinge turns by the same angle, in `n_segments` chords (a tool held rigidly turns about that axis).

        Assumes the palm's rotation is a yaw (hinges rx = ry = 0), so yawing the palm is turning about world z."""
        if n_segments < 1:
            raise ValueError(f"n_segments: expected >= 1, got {n_segments}")
        pos0, rot0 = self.hand_target(side)
        axis = np.asarray(axis_xy, np.float64)[:2]
        rel = pos0[:2] - axis
        steps = max(1, (self.move_steps if move_steps is None else int(move_steps)) // n_segments)
        for i in range(1, n_segments + 1):
            a = float(angle_rad) * i / n_segments
            c, s = np.cos(a), np.sin(a)
            xy = axis + np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1]])
            self.move(side, np.r_[xy, pos0[2]], rot0 + np.array([0.0, 0.0, a]), move_steps=steps,
                      settle_steps=self.settle_steps if i == n_segments else 0)

    def palm_pose_for(self, side: str, body: str, body_pos, body_rot) -> tuple[np.ndarray, np.ndarray]:
        """Palm-body target (position (3,), hinge angles (3,)) that brings a body held in the hand to the world pose
        (body_pos (3,), body_rot (3, 3)), keeping its current pose in the hand (ground truth: demonstrator only).

        The palm's current sag below its position target (the held weight) is added back, so the palm itself
        ends where the body needs it."""
        p_palm, r_palm = self.body_pose(f"{side}_palm")
        p_obj, r_obj = self.body_pose(body)
        rel_pos, rel_rot = r_palm.T @ (p_obj - p_palm), r_palm.T @ r_obj
        r_goal = np.asarray(body_rot, np.float64) @ rel_rot.T
        sag = self.hand_target(side)[0] - p_palm
        return np.asarray(body_pos, np.float64) - r_goal @ rel_pos + sag, euler_xyz(r_goal)

    def release(self, side: str, weld: str, fingers: float = FINGERS_OPEN):
        """Let go: deactivate the grasp weld, open the fingers (then hold `settle_steps`)."""
        from atgjax.sim.grasp import deactivate_weld

        deactivate_weld(self.model, self.data, weld)
        self.move(side, fingers=fingers)

    def body_pose(self, body: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth (demonstrator only): world position (3,) and rotation (3, 3) of a body."""
        b = self._name_id("body", body)
        return np.array(self.data.xpos[b]), np.array(self.data.xmat[b]).reshape(3, 3)

    # ------------------------------------------------------------------ perception
    def observe(self, index: int, holding: bool):
        """The robot's `Observation` now (features + robot frames + grasp flag + wrist force) and its `View`."""
        from mujoco import mjx

        from atgjax.sim.sensors import FRAME_INDEX, force_feature

        t0 = time.perf_counter()
        d = mjx.put_data(self.model, self.data)
        obs, view = _observe_fn(self.pcfg)(self.mjx_model, d, self.pparams, jax.random.fold_in(self.key, index))
        obs, view = jax.tree_util.tree_map(np.asarray, (obs, view))
        flags = np.zeros(obs.holding.shape, bool)
        flags[FRAME_INDEX[self.spec.palm]] = bool(holding)
        force, valid = force_feature(np.stack(self.force_history), float(self.model.opt.timestep))
        obs = obs.replace(holding=flags, force=np.asarray(force, np.float32), force_valid=np.asarray(valid),
                          rgb=np.asarray(view.rgb, np.float32), cluster_labels=np.asarray(view.labels, np.int32))
        self.timings["perception_s"] += time.perf_counter() - t0
        return obs, view


def _step_kwargs(step) -> dict:
    return {"hand": step.hand, "reference": step.reference, "structural_search": step.structural_search,
            "search_sigma_m": step.search_sigma_m, "label": step.label}


def _demonstrate(sim: DemoSim, script, var: dict, index: int, seed: int, spec: TaskSpec | None = None):
    """Run one scripted demonstration: `script` yields (holding, truth) at each keyframe it marks (the steps and
    the task name are `spec`'s, default the sim's)."""
    from atgjax.sim.render import camera_intrinsics
    from atgjax.sim.sensors import ROBOT_FRAMES

    spec = sim.spec if spec is None else spec
    views, truth, state = [], [], {}

    def observe_now():
        obs, view = sim.observe(1000 * index + len(views), state["holding"])
        views.append(np.asarray(view.geom_id))
        return obs

    camera = camera_intrinsics(sim.mjx_model, spec.camera, sim.pcfg.width, sim.pcfg.height)
    meta = {"scripted": True, "seed": int(seed), "index": int(index), "scene": spec.scene,
            "variation": {k: np.asarray(v).tolist() for k, v in var.items()},
            "physics": {"engine": "mujoco", "move_steps": sim.move_steps, "settle_steps": sim.settle_steps},
            "perception": {"camera": spec.camera, "width": sim.pcfg.width, "height": sim.pcfg.height,
                           "max_clusters": sim.pcfg.max_clusters, "n_per_layer": list(sim.pcfg.n_per_layer)}}
    if sim.weights_identity is not None:
        meta["weights"] = {k: sim.weights_identity[k] for k in ("arch", "source", "sha256", "trained")
                           if k in sim.weights_identity}
    if sim.pcfg.features != "cnn":
        meta["perception"]["features"] = sim.pcfg.features
    rec = Recorder(spec.name, ROBOT_FRAMES, observe_now, camera=camera, meta=meta)
    for t, (holding, gt) in enumerate(script(sim, var)):
        state["holding"] = holding
        truth.append(gt)
        if t == 0:
            rec.keyframe()
        else:
            if t > len(spec.steps):
                raise ValueError(f"script: marked more than the {len(spec.steps) + 1} keyframes of task {spec.name!r}")
            step = spec.steps[t - 1]
            rec.keyframe(step.kind, **_step_kwargs(step))
    rec.meta["truth"] = truth  # ground truth for evaluation only (the learner never reads meta)
    return rec.finish(), np.stack(views)


def _ratchet_script(sim: DemoSim, var: dict):
    """Grasp the ratchet from the tool holder (000 §IV-A/B); yields (holding, ground truth) per keyframe."""
    from atgjax.sim.grasp import activate_weld
    from atgjax.sim.scenes import BOLT_PLATFORM_HOME_M

    m, d = sim.model, sim.data
    sim.reset()
    holder_mocap = int(m.body_mocapid[sim._name_id("body", "tool_holder")])
    holder = np.array(m.body_pos[sim._name_id("body", "tool_holder")]) + np.r_[var["holder_xy"], 0.0]
    d.mocap_pos[holder_mocap] = holder
    bolt_platform = np.array(BOLT_PLATFORM_HOME_M["ratchet_task"], np.float64)
    if "bolt_xy" in var:  # the later subtasks' demonstrations also move the bolt platform (mocap)
        bolt_platform = bolt_platform + np.r_[var["bolt_xy"], 0.0]
        d.mocap_pos[int(m.body_mocapid[sim._name_id("body", "bolt_platform")])] = bolt_platform
    adr = int(m.jnt_qposadr[sim._name_id("joint", "ratchet_free")])
    d.qpos[adr:adr + 3] = holder + np.array([var["slide"], var["lateral"], RATCHET_IN_HOLDER_Z_M])
    d.qpos[adr + 3:adr + 7] = _yaw_quat(float(var["yaw"]))
    sim.place_hand("right", np.array(RATCHET_START_M) + np.r_[var["hand_xy"], 0.0])
    sim.step(sim.start_settle_steps)

    def truth():
        p, r = sim.body_pose("ratchet")
        return {"ratchet_pos": p.tolist(), "ratchet_yaw": float(np.arctan2(r[1, 0], r[0, 0])),
                "holder_pos": holder.tolist(), "bolt_platform_pos": bolt_platform.tolist(),
                "palm_pos": sim.body_pose("right_palm")[0].tolist()}

    yield False, truth()
    # The teleoperator sees where the grip point is (ground truth) and aligns the palm with the handle.
    p, r = sim.body_pose("ratchet")
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    grasp = p + np.array([0.0, 0.0, -np.asarray(_grasp_in_palm())[2]])
    rot = (0.0, 0.0, yaw)
    sim.move("right", grasp + np.array([0.0, 0.0, RATCHET_PREGRASP_HEIGHT_M]), rot, FINGERS_OPEN)
    yield False, truth()
    sim.move("right", grasp, rot, FINGERS_OPEN)
    sim.move("right", fingers=FINGERS_CLOSED)
    activate_weld(m, d, sim.spec.weld)
    sim.step(sim.settle_steps)
    yield True, truth()
    sim.move("right", grasp + np.array([0.0, 0.0, RATCHET_LIFT_M]))
    yield True, truth()


def _grasp_in_palm():
    from atgjax.sim.scenes import DIMENSIONS

    return DIMENSIONS["grasp_nominal_pos_in_palm"]


def _drill_script(sim: DemoSim, var: dict):
    """Grasp the drill by its handle with the left hand (001 §IV-B); yields (holding, ground truth)."""
    from atgjax.sim.grasp import activate_weld

    m, d = sim.model, sim.data
    sim.reset()
    adr = int(m.jnt_qposadr[sim._name_id("joint", "drill_free")])
    d.qpos[adr:adr + 3] = np.array(DRILL_HOME_M) + np.r_[var["drill_xy"], 0.0]
    d.qpos[adr + 3:adr + 7] = _yaw_quat(float(var["yaw"]))
    sim.place_hand("right", DRILL_PARK_RIGHT_M)
    sim.place_hand("left", np.array(DRILL_START_M) + np.r_[var["hand_xy"], 0.0])
    sim.step(sim.start_settle_steps)

    def truth():
        p, r = sim.body_pose("drill")
        return {"drill_pos": p.tolist(), "drill_yaw": float(np.arctan2(r[1, 0], r[0, 0])),
                "palm_pos": sim.body_pose("left_palm")[0].tolist()}

    yield False, truth()
    p, r = sim.body_pose("drill")
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    x_d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    rot = euler_xyz(_rot_z(yaw) @ _rot_y(-np.pi / 2))  # fingers along the drill's +x, spread across its y
    grasp = p - DRILL_GRASP_BACK_M * x_d - np.array([0.0, 0.0, DRILL_PALM_DROP_M])
    pregrasp = grasp - DRILL_PREGRASP_BACK_M * x_d
    sim.move("left", pregrasp - 0.08 * x_d, rot, FINGERS_OPEN)  # swing in well behind the handle
    sim.move("left", pregrasp)
    yield False, truth()
    sim.move("left", grasp)
    sim.move("left", fingers=FINGERS_CLOSED)
    activate_weld(m, d, sim.spec.weld)
    sim.step(sim.settle_steps)
    yield True, truth()
    sim.move("left", grasp + np.array([0.0, 0.0, DRILL_LIFT_M]))
    yield True, truth()


SCRIPTS = {"grasp_ratchet": _ratchet_script, "grasp_drill": _drill_script}


def record_task(task: str, seed: int, n_demos: int, *, sim: DemoSim | None = None, return_views: bool = False,
                variation_kwargs: dict | None = None, **sim_kwargs):
    """Record `n_demos` scripted demonstrations of `task` with seeded variation (same seed, same demonstrations).

    Args:
      task: "grasp_ratchet" or "grasp_drill" (`atgjax.learn.tasks`).
      seed: seeds the placements (`atgjax.learn.tasks.variations`) and the perception's RANSAC keys.
      n_demos: D >= 1.
      sim: a `DemoSim` to reuse (its compiled perception); else one is built from `sim_kwargs` (width,
        height, cnn_params, arch, n_per_layer, move_steps, ...).
      return_views: also return the renderer's segmentation (D, T, H, W) int32 geom ids per keyframe
        (evaluation only, e.g. which features lie on the ratchet).
      variation_kwargs: ranges passed to the variation sampler.

    Returns:
      list of D `Demonstration`s (T = 4 keyframes, steps a_RV, a_RP, a_RP); with return_views, (demos, geom_ids).

    Raises:
      ValueError: unknown task, n_demos < 1, or a keyframe where perception found no cluster.
    """
    spec = task_spec(task)
    if task not in SCRIPTS:
        raise ValueError(f"task: {task!r} has no scripted demonstrator here (the ratchet task's later subtasks are "
                         f"scripted in atgjax.studies.ratchet_demos.record_subtask); expected one of {tuple(SCRIPTS)}")
    n_demos = int(n_demos)
    var = variations(task, seed, n_demos, **(variation_kwargs or {}))
    if sim is None:
        sim = DemoSim(spec, seed=seed, **sim_kwargs)
    elif sim.spec.name != task:
        raise ValueError(f"sim: built for task {sim.spec.name!r}, not {task!r}")
    return record_scripted(sim, SCRIPTS[task], var, seed, return_views=return_views)


def record_scripted(sim: DemoSim, script, var: dict, seed: int, *, spec: TaskSpec | None = None,
                    return_views: bool = False):
    """Record one demonstration per row of `var` with `script` (same seed and variations, same demonstrations).

    Args:
      sim: the `DemoSim` (its RANSAC key is reset from `seed`).
      script: generator function (sim, variation row) -> yields (holding, ground truth) at every keyframe it
        marks (the first: the start; then one after each of the task's steps).
      var: {name: (D, ...) array} seeded variations (row i drives demonstration i).
      spec: the task recorded (its name and steps), default `sim.spec`; it must share the sim's scene, camera
        and active hand (one `DemoSim`, one compiled perception, serves every subtask of a scene).
      return_views: also return the renderer segmentation (D, T, H, W) int32 geom ids.

    Returns:
      list of D `Demonstration`s; with return_views, (demos, geom_ids).
    """
    spec = sim.spec if spec is None else spec
    for field in ("scene", "camera", "side"):
        if getattr(spec, field) != getattr(sim.spec, field):
            raise ValueError(f"spec: task {spec.name!r} has {field} {getattr(spec, field)!r}, the sim "
                             f"{getattr(sim.spec, field)!r}")
    n_demos = {int(np.shape(v)[0]) for v in var.values()}
    if len(n_demos) != 1 or min(n_demos) < 1:
        raise ValueError(f"var: expected arrays with one common leading size D >= 1, got sizes {sorted(n_demos)}")
    sim.key = jax.random.PRNGKey(seed)
    demos, views = [], []
    for i in range(n_demos.pop()):
        vi = {k: v[i] for k, v in var.items()}
        demo, geom = _demonstrate(sim, script, vi, i, seed, spec)
        demos.append(demo)
        views.append(geom)
    return (demos, np.stack(views)) if return_views else demos


def ground_truth_free(demo: Demonstration) -> Demonstration:
    """A copy of `demo` without `meta` (what a learner is allowed to see)."""
    return Demonstration(demo.task, demo.frame_names, demo.keyframes, demo.steps, camera=demo.camera, meta={})


__all__ = ["DemoSim", "SCRIPTS", "TASK_STEPS", "euler_xyz", "ground_truth_free", "record_scripted", "record_task",
           "socket_demo_variations"]
