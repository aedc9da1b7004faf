"""Configuration of the socket-placement study: `default_config()` and its validation.

Every knob is named with its unit in the key (``_m`` metres, ``_rad`` radians, ``_px`` pixels, ``_s``
seconds). `configs/socket_placement.yaml` mirrors `default_config()` key for key; a YAML file (and
`--set key=value` overrides) are merged over the defaults with unknown keys refused.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from atgjax.learn.distill import STABILITY_TOL_M
from atgjax.studies import grid as _grid
from atgjax.utils.config import ConfigError, deep_merge


def default_config() -> dict[str, Any]:
    """The full study as the paper sets it (000 §IV-D), with the CPU-budget choices documented inline.

    The perception, loop and search numbers are read from the runtime's own config objects
    (`PerceptionConfig`, `LoopConfig`, `SearchConfig` defaults), so they exist once; `perception_config`,
    `loop_config` and `search_config` turn a resolved config back into those objects.
    """
    from atgjax.actions.search import SearchConfig
    from atgjax.perception.observe import PerceptionConfig
    from atgjax.studies.pipeline import LoopConfig

    P, L, S = PerceptionConfig(), LoopConfig(), SearchConfig()
    return {
        "experiment": "socket_placement",
        "seed": 0,  # master seed: RANSAC keys, structural search noise, trial subsets
        "scene": {"name": "socket_placement"},
        "grid": {
            # The paper's 125-trial grid (000 §IV-D), metres / radians.
            "r_xy_m": [list(p) for p in _grid.PAPER_R_XY_M],
            "r_theta_rad": list(_grid.PAPER_R_THETA_RAD),
            "b_xy_m": [list(p) for p in _grid.PAPER_B_XY_M],
            "max_trials": None,  # null = every combination; an int = seeded subset (smoke runs only)
        },
        "demos": {
            "pool_size": 5,  # scripted demonstrations in the pool
            "n_demos": [1, 2, 3, 4, 5],  # ATGs from the first n demonstrations of the pool
            "seed": 1000,  # demonstration perturbations (a different stream from the test grid)
            # Independent demonstration pools (error bars over pools, 000 Fig. 11): pool p draws its own
            # `pool_size` demonstrations with seed `seed + p` and learns every ATG variant from them; all pools'
            # ATGs run in the same sweep (trials x pools x variants). 1 = the study's single pool.
            "n_pools": 1,
            "r_xy_radius_m": 0.025,  # in-hand offset uniform in a disc of this radius
            "r_theta_range_rad": 0.25,  # in-hand angle uniform in [-range, range]
            "b_xy_radius_m": 0.04,  # bolt platform offset uniform in a disc of this radius
            "table2_pair": [0, 1],  # Table II: distilled from these two vs single ATGs from each
            "approach_height_m": 0.01,  # demonstrated a_VV end: socket tip this far above the bolt top, on its axis
            "press_m": 0.003,  # the demonstrated seating drop aims this far below the seated height
        },
        "camera": {
            "name": P.camera,  # fixed camera of the scene looking down at the bolt platform ("overhead")
            "fovy_deg": 30.0,  # narrower than the scene's 40 deg: ~3 mm per pixel at the ratchet at 99 px
            "width_px": P.width,  # observation size (AlexNet input); 99 keeps the CPU run within budget
            "height_px": P.height,
        },
        "vision": {
            "arch": P.arch,
            "weights": None,  # null = the embedded/bundled weights resolved by atgjax.vision.resolve_weights
            # N5, N4, N3. The papers use (3, 3, 3) with trained weights. With the embedded UNTRAINED weights the
            # conv4/conv3 tuples do not repeat across scenes (measured: no pair re-found), conv5 tuples do, so
            # the default traces 8 conv5 features; pass [3, 3, 3] together with a trained weights file.
            "n_per_layer": list(P.n_per_layer),  # [8, 0, 0]
            # "cnn" (the paper's features) or "oracle": a DIAGNOSTIC that replaces the CNN features by fixed
            # object points read from the simulator (perfect re-identification; atgjax.perception
            # .ORACLE_POINTS), so the ATG loop's own accuracy can be told apart from the perception's.
            "features": P.features,  # "cnn"
            # CNN matmul/conv precision: "highest" (float32; a GPU reproduces the CPU's feature choices) or
            # "default" (TF32 on recent NVIDIA GPUs: faster, but top-N filter choices can flip).
            "precision": P.precision,  # "highest"
        },
        "clusters": {
            "max_clusters": P.max_clusters,  # 2: tool-in-hand and bolt platform (largest first)
            "distance_m": P.cluster_distance_m,  # 0.03 m neighbour distance: merges palm + ratchet (2.1 cm step)
            "ransac_iters": P.ransac_iters,
            "ransac_threshold_m": P.ransac_threshold_m,
            "dilate_px": P.dilate_px,  # mask dilation (001 §III-A: keep the boundary)
            "min_cluster_px": P.min_cluster_px,  # smaller clusters are dropped
        },
        "action": {
            "n_pairs": 5,  # a_VV: top-N (tool feature, target feature) pairs kept (000 §III-C2)
            "stability_tol_m": STABILITY_TOL_M,  # a tool feature is "held rigidly" if it moves less than this in the hand
        },
        "controller": {
            # The closed-loop a_VV (000 §III-A5: "executed multiple times with updated visual feature locations on
            # the grasped object until convergence"): at most max_iterations executions, each with a fresh
            # observation, stopping once the commanded translation is shorter than converged_m. Trials run on the
            # agent loop (atgjax.agent: observe -> Bayes filter -> planner -> a_VV / a_RP in closed form -> physics).
            "max_iterations": L.max_iterations,  # 4
            "converged_m": L.converged_m,  # 0.001
            "gain": L.gain,  # fraction of the solved correction applied per iteration
            "move_steps": L.move_steps,  # physics steps (5 ms) per hand move; every rollout has this length
            "seat_rollouts": L.seat_rollouts,  # rollouts of move_steps for the seating a_RP drop
            "settle_steps": L.settle_steps,  # physics steps settling a new world's grasp before the first view
            # How an a_VV combines its pairs' translations: "mean" (φ_V's least-squares minimiser), "median", or
            # "consensus" (the largest group of pairs agreeing within consensus_m, averaged: a feature re-found on
            # another part of the object is outvoted); see atgjax.actions.translation.combine_pair_moves.
            "combine": L.combine,  # "consensus"
            "consensus_m": L.consensus_m,
        },
        # The mating a_RP's structural search (000 §III-A5, §IV-A; atgjax.actions.search): after the demonstrated
        # drop, if the wrist load says the socket rests on something, a spiral in the bolt's plane with a
        # force-controlled (compliant) descent until the socket drops, then a sideways probe checks it is seated
        # (the robot's own verdict, reported beside the simulator's truth).
        "search": {
            "enabled": True,
            "radius_m": S.radius_m,  # spiral radius
            "pitch_m": S.pitch_m,  # between turns (the socket's radial clearance is 1.0 mm)
            "step_m": S.step_m,  # along the spiral per control tick
            "press_n": S.press_n,  # contact load held while searching
            "block_n": S.block_n,  # load after the drop above which the socket rests on something
            "drop_m": S.drop_m,  # fall below the search's highest point that means "dropped in"
            "wiggle_m": S.wiggle_m,  # the seating check's sideways probe
            "wiggle_n": S.wiggle_n,  # 4.5 N: seated when the load along the probe exceeds this (measured: seated 5.6-17 N, a socket resting tilted on the bolt top 2-3.7 N)
            "control_every": S.control_every,  # physics steps per control tick
        },
        "metric": {
            # Success = seated: socket tip within this of its seated pose (scene radial clearance 1.0 mm
            # + 1.0 mm contact / weld compliance).
            "seated_tol_m": L.seated_tol_m,  # 0.002
        },
        "refine": {
            "enabled": True,  # beyond the paper: refine distilled a_VV offsets with optax on demo data only
            # Adam's steps move each offset by about learning_rate (metres). Measured through the simulation, the
            # distilled offsets already sit within ~3 um of the demonstration loss's minimum (atgjax.studies.refine),
            # so 2 mm steps only oscillate around it (default run, n=2: 4.89 -> 5.97 mm RMS and back in 100 steps);
            # 0.2 mm keeps the excursion small; 30 steps (0.2-2 s each for 5 worlds on the 2-core CPU) bound the time.
            "steps": 30,
            "learning_rate": 0.0002,
            "n_demos": [2, 5],  # which distilled ATGs get a refined curve (two, to keep the CPU run < 15 min)
            # physics steps of the differentiated a_VV move (null = controller.move_steps, the episode's move;
            # fewer end the move before the hand settles, so the loss would measure a different move)
            "move_steps": None,
        },
        "run": {
            "chunk_trials": 5,  # worlds per jitted call (demonstrations are padded to it: one compile per stage)
            "progress": True,
            # keep finished trials of an interrupted run with the same config; false refuses a folder that holds
            # results (never deletes them): the CLI's --overwrite replaces them
            "resume": True,
            # Demonstration pools per sweep call: null = every pool's ATGs in one call (trials x pools x
            # variants, the widest batch); k = k pools per call (bounds memory for many pools). Calls of k
            # pools compile a different program from calls of all pools, so pool 0 agrees with a single-pool
            # run bit for bit only at k = 1 (otherwise to float32 rounding, ~1e-7 m measured). On the 2-core CPU
            # the quick config with 2 pools in one call (5 trials x 10 ATGs) HUNG in jaxlib's batched LAPACK
            # Cholesky (thread-pool deadlock in ParallelBatchMap, seen with gdb); pools_per_call=1 ran it in
            # 3 min: use 1 on CPUs.
            "pools_per_call": None,
        },
        "output": {
            # trial videos (GIF, atgjax.studies.videos): one successful and one failed trial per n, re-run on the
            # agent loop after the sweep and rendered with mujoco.Renderer; linked from report.md. Off by default:
            # the re-run compiles the single-world agent step (2-8 min on a 2-core CPU), which would take the main
            # job past its CPU time budget; `--set output.videos=true` turns them on.
            "videos": False,
        },
    }


def resolve_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """Merge `config` over `default_config()` (unknown keys raise KeyError) and validate it.

    Raises:
      UnknownKeyError (a ConfigError and a KeyError): a key that the study does not know.
      ConfigError (a ValueError): a value of the wrong type or out of range, or a weights file that cannot be
        used (named in the message).
    """
    cfg = deep_merge(default_config(), dict(config or {}), strict=True)
    if cfg["experiment"] != "socket_placement":
        raise ConfigError(f"experiment: expected 'socket_placement', got {cfg['experiment']!r}")
    pool = int(cfg["demos"]["pool_size"])
    if pool <= 0:
        raise ConfigError(f"demos.pool_size: expected a positive count, got {pool}")
    ns = [int(n) for n in cfg["demos"]["n_demos"]]
    if not ns or any(n < 1 or n > pool for n in ns):
        raise ConfigError(f"demos.n_demos: expected counts in 1..pool_size={pool}, got {ns}")
    cfg["demos"]["n_demos"] = ns
    raw_pools = cfg["demos"]["n_pools"]
    if isinstance(raw_pools, bool) or not isinstance(raw_pools, (int, np.integer)) or int(raw_pools) < 1:
        raise ConfigError(f"demos.n_pools: expected an integer >= 1 (independent demonstration pools), got {raw_pools!r}")
    cfg["demos"]["n_pools"] = int(raw_pools)
    pair = [int(i) for i in cfg["demos"]["table2_pair"]]
    if len(pair) != 2 or pair[0] == pair[1] or any(i < 0 or i >= pool for i in pair):
        raise ConfigError(f"demos.table2_pair: expected two distinct demo indices in 0..{pool - 1}, got {pair}")
    mt = cfg["grid"]["max_trials"]
    if mt is not None and (isinstance(mt, bool) or not isinstance(mt, (int, np.integer)) or int(mt) < 1):
        raise ConfigError(f"grid.max_trials: expected null (every trial) or an integer >= 1, got {mt!r}")
    for key in ("width_px", "height_px"):
        if int(cfg["camera"][key]) < 67:
            raise ConfigError(f"camera.{key}: expected >= 67 pixels (the smallest AlexNet input), got {cfg['camera'][key]}")
    if cfg["vision"]["features"] not in ("cnn", "oracle"):
        raise ConfigError(f"vision.features: expected 'cnn' or 'oracle', got {cfg['vision']['features']!r}")
    if cfg["vision"]["precision"] not in ("highest", "high", "default", "float32", "tensorfloat32", "bfloat16"):
        raise ConfigError(f"vision.precision: expected 'highest' or 'default', got {cfg['vision']['precision']!r}")
    if int(cfg["controller"]["max_iterations"]) < 1:
        raise ConfigError(f"controller.max_iterations: expected >= 1, got {cfg['controller']['max_iterations']}")
    if cfg["controller"]["combine"] not in ("mean", "median", "consensus"):
        raise ConfigError(f"controller.combine: expected 'mean', 'median' or 'consensus', got {cfg['controller']['combine']!r}")
    if not float(cfg["controller"]["consensus_m"]) > 0:
        raise ConfigError(f"controller.consensus_m: expected > 0 metres, got {cfg['controller']['consensus_m']}")
    search_config(cfg)  # raises ConfigError naming the bad search.* key
    _check_ranges(cfg)
    if cfg["vision"]["weights"]:  # a missing or unusable weights file is an input error, found before any work
        from atgjax.vision import WeightsError, resolve_weights

        try:
            resolve_weights(cfg["vision"]["weights"], cfg["vision"]["arch"], include_fc=False)
        except (WeightsError, FileNotFoundError) as exc:
            raise ConfigError(f"vision.weights: {' '.join(str(exc).split())}") from None
    if int(cfg["action"]["n_pairs"]) < 1:
        raise ConfigError(f"action.n_pairs: expected >= 1, got {cfg['action']['n_pairs']}")
    ppc = cfg["run"]["pools_per_call"]
    if ppc is not None and (isinstance(ppc, bool) or not isinstance(ppc, (int, np.integer)) or int(ppc) < 1):
        raise ConfigError(f"run.pools_per_call: expected null (all pools in one call) or an integer >= 1, got {ppc!r}")
    if int(cfg["run"]["chunk_trials"]) < 1:
        raise ConfigError(f"run.chunk_trials: expected >= 1, got {cfg['run']['chunk_trials']}")
    if not isinstance(cfg["output"]["videos"], bool):
        raise ConfigError(f"output.videos: expected true or false, got {cfg['output']['videos']!r}")
    return cfg


def search_config(cfg: dict[str, Any]):
    """The `atgjax.actions.search.SearchConfig` of a config's `search` section (None when disabled)."""
    from atgjax.actions.search import SearchConfig

    sc = dict(cfg["search"])
    if not isinstance(sc.get("enabled"), bool):
        raise ConfigError(f"search.enabled: expected true or false, got {sc.get('enabled')!r}")
    if not sc.pop("enabled"):
        return None
    try:
        return SearchConfig(**{k: (int(v) if k == "control_every" else float(v)) for k, v in sc.items()})
    except (TypeError, ValueError) as exc:
        raise ConfigError(" ".join(str(exc).split())) from None


