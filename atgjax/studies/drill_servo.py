"""The drill-servo study (002 §3): grasping the drill with visual servoing into ε-regions, 21 test poses.

    atgjax run configs/drill_servo.yaml --out results/drill_servo

Stages (a progress line each): 5 scripted grasp demonstrations at drill yaws spanning 0–180° (C MuJoCo, the
`grasp_drill` demonstrator) → one ATG (per demonstration: drill → pregrasp → grasp, joined by one goal aspect
"grasped") → every test trial × servo variant as ONE batch of MJX worlds: observe the drill → MAP initial aspect
→ plan on the ATG (`atgjax.graph.shortest_path`) → open-loop a_RV relative to the observed point cloud's centre
→ visual servoing into the pregrasp aspect's ε-region → open-loop a_RP relative to the last end-effector pose →
servoing into the grasp aspect's ε-region → close the fingers (a_RP into "grasped") → the simulator's verdict →
results.csv / summary.json / report.md. A restart with the same config and code reuses a finished results.csv.

Failure classes as 002 §3: "no_path" (the planner cannot produce a valid trajectory to an intermediate aspect:
an open-loop goal outside the arm's reach sphere or the actuators' ranges), "pregrasp_not_reached" /
"grasp_not_reached" (the servo ends outside the intermediate aspect's ε-region); beyond the paper's two,
"grasp_failed" (both aspects reached, the simulator's grasp predicate false).
"""

from __future__ import annotations

import csv
import io
import platform
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.actions import servo
from atgjax.studies.drill_servo_config import (config_fingerprint, default_config, resolve_config,
                                               trial_poses)
from atgjax.studies.drill_servo_demos import (DRILL_KEYPOINTS, HAND_AXES, HAND_KEYPOINTS, HAND_START_M, Scene,
                                              build_graph, map_demo, record_demonstrations)
from atgjax.utils.io import atomic_write_json, atomic_write_text, sha256_bytes, sha256_file

__all__ = ["COLUMNS", "OUTCOMES", "Scene", "build_graph", "default_config", "map_demo", "measure_roa",
           "record_demonstrations", "run", "run_batch", "run_from_config"]

PAPER = {"successes": 19, "trials": 21, "failures": {"no_path": 1, "not_reached": 1}}
OUTCOMES = ("success", "no_path", "pregrasp_not_reached", "grasp_not_reached", "grasp_failed")
COLUMNS = ("variant", "trial", "drill_dx_m", "drill_dy_m", "drill_yaw_rad", "map_demo", "demo_yaw_rad", "outcome",
           "success", "iterations_pregrasp", "iterations_grasp", "error_pregrasp_px", "error_grasp_px",
           "handle_error_m", "handle_yaw_error_rad", "tilt_rad")


