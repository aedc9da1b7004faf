"""Configuration of the drill-servo study (002 §3): `default_config()` and its validation.

Every knob is named with its unit in the key (``_m`` metres, ``_rad`` radians, ``_px`` pixels). The YAML files
`configs/drill_servo.yaml` / `configs/drill_servo_quick.yaml` are merged over `default_config()` with unknown
keys refused (`atgjax.utils.config.deep_merge`, strict).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from atgjax.utils.config import ConfigError, deep_merge

VARIANTS = ("broyden", "exact")


def default_config() -> dict[str, Any]:
    """The experiment as 002 §3 sets it (5 demonstrations spanning 0-180°, 21 test poses in 0-180° within 10 cm),
    with the simulation's choices documented inline."""
    return {
        "experiment": "drill_servo",
        "seed": 0,  # test poses and keypoint noise
        "demos": {
            "n_demos": 5,  # grasp demonstrations, drill yaws evenly spaced over [yaw_min_rad, yaw_max_rad]
            "yaw_min_rad": 0.0,
            "yaw_max_rad": math.pi,
            # training position of the drill (handle centre) relative to the scene's drill (0.6, 0.05): a little
            # nearer the left shoulder, so that the demonstrated grasps lie inside the arm's reach sphere
            "drill_offset_xy_m": [-0.16, 0.12],
            "move_steps": 60,  # C MuJoCo physics steps per scripted motion (5 ms each)
            "settle_steps": 40,
            "probe_step": 0.002,  # exploratory moves of the demonstration's Jacobian (metres / radians per actuator)
        },
        "trials": {
            "n_trials": 21,
            "radius_m": 0.10,  # test positions uniform in a disc of this radius around the training position
            "yaw_min_rad": 0.0,
            "yaw_max_rad": math.pi,
        },
        "camera": {
            "name": "head_rgbd",  # the fixed head camera
            "width_px": 400,  # image plane of the servo's features (projection only: nothing is rendered)
            "height_px": 240,
        },
        "perception": {
            # "keypoints": a DIAGNOSTIC perception: fixed points of the drill and the hand read from the simulator,
            # perfectly matched by identity, with Gaussian noise of keypoint_noise_m on each 3-D position (the
            # RGB-D keypoint's) before projection; occlusion is ignored (a point is seen when it projects inside
            # the image). The CNN features of the socket study are not used here.
            "features": "keypoints",
            "keypoint_noise_m": 0.001,
        },
        "servo": {
            "variants": list(VARIANTS),  # Broyden's online estimate and the exact jax.jacfwd Jacobian, side by side
            "max_iterations": 10,  # servo iterations at most per target aspect
            "move_steps": 20,  # physics steps per servo move (every MJX rollout of the study has this length)
            "gain": 0.6,
            "damping_px": 2.0,  # λ of the damped least squares, pixels per actuator unit
            "max_step_slide_m": 0.02,
            "max_step_hinge_rad": 0.12,
            "angle_weight_px_per_rad": 30.0,  # image orientations enter the error as this many pixels per radian
            # beyond 002's image-plane features: each hand keypoint's RGB-D depth as a feature, this many pixels per
            # metre (0 = image-plane locations and orientations only, as the paper). Without it the distance along
            # the viewing ray is nearly unobservable (measured 2026-12-18, default config otherwise: with 0, an image
            # error inside the 2.5 px ε-region still left 1-3.5 cm handle errors; Broyden 9/21, exact 14/21, against
            # 20/21 and 20/21 with 300)
            "depth_weight_px_per_m": 300.0,
            # Broyden's estimate of the pregrasp servo carries into the grasp servo (updated with the open-loop move
            # between them); false = restart from the demonstration's Jacobian of the grasp aspect
            "carry_jacobian": True,
            # ε-regions of the intermediate aspects: RMS weighted image error below which the servo has converged
            "eps_pregrasp_px": 4.0,
            "eps_grasp_px": 2.5,
        },
        "actions": {
            "open_loop_rollouts": 2,  # rollouts of servo.move_steps per open-loop move segment (interpolated)
            "close_rollouts": 3,  # rollouts closing the fingers
            "settle_rollouts": 1,  # before the first observation
        },
        "roa": {
            # the region of attraction of one aspect (demonstration `demo`'s pregrasp) under the Broyden servo,
            # by batched rollouts from starts displaced by each radius (atgjax.graph.estimate_region_of_attraction)
            "enabled": True,
            "demo": 2,
            "radii_m": [0.01, 0.02, 0.04, 0.06, 0.08],
            "n_samples": 8,
            "min_success": 0.95,  # the largest radius up to which at least this fraction converges
        },
        "metric": {
            # success (simulator truth): after closing the fingers, the handle centre within handle_tol_m of its
            # demonstrated place in the palm frame, its yaw in the palm frame within handle_yaw_tol_rad, the drill
            # upright within tilt_tol_rad
            "handle_tol_m": 0.012,
            "handle_yaw_tol_rad": 0.3,
            "tilt_tol_rad": 0.2,
        },
        "run": {"progress": True, "resume": True},
    }