def perception_config(cfg: dict[str, Any]):
    """The `atgjax.perception.PerceptionConfig` of a resolved config (camera, vision and clusters sections)."""
    from atgjax.perception.observe import PerceptionConfig

    cam, v, cl = cfg["camera"], cfg["vision"], cfg["clusters"]
    return PerceptionConfig(camera=cam["name"], width=int(cam["width_px"]), height=int(cam["height_px"]),
                            n_per_layer=tuple(int(n) for n in v["n_per_layer"]), arch=v["arch"],
                            max_clusters=int(cl["max_clusters"]), cluster_distance_m=float(cl["distance_m"]),
                            ransac_iters=int(cl["ransac_iters"]), ransac_threshold_m=float(cl["ransac_threshold_m"]),
                            dilate_px=int(cl["dilate_px"]), min_cluster_px=int(cl["min_cluster_px"]),
                            precision=str(v["precision"]), features=str(v["features"]))


def loop_config(cfg: dict[str, Any]):
    """The `atgjax.studies.pipeline.LoopConfig` of a resolved config (controller, metric and search sections)."""
    from atgjax.studies.pipeline import LoopConfig

    ct = cfg["controller"]
    return LoopConfig(max_iterations=int(ct["max_iterations"]), settle_steps=int(ct["settle_steps"]),
                      converged_m=float(ct["converged_m"]), gain=float(ct["gain"]), move_steps=int(ct["move_steps"]),
                      seat_rollouts=int(ct["seat_rollouts"]), seated_tol_m=float(cfg["metric"]["seated_tol_m"]),
                      combine=str(ct["combine"]), consensus_m=float(ct["consensus_m"]), search=search_config(cfg))