def _log(msg: str, t0: float, enabled: bool) -> None:
    if enabled:
        print(f"[drill_servo {time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


def _start_worlds(cfg, scene: Scene, poses):
    """B MJX worlds: the drill at the trial pose (training position + offset, yaw), the left hand at
    HAND_START_M (as in the demonstrations), the right hand parked out of view."""
    from atgjax.learn.demonstrators import DRILL_PARK_RIGHT_M
    from atgjax.sim.scenes import HAND_HOME_M
    from atgjax.sim.worlds import Perturbation, make_worlds

    b = poses.shape[0]
    train = np.asarray(cfg["demos"]["drill_offset_xy_m"], np.float64)
    hand_q = np.zeros((b, 2, 6), np.float32)
    hand_q[:, 0, :3] = np.asarray(DRILL_PARK_RIGHT_M) - np.asarray(HAND_HOME_M["right"])
    hand_q[:, 1, :3] = np.asarray(HAND_START_M) - np.asarray(HAND_HOME_M["left"])
    pert = Perturbation.create(np.zeros((b, 2)), np.zeros(b), np.zeros((b, 2)), hand_q=hand_q,
                               obj_xy=(train[None, :] + poses[:, :2]).astype(np.float32),
                               obj_theta=poses[:, 2].astype(np.float32))
    return make_worlds(scene.model, pert, mjx_model=scene.mjx_model)


def _make_fns(cfg, scene: Scene):
    """The jitted batched pieces: observe, one servo iteration, an interpolated physics move."""
    from atgjax.sim.rollout import rollout

    sc = cfg["servo"]
    mm, palm, drill, adr = scene.mjx_model, scene.palm, scene.drill, scene.arm_adr
    hand_local, drill_local = jnp.asarray(HAND_KEYPOINTS), jnp.asarray(DRILL_KEYPOINTS)
    noise = float(cfg["perception"]["keypoint_noise_m"])
    nf, wd = 2 * len(HAND_KEYPOINTS), scene.with_depth
    base_w = jnp.concatenate([jnp.ones((nf,)), jnp.full((len(HAND_AXES),), float(sc["angle_weight_px_per_rad"]))]
                             + ([jnp.full((len(HAND_KEYPOINTS),), float(sc["depth_weight_px_per_m"]))] if wd else []))
    max_step = jnp.asarray([sc["max_step_slide_m"]] * 3 + [sc["max_step_hinge_rad"]] * 3, jnp.float32)
    lo, hi = jnp.asarray(scene.ctrl_lo, jnp.float32), jnp.asarray(scene.ctrl_hi, jnp.float32)
    act = jnp.asarray(scene.arm_act)
    steps = int(sc["move_steps"])

    def look(data, key):
        from mujoco import mjx

        d = mjx.kinematics(mm, data)
        k1, k2 = jax.random.split(key)
        hand = d.xpos[palm][None, :] + hand_local @ d.xmat[palm].reshape(3, 3).T
        obj = d.xpos[drill][None, :] + drill_local @ d.xmat[drill].reshape(3, 3).T
        hand = hand + noise * jax.random.normal(k1, hand.shape)
        obj = obj + noise * jax.random.normal(k2, obj.shape)
        return d, hand, obj, d.qpos[jnp.asarray(adr)]

    def observe_one(data, key):
        d, hand, obj, q = look(data, key)
        from atgjax.geometry import se3
        from atgjax.geometry.camera import project_points

        uv, depth = project_points(se3.world_to_camera(obj, scene.cam_pos, scene.cam_rot), scene.camera)
        vis = (depth > 1e-3) & (uv[:, 0] >= 0) & (uv[:, 0] <= scene.camera.width) & (uv[:, 1] >= 0) & \
            (uv[:, 1] <= scene.camera.height)
        return {"obj": obj, "obj_uv": uv, "obj_vis": vis, "palm_pos": d.xpos[palm],
                "palm_rot": d.xmat[palm].reshape(3, 3), "q": q, "drill_pos": d.xpos[drill],
                "drill_rot": d.xmat[drill].reshape(3, 3)}

    def iterate_one(data, ctrl_q, st, aspect, use_exact, active, eps, may_move, key):
        d, hand, obj, q = look(data, key)
        y, vis, is_ang = servo.image_features(hand, HAND_AXES, scene.cam_pos, scene.cam_rot, scene.camera, wd)
        _, ovis = observe_vis(obj)
        r, t = servo.rigid_fit(aspect["obj"], obj, ovis.astype(jnp.float32))
        y_star, vis_star, _ = servo.image_features(aspect["hand"] @ r.T + t[None, :], HAND_AXES, scene.cam_pos,
                                                   scene.cam_rot, scene.camera, wd)
        w = base_w * (vis & vis_star)
        jb = jnp.where(st["has_prev"], servo.broyden_update(st["jac"], q - st["q_prev"],
                                                            servo.feature_delta(y, st["y_prev"], is_ang)), st["jac"])
        je = servo.exact_jacobian(mm, d, adr, q, palm, hand_local, HAND_AXES, scene.cam_pos, scene.cam_rot,
                                  scene.camera, wd)
        dq, err = servo.servo_step(jnp.where(use_exact, je, jb), y, y_star, w, is_ang, float(sc["gain"]),
                                   float(sc["damping_px"]), max_step)
        conv = st["converged"] | (active & (err < eps))
        move = active & ~conv & may_move  # the last pass of a phase only checks convergence
        new_ctrl = jnp.clip(ctrl_q + jnp.where(move, dq, 0.0), lo, hi)
        st = {"jac": jb, "y_prev": y, "q_prev": q, "has_prev": jnp.asarray(True), "converged": conv,
              "iterations": st["iterations"] + move.astype(jnp.int32),
              "error": jnp.where(active & ~st["converged"], err, st["error"])}
        return new_ctrl, st

    def observe_vis(obj):
        from atgjax.geometry import se3
        from atgjax.geometry.camera import project_points

        uv, depth = project_points(se3.world_to_camera(obj, scene.cam_pos, scene.cam_rot), scene.camera)
        return uv, (depth > 1e-3) & (uv[:, 0] >= 0) & (uv[:, 0] <= scene.camera.width) & (uv[:, 1] >= 0) & \
            (uv[:, 1] <= scene.camera.height)

    observe = jax.jit(lambda data, key: jax.vmap(observe_one)(data, jax.random.split(key, data.qpos.shape[0])))

    @jax.jit
    def iterate(data, ctrl, st, aspect, use_exact, active, eps, may_move, key):
        keys = jax.random.split(key, ctrl.shape[0])
        new_q, st = jax.vmap(iterate_one, in_axes=(0, 0, 0, 0, 0, 0, None, None, 0))(
            data, ctrl[:, act], st, aspect, use_exact, active, eps, may_move, keys)
        return ctrl.at[:, act].set(new_q), st

    def move(worlds, new_ctrl):
        """Interpolate every world's actuator targets from the current ones to new_ctrl over one rollout."""
        old = worlds.data.ctrl
        frac = (jnp.arange(1, steps + 1, dtype=jnp.float32) / steps)[None, :, None]
        path = old[:, None, :] + (new_ctrl - old)[:, None, :] * frac
        out, _, _ = rollout(mm, worlds, steps, ctrl=path, record_every=steps)
        return out

    return observe, iterate, move


def _servo_state(jac0):
    b, f, dof = jac0.shape
    z = jnp.zeros
    return {"jac": jnp.asarray(jac0, jnp.float32), "y_prev": z((b, f)), "q_prev": z((b, dof)),
            "has_prev": z((b,), bool), "converged": z((b,), bool), "iterations": z((b,), jnp.int32),
            "error": jnp.full((b,), jnp.inf)}


def _rot_angle(r):
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def run_batch(cfg: dict[str, Any], scene: Scene, demos, poses, variants, log) -> list[dict[str, Any]]:
    """Every (variant, trial) as one batch of MJX worlds through the whole task; returns the result rows."""
    from atgjax.graph.planner import shortest_path
    from atgjax.learn.demonstrators import FINGERS_CLOSED
    from atgjax.sim.scenes import REACH_RADIUS_M, SHOULDER_M

    sc, ac = cfg["servo"], cfg["actions"]
    n_t, n_v = poses.shape[0], len(variants)
    all_poses = np.tile(poses, (n_v, 1))
    b = all_poses.shape[0]
    use_exact = jnp.asarray(np.repeat([v == "exact" for v in variants], n_t))
    key = jax.random.PRNGKey(int(cfg["seed"]))
    observe, iterate, move = _make_fns(cfg, scene)
    worlds = _start_worlds(cfg, scene, all_poses)
    for _ in range(int(ac["settle_rollouts"])):
        worlds = move(worlds, worlds.data.ctrl)
    log(f"batch of {b} worlds ({n_t} trials x {variants}) built and settled")

    # observe -> MAP initial aspect -> plan on the ATG (host: the plan is computed once, from the first view)
    obs = jax.tree_util.tree_map(np.asarray, observe(worlds.data, jax.random.fold_in(key, 0)))
    atg, starts, goal = build_graph(demos)
    demo_idx = map_demo(obs["obj_uv"], obs["obj_vis"], demos)
    plans = {i: shortest_path(atg, starts[i], goal) for i in set(demo_idx.tolist())}
    has_plan = np.asarray([plans[i] is not None and len(plans[i]) == 3 for i in demo_idx])
    shoulder = np.asarray(SHOULDER_M["left"])

    def valid_goal(palm_goal, hinges):
        slides = palm_goal - scene.hand_home[None, :]
        q = np.concatenate([slides, hinges], 1)
        tol = 1e-5  # the servo's float32 targets clipped at a range's end stay inside it
        in_range = np.all((q >= scene.ctrl_lo - tol) & (q <= scene.ctrl_hi + tol), axis=1)
        return in_range & (np.linalg.norm(palm_goal - shoulder[None, :], axis=1) <= REACH_RADIUS_M), q

    def pick(key_name):
        return np.stack([demos[i][key_name] for i in demo_idx])

    # a_RV: relative to the observed point cloud's centre (mean of the seen drill keypoints): the demonstrated
    # transfer (lift at the current place, above the descent point, descent end) then the pregrasp, each palm
    # position memorised relative to the demonstration's cloud centre (the lift: to the demonstrated height)
    vis = obs["obj_vis"]
    centre = (obs["obj"] * vis[..., None]).sum(1) / np.maximum(vis.sum(1, keepdims=True), 1)
    shift = centre - pick("centre")
    via = pick("via")  # (B, 3, 3)
    start = obs["palm_pos"].astype(np.float64)
    hinges1 = pick("arm_q1")[:, 3:]
    targets = [(np.c_[start[:, :2], via[:, 0, 2]], obs["q"][:, 3:].astype(np.float64)),
               (via[:, 1] + shift, hinges1), (via[:, 2] + shift, hinges1), (pick("palm_pos1") + shift, hinges1)]
    checked = [valid_goal(p, hq) for p, hq in targets]
    path_ok = has_plan & np.all([ok for ok, _ in checked], axis=0)
    log("open-loop goals outside reach / actuator ranges per waypoint: "
        f"{[int((~ok).sum()) for ok, _ in checked]}")
    log(f"planned: MAP demos {np.bincount(demo_idx, minlength=len(demos)).tolist()}, "
        f"{int(path_ok.sum())}/{b} with a valid trajectory to the pregrasp aspect")
    ctrl = np.asarray(worlds.data.ctrl)
    for _, target in checked:
        new = ctrl.copy()
        new[:, scene.arm_act] = np.where(path_ok[:, None], target, ctrl[:, scene.arm_act])
        for r in range(int(ac["open_loop_rollouts"])):
            frac = (r + 1) / int(ac["open_loop_rollouts"])
            worlds = move(worlds, jnp.asarray(ctrl + (new - ctrl) * frac, jnp.float32))
        ctrl = new

    def servo_phase(aspect_id, eps, active, tag, carried=None):
        """Servo every active world into its target aspect's ε-region. Broyden's estimate starts from the
        demonstration's Jacobian of that aspect, or from `carried` (the last phase's online estimate, whose last
        observation makes the open-loop move in between its first update)."""
        nonlocal worlds
        aspect = {"obj": jnp.asarray(pick(f"obj_kp{aspect_id}"), jnp.float32),
                  "hand": jnp.asarray(pick(f"hand_kp{aspect_id}"), jnp.float32)}
        st = _servo_state(pick(f"jac{aspect_id}"))
        if carried is not None:
            st = {**st, **{k: carried[k] for k in ("jac", "y_prev", "q_prev", "has_prev")}}
        act = jnp.asarray(active)
        n_it = int(sc["max_iterations"])
        for it in range(n_it + 1):  # the last pass only observes (convergence check)
            ctrl_new, st = iterate(worlds.data, worlds.data.ctrl, st, aspect, use_exact, act, float(eps),
                                   jnp.asarray(it < n_it), jax.random.fold_in(key, 1000 * aspect_id + it + 1))
            if it == n_it or bool(jnp.all(st["converged"] | ~act)):
                break
            worlds = move(worlds, ctrl_new)
        conv = np.asarray(st["converged"]) & active
        log(f"servo into the {tag} aspects: {int(conv.sum())}/{int(active.sum())} reached the ε-region "
            f"({it} iterations at most)")
        return conv, np.asarray(st["iterations"]), np.asarray(st["error"]), st

    pre_ok, it1, err1, st1 = servo_phase(1, float(sc["eps_pregrasp_px"]), path_ok, "pregrasp")

    # a_RP: relative to the last end-effector pose (the demonstrated palm displacement in the palm frame)
    obs = jax.tree_util.tree_map(np.asarray, observe(worlds.data, jax.random.fold_in(key, 2)))
    d_local = np.einsum("bji,bj->bi", pick("palm_rot1"), pick("palm_pos2") - pick("palm_pos1"))
    goal2 = obs["palm_pos"] + np.einsum("bij,bj->bi", obs["palm_rot"], d_local)
    ctrl = np.asarray(worlds.data.ctrl)
    ok2, q2 = valid_goal(goal2, ctrl[:, scene.arm_act][:, 3:])
    go2 = pre_ok & ok2
    if np.any(pre_ok & ~ok2):
        bad = np.flatnonzero(pre_ok & ~ok2)
        log(f"a_RP goals invalid for worlds {bad.tolist()}: q {np.round(q2[bad], 3).tolist()}, reach "
            f"{np.round(np.linalg.norm(goal2[bad] - shoulder[None, :], axis=1), 3).tolist()}")
    new = ctrl.copy()
    new[:, scene.arm_act] = np.where(go2[:, None], q2, ctrl[:, scene.arm_act])
    for r in range(int(ac["open_loop_rollouts"])):
        worlds = move(worlds, jnp.asarray(ctrl + (new - ctrl) * (r + 1) / int(ac["open_loop_rollouts"]), jnp.float32))
    grasp_ok, it2, err2, _ = servo_phase(2, float(sc["eps_grasp_px"]), go2, "grasp",
                                         st1 if bool(sc["carry_jacobian"]) else None)

    # a_RP into "grasped": close the fingers where the grasp aspect was reached
    ctrl = np.asarray(worlds.data.ctrl)
    new = ctrl.copy()
    new[:, scene.finger_act] = np.where(grasp_ok[:, None], FINGERS_CLOSED, ctrl[:, scene.finger_act])
    for r in range(int(ac["close_rollouts"])):
        worlds = move(worlds, jnp.asarray(ctrl + (new - ctrl) * (r + 1) / int(ac["close_rollouts"]), jnp.float32))
    fin = jax.tree_util.tree_map(np.asarray, observe(worlds.data, jax.random.fold_in(key, 3)))

    m = cfg["metric"]
    rows = []
    for i in range(b):
        dm = demos[demo_idx[i]]
        rp, pp = fin["palm_rot"][i].astype(np.float64), fin["palm_pos"][i].astype(np.float64)
        rd, pd = fin["drill_rot"][i].astype(np.float64), fin["drill_pos"][i].astype(np.float64)
        handle_err = float(np.linalg.norm(rp.T @ (pd - pp) - dm["handle_in_palm"]))
        yaw_err = _rot_angle(dm["handle_rot_in_palm"].T @ (rp.T @ rd))
        tilt = float(np.arccos(np.clip(rd[2, 2], -1.0, 1.0)))
        truth = handle_err < m["handle_tol_m"] and yaw_err < m["handle_yaw_tol_rad"] and tilt < m["tilt_tol_rad"]
        if not path_ok[i] or (pre_ok[i] and not ok2[i]):
            outcome = "no_path"
        elif not pre_ok[i]:
            outcome = "pregrasp_not_reached"
        elif not grasp_ok[i]:
            outcome = "grasp_not_reached"
        else:
            outcome = "success" if truth else "grasp_failed"
        rows.append({"variant": variants[i // n_t], "trial": i % n_t, "drill_dx_m": float(all_poses[i, 0]),
                     "drill_dy_m": float(all_poses[i, 1]), "drill_yaw_rad": float(all_poses[i, 2]),
                     "map_demo": int(demo_idx[i]), "demo_yaw_rad": float(dm["yaw"]), "outcome": outcome,
                     "success": int(outcome == "success"), "iterations_pregrasp": int(it1[i]),
                     "iterations_grasp": int(it2[i]), "error_pregrasp_px": float(err1[i]),
                     "error_grasp_px": float(err2[i]), "handle_error_m": handle_err, "handle_yaw_error_rad": yaw_err,
                     "tilt_rad": tilt})
    return rows


def measure_roa(cfg: dict[str, Any], scene: Scene, demos, log) -> dict[str, Any]:
    """The pregrasp aspect's region of attraction under the Broyden servo, by batched MJX rollouts
    (`atgjax.graph.estimate_region_of_attraction`): the drill at demonstration `roa.demo`'s pose, the hand at that
    demonstration's pregrasp displaced by offsets of each radius (random directions, seeded), the servo run for
    servo.max_iterations; a start converges when its final weighted image error is inside the ε-region
    (servo.eps_pregrasp_px). Returns {"radius", "radii", "success", "offsets_m", "errors_px", "demo"}."""
    from atgjax.graph.properties import estimate_region_of_attraction
    from atgjax.learn.demonstrators import DRILL_PARK_RIGHT_M
    from atgjax.sim.scenes import HAND_HOME_M
    from atgjax.sim.worlds import Perturbation, make_worlds

    rc, sc = cfg["roa"], cfg["servo"]
    dm = demos[int(rc["demo"])]
    n = int(rc["n_samples"])
    observe, iterate, move = _make_fns(cfg, scene)
    aspect = {"obj": jnp.asarray(np.repeat(dm["obj_kp1"][None], n, 0), jnp.float32),
              "hand": jnp.asarray(np.repeat(dm["hand_kp1"][None], n, 0), jnp.float32)}
    jac0 = np.repeat(dm["jac1"][None], n, 0)
    key = jax.random.PRNGKey(int(cfg["seed"]) + 7)
    seen = {"offsets": [], "errors": []}

    def rollout(offsets):
        offsets = np.asarray(offsets, np.float64)
        hand_q = np.zeros((n, 2, 6), np.float32)
        hand_q[:, 0, :3] = np.asarray(DRILL_PARK_RIGHT_M) - np.asarray(HAND_HOME_M["right"])
        hand_q[:, 1, :3] = dm["palm_pos1"][None, :] + offsets - np.asarray(HAND_HOME_M["left"])[None, :]
        hand_q[:, 1, 3:] = dm["arm_q1"][3:]
        train = np.asarray(cfg["demos"]["drill_offset_xy_m"], np.float32)
        pert = Perturbation.create(np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), hand_q=hand_q,
                                   obj_xy=np.repeat(train[None], n, 0), obj_theta=np.full(n, dm["yaw"], np.float32))
        worlds = make_worlds(scene.model, pert, mjx_model=scene.mjx_model)
        st = _servo_state(jac0)
        act, n_it = jnp.ones((n,), bool), int(sc["max_iterations"])
        for it in range(n_it + 1):
            ctrl, st = iterate(worlds.data, worlds.data.ctrl, st, aspect, jnp.zeros((n,), bool), act,
                               float(sc["eps_pregrasp_px"]), jnp.asarray(it < n_it), jax.random.fold_in(key, it))
            if it == n_it or bool(jnp.all(st["converged"])):
                break
            worlds = move(worlds, ctrl)
        err = np.where(np.asarray(st["converged"]), np.asarray(st["error"]), np.inf)
        seen["offsets"].append(offsets)
        seen["errors"].append(err)
        return jnp.asarray(err, jnp.float32)

    out = estimate_region_of_attraction(rollout, jax.random.PRNGKey(int(cfg["seed"]) + 11), rc["radii_m"], dim=3,
                                        eps_radius=float(sc["eps_pregrasp_px"]), n_samples=n,
                                        min_success=float(rc["min_success"]))
    log(f"region of attraction of pregrasp_{int(rc['demo'])}: radius {out['radius']} m "
        f"(success per radius {[round(x, 2) for x in out['success']]})")
    return {**out, "demo": int(rc["demo"]), "offsets_m": np.concatenate(seen["offsets"]).tolist(),
            "errors_px": np.concatenate(seen["errors"]).tolist()}


def plot_roa(roa: dict[str, Any], eps_px: float, path: Path) -> Path:
    """roa.png: success rate per start radius (the RoA radius marked) and the sampled starts seen from above
    (green: converged into the ε-region)."""
    from atgjax.studies.plots import _figure, _save

    plt = _figure()
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.8))
    a.plot(np.asarray(roa["radii"]) * 100, roa["success"], "o-")
    a.axvline(roa["radius"] * 100, ls="--", c="k", label=f"RoA radius {roa['radius'] * 100:.0f} cm")
    a.set_xlabel("start offset from the pregrasp aspect (cm)")
    a.set_ylabel(f"fraction into the ε-region (< {eps_px} px)")
    a.set_ylim(-0.05, 1.05)
    a.legend()
    off, err = np.asarray(roa["offsets_m"]) * 100, np.asarray(roa["errors_px"])
    ok = np.isfinite(err)
    b.scatter(off[ok, 0], off[ok, 1], c="tab:green", s=14, label="converged")
    b.scatter(off[~ok, 0], off[~ok, 1], c="tab:red", marker="x", s=14, label="not converged")
    b.scatter([0], [0], c="k", marker="*", s=80, label=f"aspect pregrasp_{roa['demo']}")
    b.set_xlabel("x offset (cm, world)")
    b.set_ylabel("y offset (cm, world)")
    b.set_aspect("equal")
    b.legend(fontsize=7)
    fig.suptitle("Region of attraction of the Broyden servo (batched MJX rollouts)")
    out = _save(fig, path)
    plt.close(fig)
    return out


