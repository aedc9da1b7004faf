"""The drill-servo study's scene, scripted demonstrations, ATG and MAP initial aspect (002 §3), host side.

    scene = Scene(cfg)                               # drill scene + MJX model, left arm addresses, head camera
    demos = record_demonstrations(cfg, scene)        # 5 scripted grasps at drill yaws spanning 0-180 deg
    atg, starts, goal = build_graph(demos)           # drill_i -> pregrasp_i -> grasp_i -> "grasped"
    demo_idx = map_demo(obj_uv, obj_vis, demos)      # MAP initial aspect per world

The trials themselves run in `atgjax.studies.drill_servo`.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from atgjax.actions import servo

# Keypoints (the diagnostic perception's features), body frames, metres (atgjax/sim/assets/drill.xml, robot.xml).
DRILL_KEYPOINTS = np.asarray([[0.0, 0.0, 0.0], [0.0, 0.0, -0.05], [0.11, 0.0, 0.075], [-0.05, 0.0, 0.105],
                              [0.19, 0.0, 0.075], [0.055, 0.0, -0.07], [0.01, 0.035, -0.07], [0.03, 0.028, 0.075]],
                             np.float32)
HAND_KEYPOINTS = np.asarray([[0.0, 0.0, 0.0], [0.045, 0.0, 0.0], [0.0, -0.035, 0.0], [0.025, -0.03, -0.06],
                             [0.005, 0.03, -0.055]], np.float32)  # left palm: centre, front, side, index / thumb tips
HAND_AXES = ((0, 1), (0, 3))  # image orientations: palm forward axis, finger axis


class Scene:
    """The drill scene (with the demonstrator's inactive `grasp` weld, so ids match), its MJX form, the left arm's
    joint / actuator addresses and the fixed head camera (host side)."""

    def __init__(self, cfg: dict[str, Any]):
        import mujoco
        from mujoco import mjx

        from atgjax.geometry.camera import Camera
        from atgjax.sim.grasp import build_model_with_weld
        from atgjax.sim.scenes import hand_joint_names, name_id

        self.model = build_model_with_weld("drill", "left_palm", "drill", "grasp")
        self.mjx_model = mjx.put_model(self.model)
        m = self.model
        joints = hand_joint_names("left")
        self.arm_adr = tuple(int(m.jnt_qposadr[name_id(m, "joint", j)]) for j in joints[0:6])
        self.arm_act = np.asarray([name_id(m, "actuator", j) for j in joints[0:6]])
        self.finger_act = np.asarray([name_id(m, "actuator", j) for j in joints[6:9]])
        self.palm = name_id(m, "body", "left_palm")
        self.drill = name_id(m, "body", "drill")
        self.hand_home = np.asarray(m.body_pos[name_id(m, "body", "left_hand")], np.float64)
        self.ctrl_lo, self.ctrl_hi = (np.asarray(m.actuator_ctrlrange[self.arm_act, i], np.float64) for i in (0, 1))
        cam = name_id(m, "camera", cfg["camera"]["name"])
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        self.cam_pos = jnp.asarray(d.cam_xpos[cam], jnp.float32)
        self.cam_rot = jnp.asarray(d.cam_xmat[cam].reshape(3, 3), jnp.float32)
        self.camera = Camera.from_mujoco(m, cam, int(cfg["camera"]["width_px"]), int(cfg["camera"]["height_px"]))
        self.with_depth = float(cfg["servo"]["depth_weight_px_per_m"]) > 0

    def features(self, pts):
        return servo.image_features(jnp.asarray(pts, jnp.float32), HAND_AXES, self.cam_pos, self.cam_rot, self.camera,
                                    self.with_depth)

    def project(self, pts):
        from atgjax.geometry import se3
        from atgjax.geometry.camera import project_points

        uv, depth = project_points(se3.world_to_camera(jnp.asarray(pts, jnp.float32), self.cam_pos, self.cam_rot),
                                   self.camera)
        inside = (depth > 1e-3) & (uv[:, 0] >= 0) & (uv[:, 0] <= self.camera.width) & (uv[:, 1] >= 0) & \
            (uv[:, 1] <= self.camera.height)
        return np.asarray(uv), np.asarray(inside)


def _pose(data, body):
    return np.array(data.xpos[body], np.float64), np.array(data.xmat[body], np.float64).reshape(3, 3)


HAND_START_M = (0.30, 0.32, 1.05)  # left palm start: fingertips above the drill's top (0.945 m) at any test pose
SAFE_Z_M = 1.10  # palm height of the demonstrated transfer above the drill (its top is at 0.945 m)
VIA_BACK_M = 0.05  # the demonstrated descent ends this far behind the pregrasp, along the drill's -x


def grasp_hinges(yaw: float) -> np.ndarray:
    """Hinge targets (rx, ry, rz) of the side grasp at drill yaw ψ: R = Rz(ψ)·Ry(−π/2) (fingers along the drill's
    +x, spread across its y, as `atgjax.learn.demonstrators`) written as Rx(π/2)·Ry(ψ − π/2)·Rz(π/2), the
    solution inside the hinges' ±1.6 rad for ψ in [0, π] (a generic Euler split is arbitrary at ψ = 0, π,
    where R = Rx·Ry·Rz is in gimbal lock)."""
    return np.array([np.pi / 2, float(yaw) - np.pi / 2, np.pi / 2])


def _demo_script(sim, yaw: float, drill_xy):
    """One scripted grasp (the `grasp_drill` demonstrator's geometry, `atgjax.learn.demonstrators`) with a
    transfer over the drill that reaches every yaw in [0, π] without touching it: lift, move above the descent
    point at SAFE_Z_M turning the hand, descend behind the pregrasp, pregrasp (keyframe 1), grasp pose, close the
    fingers, weld (keyframe 2). Yields the keyframe index and the via points of the transfer."""
    from atgjax.learn import demonstrators as dem
    from atgjax.sim.grasp import activate_weld

    m, d = sim.model, sim.data
    sim.reset()
    adr = int(m.jnt_qposadr[sim._name_id("joint", "drill_free")])
    d.qpos[adr:adr + 3] = np.array(dem.DRILL_HOME_M) + np.r_[drill_xy, 0.0]
    d.qpos[adr + 3:adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    sim.place_hand("right", dem.DRILL_PARK_RIGHT_M)
    sim.place_hand("left", HAND_START_M)
    sim.step(sim.start_settle_steps)
    yield 0, None
    p, r = sim.body_pose("drill")
    x_d = r[:, 0] * np.array([1.0, 1.0, 0.0])
    x_d /= np.linalg.norm(x_d)
    rot = grasp_hinges(np.arctan2(x_d[1], x_d[0]))
    grasp = p - dem.DRILL_GRASP_BACK_M * x_d - np.array([0.0, 0.0, dem.DRILL_PALM_DROP_M])
    pregrasp = grasp - dem.DRILL_PREGRASP_BACK_M * x_d
    via = pregrasp - VIA_BACK_M * x_d
    start = sim.body_pose("left_palm")[0]
    waypoints = [np.r_[start[:2], SAFE_Z_M], np.r_[via[:2], SAFE_Z_M], via]
    sim.move("left", waypoints[0])
    sim.move("left", waypoints[1], rot, dem.FINGERS_OPEN)
    sim.move("left", waypoints[2])
    sim.move("left", pregrasp)
    yield 1, waypoints
    sim.move("left", grasp)
    sim.move("left", fingers=dem.FINGERS_CLOSED)
    activate_weld(m, d, sim.spec.weld)
    sim.step(sim.settle_steps)
    yield 2, None


def record_demonstrations(cfg: dict[str, Any], scene: Scene) -> list[dict[str, np.ndarray]]:
    """The scripted grasp demonstrations (C MuJoCo, `atgjax.learn.demonstrators.DemoSim`) at drill yaws evenly
    spanning [yaw_min_rad, yaw_max_rad], with what each keyframe's aspect remembers (noise-free keypoints).

    Returns per demonstration: yaw; centre (3,) of the drill's keypoints at the start (the point cloud's centre);
    obj_uv0 (Ko, 2) / obj_vis0 (Ko,) of the start view; for the pregrasp (1) and grasp (2) aspects: obj_kp{k}
    (Ko, 3), hand_kp{k} (Kh, 3) world, palm_pos{k} (3,), palm_rot{k} (3, 3), arm_q{k} (6,), jac{k} (F, 6) the
    visuomotor Jacobian from exploratory moves (central differences of ±probe_step per actuator at rest);
    via (3, 3) the demonstrated transfer's palm waypoints before the pregrasp (lift, above the descent, descent
    end); handle_in_palm (3,), handle_rot_in_palm (3, 3) at the grasp.
    """
    import mujoco

    from atgjax.learn.demonstrators import DemoSim
    from atgjax.learn.tasks import task_spec

    dc = cfg["demos"]
    sim = DemoSim(task_spec("grasp_drill"), cnn_params={}, move_steps=int(dc["move_steps"]),
                  settle_steps=int(dc["settle_steps"]))
    yaws = np.linspace(float(dc["yaw_min_rad"]), float(dc["yaw_max_rad"]), int(dc["n_demos"]))
    probe = mujoco.MjData(sim.model)
    h = float(dc["probe_step"])

    def hand_y(qpos):
        probe.qpos[:] = qpos
        mujoco.mj_kinematics(sim.model, probe)
        p, r = _pose(probe, scene.palm)
        return np.asarray(scene.features(p + HAND_KEYPOINTS @ r.T)[0], np.float64)

    demos = []
    for yaw in yaws:
        rec: dict[str, np.ndarray] = {"yaw": np.float64(yaw)}
        for t, waypoints in _demo_script(sim, float(yaw), np.asarray(dc["drill_offset_xy_m"], np.float64)):
            d = sim.data
            pd, rd = _pose(d, scene.drill)
            obj = pd + DRILL_KEYPOINTS @ rd.T
            if t == 0:
                rec["centre"] = obj.mean(0)
                rec["obj_uv0"], rec["obj_vis0"] = scene.project(obj)
                continue
            pp, rp = _pose(d, scene.palm)
            _, _, is_ang = scene.features(HAND_KEYPOINTS)
            is_ang = np.asarray(is_ang)
            jac = np.zeros((is_ang.size, 6))
            for j, a in enumerate(scene.arm_adr):
                up, dn = np.array(d.qpos), np.array(d.qpos)
                up[a] += h
                dn[a] -= h
                dy = hand_y(up) - hand_y(dn)
                dy[is_ang] = np.arctan2(np.sin(dy[is_ang]), np.cos(dy[is_ang]))
                jac[:, j] = dy / (2 * h)
            rec.update({f"obj_kp{t}": obj, f"hand_kp{t}": pp + HAND_KEYPOINTS @ rp.T, f"palm_pos{t}": pp,
                        f"palm_rot{t}": rp, f"arm_q{t}": np.array(d.qpos[list(scene.arm_adr)], np.float64),
                        f"jac{t}": jac})
            if t == 1:
                rec["via"] = np.stack(waypoints)
            else:
                rec["handle_in_palm"] = rp.T @ (pd - pp)
                rec["handle_rot_in_palm"] = rp.T @ rd
        demos.append(rec)
    return demos


def build_graph(demos):
    """The ATG of 002 §3: per demonstration i the aspects drill_i → pregrasp_i → grasp_i (a_RV relative to the
    drill's features, then a_RP relative to the end effector), and one goal aspect "grasped" joined to every
    grasp_i by the closing a_RP. Returns (atg, start node per demo, goal node)."""
    from atgjax.actions.types import REF_END_EFFECTOR, RobotProprio, RobotVisual
    from atgjax.graph.atg import ATG
    from atgjax.sim.sensors import FRAME_INDEX

    g = ATG(name="drill_servo")
    palm = FRAME_INDEX["left_palm"]
    ids = [[[100 + k, -1, -1] for k in range(len(DRILL_KEYPOINTS))]]
    goal = g.add_node(None, atg_id=len(demos), name="grasped")
    starts = []
    for i, dm in enumerate(demos):
        x0 = g.add_node(None, atg_id=i, name=f"drill_{i}")
        x1 = g.add_node(None, atg_id=i, name=f"pregrasp_{i}")
        x2 = g.add_node(None, atg_id=i, name=f"grasp_{i}")
        g.add_edge(x0, x1, RobotVisual.create([palm], ids, [dm["palm_pos1"] - dm["centre"]]), name="a_RV pregrasp")
        g.add_edge(x1, x2, RobotProprio.create([palm], [dm["palm_rot1"].T @ (dm["palm_pos2"] - dm["palm_pos1"])],
                                               reference=REF_END_EFFECTOR), name="a_RP grasp")
        g.add_edge(x2, goal, RobotProprio.create([palm], [[0.0, 0.0, 0.0]], reference=REF_END_EFFECTOR),
                   name="a_RP close fingers")
        starts.append(x0)
    return g, starts, goal


def map_demo(obj_uv, obj_vis, demos) -> np.ndarray:
    """(B,) MAP initial aspect: the demonstration whose start view's keypoint configuration in the image (matched by
    identity, each centred on its mean) is nearest (least mean squared pixel distance)."""
    scores = []
    for dm in demos:
        both = obj_vis & dm["obj_vis0"][None, :]
        w = both / np.maximum(both.sum(1, keepdims=True), 1)
        cur = obj_uv - (w[..., None] * obj_uv).sum(1, keepdims=True)
        mem = dm["obj_uv0"][None] - (w[..., None] * dm["obj_uv0"][None]).sum(1, keepdims=True)
        s = (w * ((cur - mem) ** 2).sum(-1)).sum(1)
        scores.append(np.where(both.sum(1) >= 3, s, np.inf))
    return np.argmin(np.stack(scores, 1), axis=1)


__all__ = ["DRILL_KEYPOINTS", "HAND_AXES", "HAND_KEYPOINTS", "HAND_START_M", "SAFE_Z_M", "Scene", "VIA_BACK_M",
           "build_graph", "grasp_hinges", "map_demo", "record_demonstrations"]