def _check_ranges(cfg: dict[str, Any]) -> None:
    """Ranges of the numeric keys the study uses as sizes, counts, tolerances and seeds (types are checked by the
    strict merge against the defaults)."""
    def need(ok: bool, key: str, expected: str) -> None:
        if not ok:
            section, name = key.split(".") if "." in key else (None, key)
            value = cfg[section][name] if section else cfg[name]
            raise ConfigError(f"{key}: expected {expected}, got {value!r}")

    need(0 <= cfg["seed"] < 2 ** 31, "seed", "an integer in [0, 2**31)")
    need(0 <= cfg["demos"]["seed"] < 2 ** 31 - cfg["demos"]["n_pools"], "demos.seed", "an integer in [0, 2**31)")
    g = cfg["grid"]
    for key in ("r_xy_m", "b_xy_m"):
        need(bool(g[key]) and all(len(p) == 2 for p in g[key]), f"grid.{key}", "a non-empty list of [x, y] pairs (m)")
    need(bool(g["r_theta_rad"]), "grid.r_theta_rad", "a non-empty list of angles (rad)")
    for key in ("width_px", "height_px"):
        need(cfg["camera"][key] <= 4096, f"camera.{key}", "at most 4096 pixels")
    need(0 < cfg["camera"]["fovy_deg"] < 180, "camera.fovy_deg", "an angle in (0, 180) degrees")
    n = cfg["vision"]["n_per_layer"]
    need(len(n) == 3 and min(n) >= 0 and n[0] > 0, "vision.n_per_layer", "[N5 > 0, N4 >= 0, N3 >= 0]")
    c = cfg["clusters"]
    need(1 <= c["max_clusters"] <= 64, "clusters.max_clusters", "an integer in 1..64")
    need(c["distance_m"] > 0, "clusters.distance_m", "> 0 metres")
    need(c["ransac_iters"] >= 1, "clusters.ransac_iters", ">= 1")
    need(c["ransac_threshold_m"] > 0, "clusters.ransac_threshold_m", "> 0 metres")
    need(c["dilate_px"] >= 0, "clusters.dilate_px", ">= 0 pixels")
    need(c["min_cluster_px"] >= 1, "clusters.min_cluster_px", ">= 1 pixels")
    need(cfg["action"]["stability_tol_m"] > 0, "action.stability_tol_m", "> 0 metres")
    k = cfg["controller"]
    need(k["converged_m"] > 0, "controller.converged_m", "> 0 metres")
    need(k["gain"] > 0, "controller.gain", "> 0")
    need(k["move_steps"] >= 1, "controller.move_steps", ">= 1 physics steps")
    need(k["seat_rollouts"] >= 1, "controller.seat_rollouts", ">= 1")
    need(k["settle_steps"] >= 0, "controller.settle_steps", ">= 0 physics steps")
    need(cfg["metric"]["seated_tol_m"] > 0, "metric.seated_tol_m", "> 0 metres")
    r = cfg["refine"]
    need(r["steps"] >= 0, "refine.steps", ">= 0")
    need(r["learning_rate"] > 0, "refine.learning_rate", "> 0")
    need(all(m >= 1 for m in r["n_demos"]), "refine.n_demos", "counts >= 1")
    ms = r["move_steps"]
    need(ms is None or (isinstance(ms, int) and not isinstance(ms, bool) and ms >= 1), "refine.move_steps",
         "null (controller.move_steps) or an integer >= 1")


def check_output_folder(cfg: dict[str, Any], out_dir) -> None:
    """Raise `atgjax.studies.results.ResultsError` (naming --overwrite) when a run of the resolved `cfg` into
    `out_dir` would replace finished results there (another config or code, a corrupt resume record, a CSV that
    fails its checksum, run.resume false); changes nothing. The CLI calls it before any work."""
    from atgjax.studies.results import check_resumable

    check_resumable(out_dir, config_fingerprint(cfg), resume=bool(cfg["run"]["resume"]))


def config_fingerprint(cfg: dict[str, Any]) -> dict[str, Any]:
    """The part of a resolved config that determines trial results (used to decide whether to resume).

    Progress display and chunking do not change results, so they are left out; the code's identity
    (`atgjax.utils.provenance.code_identity`: version and git commit) is put in, so a folder of results
    computed by other code starts over instead of being resumed.
    """
    from atgjax.utils.provenance import code_identity

    out = copy.deepcopy(cfg)
    out.pop("run", None)
    out.pop("output", None)  # videos are drawn from the results, they do not change them
    out["code"] = code_identity()
    return out