def _csv_text(rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([repr(r[c]) if isinstance(r[c], float) else r[c] for c in COLUMNS])
    return buf.getvalue()


def _read_csv(path: Path) -> list[dict[str, Any]]:
    from atgjax.studies.results import ResultsError

    rows = list(csv.DictReader(io.StringIO(path.read_text("utf-8"))))
    out = []
    for line, r in enumerate(rows, 2):
        if tuple(r) != COLUMNS or r["outcome"] not in OUTCOMES:
            raise ResultsError(f"{path}: line {line}: expected the columns {','.join(COLUMNS)} and a known outcome")
        out.append({c: (r[c] if c in ("variant", "outcome") else
                        int(r[c]) if c in ("trial", "map_demo", "success", "iterations_pregrasp", "iterations_grasp")
                        else float(r[c])) for c in COLUMNS})
    return out


def summarise(cfg, rows, demos, atg_counts) -> dict[str, Any]:
    """summary.json's content: per variant successes, failure classes, iterations, beside the paper's 19/21."""
    per = {}
    for v in cfg["servo"]["variants"]:
        rs = [r for r in rows if r["variant"] == v]
        counts = {o: sum(r["outcome"] == o for r in rs) for o in OUTCOMES}
        reached1 = [r["iterations_pregrasp"] for r in rs if r["outcome"] not in ("no_path", "pregrasp_not_reached")]
        reached2 = [r["iterations_grasp"] for r in rs if r["outcome"] in ("success", "grasp_failed")]
        per[v] = {"successes": counts["success"], "trials": len(rs), "outcomes": counts,
                  "paper_classes": {"no_valid_path_to_intermediate_aspect": counts["no_path"],
                                    "intermediate_aspect_not_reached": counts["pregrasp_not_reached"]
                                    + counts["grasp_not_reached"]},
                  "mean_iterations_pregrasp_when_reached": float(np.mean(reached1)) if reached1 else None,
                  "mean_iterations_grasp_when_reached": float(np.mean(reached2)) if reached2 else None,
                  "median_handle_error_m_successes": float(np.median([r["handle_error_m"] for r in rs
                                                                      if r["success"]])) if counts["success"] else None}
    head = "; ".join(f"{v}: {p['successes']}/{p['trials']}" for v, p in per.items())
    return {
        "headline": f"drill servo grasps: {head} (paper 19/21)",
        "per_variant": per, "paper": PAPER, "n_trials": int(cfg["trials"]["n_trials"]),
        "demo_yaws_rad": [float(d["yaw"]) for d in demos], "atg": atg_counts,
        "success_predicate": ("simulator truth after closing the fingers: the handle centre within "
                              f"{cfg['metric']['handle_tol_m']} m of its demonstrated place in the palm frame, the "
                              f"handle's rotation in the palm frame within {cfg['metric']['handle_yaw_tol_rad']} rad "
                              f"of the demonstrated one, the drill upright within {cfg['metric']['tilt_tol_rad']} rad"),
        "simplifications": SIMPLIFICATIONS, "config": cfg, "versions": _versions(),
    }


SIMPLIFICATIONS = [
    "Perception is a diagnostic: fixed keypoints of the drill (8) and of the left palm (5) read from the simulator, "
    "matched by identity, with Gaussian noise on their 3-D positions; occlusion is ignored. The CNN features are "
    "not used by this study.",
    "The MAP initial aspect is the demonstration whose start view's keypoint configuration in the image (centred) "
    "is nearest; the plan is the ATG's shortest path from it (atgjax.graph.shortest_path), computed once.",
    "The servo's target in the current image is the target aspect's hand keypoints carried by the rigid fit "
    "(Kabsch) of the aspect's drill keypoints onto the observed ones, then projected.",
    "The arm is the scene's floating hand (3 slides + 3 hinges, R = Rx Ry Rz) on position actuators; a 'valid "
    "trajectory' is an open-loop goal inside the reach sphere around the shoulder and the actuators' ranges.",
    "Broyden's estimate starts from the Jacobian the demonstration measured at that aspect by exploratory moves "
    "(central differences at rest) and is updated after every executed move with the measured joint change.",
    "The trials do not run on atgjax.agent's loop: its HandBody translates the right hand only, with CNN "
    "perception and closed-form a_VV translations; this study needs the left hand's 6 actuators and an "
    "image-plane servo. The pieces are the same kinds (observe, MAP aspect, plan, controller, MJX physics).",
]


def _versions() -> dict[str, str]:
    import flax
    import mujoco

    return {"python": platform.python_version(), "jax": jax.__version__, "flax": flax.__version__,
            "mujoco": mujoco.__version__, "atgjax": __import__("atgjax").__version__}


def render_report(summary: dict[str, Any]) -> str:
    """report.md: our counts beside the paper's (quoted, never used in computing ours)."""
    lines = ["# Drill grasping with visual servoing into ε-regions (002 §3)", "", summary["headline"], "",
             f"ATG: {summary['atg']['nodes']} nodes, {summary['atg']['edges']} edges (5 demonstrations x "
             "(drill, pregrasp, grasp) + one goal aspect \"grasped\").", "",
             "| | successes | no valid path to an intermediate aspect | intermediate aspect not reached "
             "(pregrasp / grasp) | grasp failed (aspects reached) | mean servo iterations (pregrasp / grasp, when "
             "reached) |", "| --- | --- | --- | --- | --- | --- |"]
    for v, p in summary["per_variant"].items():
        o = p["outcomes"]
        it1, it2 = p["mean_iterations_pregrasp_when_reached"], p["mean_iterations_grasp_when_reached"]
        fmt = lambda x: "–" if x is None else f"{x:.1f}"  # noqa: E731
        lines.append(f"| ours, {v} Jacobian | {p['successes']}/{p['trials']} | {o['no_path']} | "
                     f"{o['pregrasp_not_reached'] + o['grasp_not_reached']} ({o['pregrasp_not_reached']} / "
                     f"{o['grasp_not_reached']}) | {o['grasp_failed']} | {fmt(it1)} / {fmt(it2)} |")
    lines += ["| paper (Robonaut 2, real drill) | 19/21 | 1 | 1 | – | – |", "",
              f"Success predicate: {summary['success_predicate']}.", "", "Simplifications:", ""]
    lines += [f"- {s}" for s in summary["simplifications"]]
    roa = summary.get("region_of_attraction")
    if roa:
        lines += ["", f"Region of attraction of aspect pregrasp_{roa['demo']} (Broyden servo, {len(roa['offsets_m'])} "
                  f"batched rollouts): radius {roa['radius'] * 100:.0f} cm; fraction into the ε-region per start "
                  "radius: " + ", ".join(f"{r * 100:.0f} cm {s:.2f}" for r, s in zip(roa["radii"], roa["success"])),
                  "", "![region of attraction](roa.png)"]
    t = summary.get("timings_s", {})
    if t:
        lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items())]
    return "\n".join(lines) + "\n"