def resolve_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """Merge `config` over `default_config()` (unknown keys raise `UnknownKeyError`, a KeyError) and validate it.

    Raises:
      ConfigError (a ValueError): a value out of range, naming its dotted key.
    """
    cfg = deep_merge(default_config(), dict(config or {}), strict=True)

    def need(ok: bool, key: str, expected: str) -> None:
        if not ok:
            value = cfg
            for part in key.split("."):
                value = value[part]
            raise ConfigError(f"{key}: expected {expected}, got {value!r}")

    need(cfg["experiment"] == "drill_servo", "experiment", "'drill_servo'")
    need(isinstance(cfg["seed"], int) and 0 <= cfg["seed"] < 2 ** 31, "seed", "an integer in [0, 2**31)")
    d, t, c, s, a, m = (cfg[k] for k in ("demos", "trials", "camera", "servo", "actions", "metric"))
    need(1 <= d["n_demos"] <= 32, "demos.n_demos", "an integer in 1..32")
    need(d["yaw_min_rad"] <= d["yaw_max_rad"], "demos.yaw_max_rad", ">= demos.yaw_min_rad")
    need(len(d["drill_offset_xy_m"]) == 2 and max(abs(v) for v in d["drill_offset_xy_m"]) <= 0.2,
         "demos.drill_offset_xy_m", "[x, y] within 0.2 m")
    need(d["move_steps"] >= 1 and d["settle_steps"] >= 0, "demos.move_steps", ">= 1 physics steps")
    need(0 < d["probe_step"] <= 0.05, "demos.probe_step", "in (0, 0.05]")
    need(1 <= t["n_trials"] <= 4096, "trials.n_trials", "an integer in 1..4096")
    need(0 <= t["radius_m"] <= 0.2, "trials.radius_m", "in [0, 0.2] metres")
    need(t["yaw_min_rad"] <= t["yaw_max_rad"], "trials.yaw_max_rad", ">= trials.yaw_min_rad")
    need(c["name"] == "head_rgbd", "camera.name", "'head_rgbd' (the drill scene's fixed head camera)")
    for key in ("width_px", "height_px"):
        need(16 <= c[key] <= 4096, f"camera.{key}", "16..4096 pixels")
    need(cfg["perception"]["features"] == "keypoints", "perception.features", "'keypoints' (the only one built)")
    need(0 <= cfg["perception"]["keypoint_noise_m"] <= 0.01, "perception.keypoint_noise_m", "in [0, 0.01] metres")
    variants = list(s["variants"])
    need(bool(variants) and len(set(variants)) == len(variants) and all(v in VARIANTS for v in variants),
         "servo.variants", f"a non-empty list of distinct names from {list(VARIANTS)}")
    need(1 <= s["max_iterations"] <= 200, "servo.max_iterations", "an integer in 1..200")
    need(1 <= s["move_steps"] <= 1000, "servo.move_steps", "1..1000 physics steps")
    for key in ("gain", "max_step_slide_m", "max_step_hinge_rad", "eps_pregrasp_px", "eps_grasp_px"):
        need(s[key] > 0, f"servo.{key}", "> 0")
    need(s["damping_px"] >= 0 and s["angle_weight_px_per_rad"] >= 0, "servo.damping_px", ">= 0")
    need(s["depth_weight_px_per_m"] >= 0, "servo.depth_weight_px_per_m", ">= 0")
    need(isinstance(s["carry_jacobian"], bool), "servo.carry_jacobian", "true or false")
    for key in ("open_loop_rollouts", "close_rollouts"):
        need(a[key] >= 1, f"actions.{key}", ">= 1")
    need(a["settle_rollouts"] >= 0, "actions.settle_rollouts", ">= 0")
    for key in ("handle_tol_m", "handle_yaw_tol_rad", "tilt_tol_rad"):
        need(m[key] > 0, f"metric.{key}", "> 0")
    need(isinstance(cfg["run"]["resume"], bool), "run.resume", "true or false")
    r = cfg["roa"]
    need(isinstance(r["enabled"], bool), "roa.enabled", "true or false")
    need(0 <= r["demo"] < d["n_demos"], "roa.demo", f"a demonstration index in 0..{d['n_demos'] - 1}")
    need(bool(r["radii_m"]) and min(r["radii_m"]) >= 0 and max(r["radii_m"]) <= 0.3, "roa.radii_m",
         "a non-empty list of radii in [0, 0.3] metres")
    need(1 <= r["n_samples"] <= 1024, "roa.n_samples", "an integer in 1..1024")
    need(0 < r["min_success"] <= 1, "roa.min_success", "in (0, 1]")
    return cfg


def check_output_folder(cfg: dict[str, Any], out_dir) -> None:
    """Raise `atgjax.studies.results.ResultsError` (naming --overwrite) when a run of `cfg` into `out_dir` would
    replace finished results of another config or code there; changes nothing."""
    from atgjax.studies.results import check_resumable

    check_resumable(out_dir, config_fingerprint(cfg), resume=bool(cfg["run"]["resume"]))


def config_fingerprint(cfg: dict[str, Any]) -> dict[str, Any]:
    """The result-determining part of a resolved config plus the code's identity (progress display left out)."""
    from atgjax.utils.provenance import code_identity

    out = copy.deepcopy(cfg)
    out.pop("run", None)
    out["code"] = code_identity()
    return out


def trial_poses(cfg: dict[str, Any]) -> np.ndarray:
    """(T, 3) seeded test poses (x offset, y offset from the training position in metres, yaw in radians):
    positions uniform in the disc `trials.radius_m`, yaws uniform in [yaw_min_rad, yaw_max_rad]."""
    t = cfg["trials"]
    rng = np.random.default_rng(int(cfg["seed"]))
    n = int(t["n_trials"])
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    rad = float(t["radius_m"]) * np.sqrt(rng.uniform(0.0, 1.0, n))
    yaw = rng.uniform(float(t["yaw_min_rad"]), float(t["yaw_max_rad"]), n)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang), yaw], 1)


__all__ = ["VARIANTS", "check_output_folder", "config_fingerprint", "default_config", "resolve_config", "trial_poses"]
