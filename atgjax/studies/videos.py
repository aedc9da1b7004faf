"""Trial videos of the socket-placement study: what the agent saw, decided and did, step by step, as GIFs.

    videos = write_study_videos(summary, pools, sim, out_dir)     # after the sweep; summary["videos"]

For every number of demonstrations n, the first successful and the first failed trial of pool 0 (by trial
index, from results.csv) are run again, one world at a time, on the agent loop (`observed_step`:
`atgjax.agent.agent_step` jitted, returning also the observation the step perceived). Each agent step gives:

  * a keyframe: the exact MJX state the step observed (qpos, qvel, ctrl, mocap, the grasp weld's eq_data);
  * in-between frames: the step's commanded hand move (and, after an a_RP, the settling) replayed with C MuJoCo
    from that keyframe (`mujoco.mj_step`), so the motion between observations is visible; the next keyframe is
    again the MJX state, so the replay never drifts (the structural search's rollout is not replayed: its end
    state is the next keyframe).

Frames are rendered offscreen with `mujoco.Renderer` (MUJOCO_GL=egl headless) from the agent's camera and a
perspective view beside it, with markers drawn into the MuJoCo scene (3D, so both views agree):

  * small orange / cyan spheres: the traced features of the clusters whose MAP node is the tool / the target
    (other clusters grey); the tool's move with the hand after its observation (rigid grasp);
  * red spheres: the tool features v_m of the a_VV pairs found; green spheres: their goals
    g_m = xyz(v'_m) + offset_m (000 §III-A5, eq. of φ_V); a line from each v_m to its goal.

A caption names the ATG, the sweep's outcome, the step, the planner's chosen edge and the controller's move.
The re-run is unbatched, so it can round differently from the batched sweep; each video records the re-run's
own outcome next to the sweep's (`agrees_with_sweep`).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import struct

from atgjax.actions.types import KIND_RP, KIND_RV, KIND_VV
from atgjax.agent import HandBody, agent_step, init_state
from atgjax.utils.io import atomic_write_bytes

VIEW_PX = 128  # each of the two views is VIEW_PX x VIEW_PX; a frame is (VIEW_PX + CAPTION_PX, 2 VIEW_PX, 3)
CAPTION_PX = 24
FRAMES_PER_MOVE = 5  # replayed frames per commanded move (and per settling rollout)
FPS = 8
HOLD_FRAMES = 4  # the last frame (the outcome) is shown this many frames
PERSPECTIVE = {"azimuth": 135.0, "elevation": -30.0, "distance": 0.32}  # the side view, looking at the bolt top

FEATURE_R_M, PAIR_R_M = 0.004, 0.006  # large enough to see at VIEW_PX
RGBA = {"tool": (1.0, 0.55, 0.0, 0.9), "target": (0.0, 0.85, 1.0, 0.9), "other": (0.6, 0.6, 0.6, 0.6),
        "pair_tool": (1.0, 0.1, 0.1, 1.0), "goal": (0.1, 1.0, 0.2, 1.0)}
KIND_NAMES = {-1: "no action", KIND_VV: "a_VV", KIND_RP: "a_RP", KIND_RV: "a_RV"}


@struct.dataclass
class _ObservedBody(HandBody):
    """A `HandBody` whose `observe` returns an observation already computed in the same trace (`seen`)."""

    seen: Any = None

    def observe(self, world, k):
        return self.seen


def observed_step(world, state, task, body: HandBody, cfg):
    """`atgjax.agent.agent_step` for one world, also returning the observation the step perceived.

    The observation is computed once (`body.observe(world, state.step)`, the key agent_step uses) and handed to
    agent_step through a body that returns it, so the decision is agent_step's own. Unbatched; jit it
    (`observed_step_jit`, `cfg` static). Returns (world, state, info, observation).
    """
    obs = body.observe(world, state.step)
    fields = {f.name: getattr(body, f.name) for f in dataclasses.fields(body)}
    world, state, info = agent_step(world, state, task, _ObservedBody(**fields, seen=obs), cfg)
    return world, state, info, obs


observed_step_jit = jax.jit(observed_step, static_argnames=("cfg",))


def _host(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def trial_parts(sim, policy):
    """(task, body, AgentConfig, agent steps) of one learned ATG policy on `sim`'s agent loop (as the sweep's)."""
    from atgjax.studies.pipeline import _agent_body, agent_config, agent_steps

    static = sim.agent_static([policy])
    task = jax.tree_util.tree_map(lambda x: x[0], static.tasks)
    return task, _agent_body(static, sim.agent_episode()), agent_config(sim.lcfg), agent_steps(sim.lcfg)


def record_trial(sim, policy, world) -> dict[str, Any]:
    """Run one trial (one unbatched world, e.g. `jax.tree_util.tree_map(lambda x: x[i], sim.make(rows))`) step
    by step on the agent loop, keeping what a video needs.

    Returns a dict of host arrays: "keyframes" (T + 1 worlds: before each step and the end), "obs" (T
    observations), "info" (T per-step info dicts: map_nodes (C,), edge, kind, move (3,) metres, ...),
    "seated_error_m" and "success" (simulator truth at the end, the study's metric), "socket_error_m" (at the
    seating a_RP, Fig. 11's metric; at the end if it never ran).
    """
    from atgjax.sim.scenes import DIMENSIONS, name_id

    task, body, cfg, n_steps = trial_parts(sim, policy)
    state = init_state(task, body.pcfg.max_clusters)
    socket, bolt = name_id(sim.model, "site", "socket_tip"), name_id(sim.model, "site", "bolt_top")
    up = np.array([0.0, 0.0, sim.approach_height_m])
    keyframes, observations, infos, fig11 = [], [], [], None
    with jax.default_matmul_precision(body.pcfg.precision):  # as the sweep (agent_trials)
        for _ in range(n_steps):
            keyframes.append(_host(world))
            world, state, info, obs = observed_step_jit(world, state, task, body, cfg)
            info = _host(info)
            if fig11 is None and int(info["kind"]) == KIND_RP:  # the socket just before the seating a_RP moved
                xp = keyframes[-1].data.site_xpos
                fig11 = float(np.linalg.norm(xp[socket] - (xp[bolt] + up)))
            observations.append(_host(obs))
            infos.append(info)
    end = _host(world)
    keyframes.append(end)
    xp = end.data.site_xpos
    seated = float(np.linalg.norm(xp[socket] - (xp[bolt] - np.array([0.0, 0.0, DIMENSIONS["bolt_height_above_plate"]]))))
    if fig11 is None:
        fig11 = float(np.linalg.norm(xp[socket] - (xp[bolt] + up)))
    return {"keyframes": keyframes, "obs": observations, "info": infos, "seated_error_m": seated,
            "success": bool(seated <= sim.lcfg.seated_tol_m), "socket_error_m": fig11}


def pair_points(obs, maps, policy):
    """The a_VV's pairs in one observation: (tool features v_m (P, 3), goals g_m (P, 3)) of the pairs found, world
    frame metres (the clusters with MAP node 0 = tool and 1 = target; nothing when one is missing)."""
    from atgjax.actions.potentials import goals_from_features, match_features
    from atgjax.studies.pipeline import TARGET_NODE, TOOL_NODE

    maps = np.asarray(maps)
    if not ((maps == TOOL_NODE).any() and (maps == TARGET_NODE).any()):
        return np.zeros((0, 3)), np.zeros((0, 3))
    tc, gc = int(np.argmax(maps == TOOL_NODE)), int(np.argmax(maps == TARGET_NODE))
    v, v_found = match_features(obs.feature_ids[tc], obs.feature_xyz[tc], obs.feature_valid[tc], policy.tool_ids)
    ref, ref_found = match_features(obs.feature_ids[gc], obs.feature_xyz[gc], obs.feature_valid[gc],
                                    policy.target_ids[:, None, :])
    goal, goal_ok = goals_from_features(ref, policy.offsets, ref_found)
    use = np.asarray(v_found & goal_ok & policy.valid)
    return np.asarray(v)[use], np.asarray(goal)[use]


def _markers(scene, obs, maps, pairs, tool_shift):
    """Add the features, pairs and goals of one step to a `mujoco.MjvScene` (tool points shifted by the hand's
    motion since the observation)."""
    import mujoco

    def add(kind, size, pos, rgba, to=None):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, kind, np.array([size, 0.0, 0.0]), np.asarray(pos, np.float64), np.eye(3).ravel(),
                            np.asarray(rgba, np.float32))
        if to is not None:
            mujoco.mjv_connector(g, kind, size, np.asarray(pos, np.float64), np.asarray(to, np.float64))
        scene.ngeom += 1

    sphere, line = mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_LINE
    maps = np.asarray(maps)
    for c in range(obs.feature_xyz.shape[0]):
        if not obs.cluster_valid[c]:
            continue
        role = "tool" if maps[c] == 0 else "target" if maps[c] == 1 else "other"
        shift = tool_shift if role == "tool" else 0.0
        for k in np.flatnonzero(obs.feature_valid[c]):
            add(sphere, FEATURE_R_M, obs.feature_xyz[c, k] + shift, RGBA[role])
    for v, g in zip(*pairs):
        add(sphere, PAIR_R_M, v + tool_shift, RGBA["pair_tool"])
        add(sphere, PAIR_R_M, g, RGBA["goal"])
        add(line, 2.0, v + tool_shift, RGBA["goal"], to=g)


def _mj_state(model, world):
    """C MuJoCo (model copy with the world's eq_data, data) of one host world (unbatched)."""
    from atgjax.sim.worlds import to_mujoco_data

    return to_mujoco_data(model, jax.tree_util.tree_map(lambda x: np.asarray(x)[None], world), 0)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    strip = Image.new("RGB", (img.shape[1], CAPTION_PX), (255, 255, 255))
    ImageDraw.Draw(strip).multiline_text((3, 1), text, fill=(0, 0, 0), spacing=1)
    return np.concatenate([np.asarray(strip, np.uint8), img], axis=0)


def render_trial(sim, policy, record: dict, title: str, view_px: int = VIEW_PX,
                 frames_per_move: int = FRAMES_PER_MOVE) -> np.ndarray:
    """(F, view_px + CAPTION_PX, 2 view_px, 3) uint8 frames of a recorded trial (`record_trial`): the agent's
    camera and the perspective view side by side, markers and a caption per frame (see the module doc).

    Per agent step: its keyframe, then (frames_per_move > 0) that many replayed frames per rollout of the
    executed move (1 + seat_rollouts - 1 rollouts after an a_RP / a_RV); frames_per_move = 0: keyframes only. The
    end state closes it, HOLD_FRAMES times."""
    import mujoco

    from atgjax.sim.scenes import name_id

    model = sim.model
    cam = name_id(model, "camera", sim.pcfg.camera)
    palm = name_id(model, "body", "right_palm")
    bolt = name_id(model, "site", "bolt_top")
    slide = np.asarray(sim.slide_act)
    lc = sim.lcfg
    settle_rollouts = max(int(lc.seat_rollouts) - 1, 0)
    free = mujoco.MjvCamera()
    free.type = mujoco.mjtCamera.mjCAMERA_FREE
    for k, v in PERSPECTIVE.items():
        setattr(free, k, v)
    opt = mujoco.MjvOption()
    opt.sitegroup[:] = 0
    frames = []
    renderer = mujoco.Renderer(model, view_px, view_px)
    try:
        def shot(m, d, obs, maps, pairs, palm0, text):
            shift = d.xpos[palm] - palm0
            views = []
            free.lookat[:] = d.site_xpos[bolt]
            for camera in (cam, free):
                renderer.update_scene(d, camera=camera, scene_option=opt)
                if obs is not None:
                    _markers(renderer.scene, obs, maps, pairs, shift)
                views.append(renderer.render().copy())
            frames.append(_caption(np.concatenate(views, axis=1), text))

        n_steps = len(record["obs"])
        for t in range(n_steps):
            obs, info = record["obs"][t], record["info"][t]
            maps, kind, edge = info["map_nodes"], int(info["kind"]), int(info["edge"])
            move = np.asarray(info["move"], np.float64)
            pairs = pair_points(obs, maps, policy) if kind == KIND_VV else (np.zeros((0, 3)), np.zeros((0, 3)))
            m, d = _mj_state(model, record["keyframes"][t])
            palm0 = d.xpos[palm].copy()
            text = (f"{title}\nstep {t + 1}/{n_steps}: MAP nodes {list(np.asarray(maps).tolist())}, edge {edge} "
                    f"{KIND_NAMES.get(kind, kind)}, move {np.linalg.norm(move) * 1000:.1f} mm")
            shot(m, d, obs, maps, pairs, palm0, text)
            if kind < 0 or frames_per_move <= 0:
                continue
            d.ctrl[slide] += move
            rollouts = 1 + (settle_rollouts if kind in (KIND_RP, KIND_RV) else 0)
            every = max(int(lc.move_steps) // int(frames_per_move), 1)
            for i in range(rollouts * int(lc.move_steps)):
                mujoco.mj_step(m, d)
                if (i + 1) % every == 0:
                    shot(m, d, obs, maps, pairs, palm0, text)
        m, d = _mj_state(model, record["keyframes"][-1])
        verdict = "seated" if record["success"] else "not seated"
        text = f"{title}\nend: {verdict} (seated error {record['seated_error_m'] * 1000:.1f} mm)"
        for _ in range(HOLD_FRAMES):
            shot(m, d, None, None, None, d.xpos[palm].copy(), text)
    finally:
        renderer.close()
    return np.stack(frames)


def write_gif(path: str | Path, frames: np.ndarray, fps: int = FPS) -> Path:
    """Write (F, H, W, 3) uint8 frames as a looping GIF, atomically (`atomic_write_bytes`)."""
    import imageio.v3 as iio

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) < 1:
        raise ValueError(f"frames: expected (F >= 1, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    data = iio.imwrite("<bytes>", frames, extension=".gif", plugin="pillow", duration=int(1000 / fps), loop=0)
    return atomic_write_bytes(path, data)


def choose_trials(rows: list[dict], n_demos: list[int], pool: int = 0) -> list[dict]:
    """Per n (in `n_demos` order): the first successful and the first failed trial of `pool` (by trial index) in
    results rows (`atgjax.studies.results.read_csv`); as many as exist. Returns [{n_demos, trial, success}]."""
    chosen = []
    for n in n_demos:
        mine = sorted((r for r in rows if r["n_demos"] == n and r.get("pool", 0) == pool), key=lambda r: r["trial"])
        for want in (True, False):
            hit = next((r for r in mine if bool(r["success"]) == want), None)
            if hit is not None:
                chosen.append({"n_demos": int(n), "trial": int(hit["trial"]), "success": want})
    return chosen


def write_study_videos(summary: dict[str, Any], pools, sim, out_dir: Path, log=None) -> dict[str, Any]:
    """The socket study's trial videos into `out_dir/videos/` (see the module doc). Returns summary["videos"]:
    {"items": [{n_demos, trial, sweep_success, rerun_success, agrees_with_sweep, file (relative to out_dir),
    frames}], "skipped": [why], "seconds": float}; a failure to render (no GL context) is reported there as
    "error" instead of raised, since the study's results are already written."""
    from atgjax.studies import grid as grid_mod
    from atgjax.studies import results as res

    t0 = time.perf_counter()
    cfg = summary["config"]
    rows = res.read_csv(out_dir / res.csv_name(res.MAIN_VARIANT))
    chosen = choose_trials(rows, cfg["demos"]["n_demos"])
    g = cfg["grid"]
    full_grid = grid_mod.paper_grid(g["r_xy_m"], g["r_theta_rad"], g["b_xy_m"])
    chunk = int(cfg["run"]["chunk_trials"])
    out = {"items": [], "skipped": [], "legend": LEGEND}
    todo = []
    for c in chosen:
        pol = pools[0]["policies"].get(f"n{c['n_demos']}")
        if pol is None:
            out["skipped"].append(f"n={c['n_demos']}: no a_VV learned (the agent never acts)")
        else:
            todo.append((c, pol))
    gl_error = _gl_error(sim.model)
    if gl_error:
        out["error"] = gl_error
        todo = []
        if log:
            log(gl_error)
    for start in range(0, len(todo), chunk):  # worlds made at the sweep's batch size (its compiled program)
        part = todo[start:start + chunk]
        perts = full_grid[[c["trial"] for c, _ in part]]
        worlds = sim.make(np.concatenate([perts, np.repeat(perts[-1:], chunk - len(part), axis=0)]))
        for i, (c, pol) in enumerate(part):
            world = jax.tree_util.tree_map(lambda x: x[i], worlds)
            rec = record_trial(sim, pol, world)
            outcome = "success" if c["success"] else "failure"
            title = f"n = {c['n_demos']} demos, trial {c['trial']} ({outcome} in the sweep)"
            frames = render_trial(sim, pol, rec, title)
            name = f"videos/n{c['n_demos']}_trial{c['trial']}_{outcome}.gif"
            write_gif(out_dir / name, frames)
            out["items"].append({"n_demos": c["n_demos"], "trial": c["trial"], "sweep_success": c["success"],
                                 "rerun_success": rec["success"],
                                 "agrees_with_sweep": rec["success"] == c["success"],
                                 "rerun_seated_error_m": rec["seated_error_m"], "file": name,
                                 "frames": int(len(frames))})
            if log:
                log(f"video {name} ({len(frames)} frames)")
    out["seconds"] = time.perf_counter() - t0
    return out


LEGEND = ("left: the agent's camera; right: a perspective view. Small orange / cyan spheres: the traced features of "
          "the clusters the filter maps to the tool / the target node (grey: other clusters); red: the tool "
          "features of the a_VV pairs found; green: their goals (target feature + learned offset), a line from "
          "each tool feature to its goal. Between observations the commanded move is replayed with C MuJoCo "
          "from the MJX state; every step starts from the agent loop's own (MJX) state.")


def _gl_error(model) -> str | None:
    """None when `mujoco.Renderer` can open a GL context here, else one line saying why (and what to set)."""
    import mujoco

    try:
        mujoco.Renderer(model, 8, 8).close()
    except Exception as exc:  # noqa: BLE001 - any GL back-end failure means: no videos on this machine
        return (f"no videos: mujoco.Renderer failed ({type(exc).__name__}: {' '.join(str(exc).split())[:160]}); "
                f"headless machines need MUJOCO_GL=egl set before MuJoCo is first imported "
                f"(MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')})")
    return None