def run_from_config(config: dict[str, Any], out_dir) -> dict[str, Any]:
    """Run the study of `config` (merged over `default_config()`) into `out_dir`; returns the summary."""
    return run(resolve_config(config), Path(out_dir))


def run(cfg: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """The study of a resolved config into `out_dir` (see the module docstring). Returns the summary."""
    from atgjax.studies.results import STATE_NAME, check_resumable, fingerprint_sha
    from atgjax.utils.jaxsetup import enable_compilation_cache

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
    t0 = time.perf_counter()
    verbose = bool(cfg["run"]["progress"])
    log = lambda msg: _log(msg, t0, verbose)  # noqa: E731
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fp = config_fingerprint(cfg)
    state = check_resumable(out_dir, fp, resume=bool(cfg["run"]["resume"]))
    scene = Scene(cfg)
    timings = {}
    demos = record_demonstrations(cfg, scene)
    timings["demonstrations_s"] = time.perf_counter() - t0
    atg, _, _ = build_graph(demos)
    log(f"{len(demos)} demonstrations recorded; ATG {atg.num_nodes} nodes, {atg.num_edges} edges")
    csv_path = out_dir / "results.csv"
    if state is not None and csv_path.is_file():
        rows = _read_csv(csv_path)
        log(f"resumed: {len(rows)} finished trials in {csv_path}")
    else:
        t = time.perf_counter()
        rows = run_batch(cfg, scene, demos, trial_poses(cfg), list(cfg["servo"]["variants"]), log)
        timings["trials_s"] = time.perf_counter() - t
        text = _csv_text(rows)
        digest = sha256_bytes(text.encode("utf-8"))
        state = {"fingerprint_sha256": fingerprint_sha(fp), "fingerprint": fp, "files": {}, "pending": {}}
        atomic_write_json(out_dir / STATE_NAME, {**state, "pending": {"results.csv": digest}})
        atomic_write_text(csv_path, text)
        atomic_write_json(out_dir / STATE_NAME, {**state, "files": {"results.csv": sha256_file(csv_path)}})
    summary = summarise(cfg, rows, demos, {"nodes": atg.num_nodes, "edges": atg.num_edges})
    if cfg["roa"]["enabled"]:
        t = time.perf_counter()
        summary["region_of_attraction"] = measure_roa(cfg, scene, demos, log)
        plot_roa(summary["region_of_attraction"], float(cfg["servo"]["eps_pregrasp_px"]), out_dir / "roa.png")
        timings["roa_s"] = time.perf_counter() - t
    summary["timings_s"] = {**timings, "total_s": time.perf_counter() - t0}
    atomic_write_json(out_dir / "summary.json", summary)
    atomic_write_text(out_dir / "report.md", render_report(summary))
    log(f"done: {summary['headline']}")
    return summary
