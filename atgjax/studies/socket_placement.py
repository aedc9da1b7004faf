"""The socket-placement study (000 §IV-C, §IV-D): accuracy vs number of demonstrations and Table II.

    atgjax run configs/socket_placement.yaml --out results/socket_placement

Stages (a progress line each): set-up → per demonstration pool (`demos.n_pools`, seed `demos.seed + p`):
scripted demonstrations → ATGs for n = 1..5 (+ single from demo 2) → optional optax refinement on the
demonstrations → the sweep: per chunk of trials ONE jitted program over trials x (pools x variants) ATGs
(the agent loop per trial and ATG: observe → filter → plan → a_VV repeats → seating a_RP) → results.csv / summary.json / plots /
report.md. Finished trials are written after every chunk; a restart with the same config resumes
(`atgjax.studies.results`). With one pool (the default) the results are those of the single-pool study.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from atgjax.studies import grid as grid_mod
from atgjax.studies import results as res
from atgjax.studies.socket_config import (config_fingerprint, default_config, loop_config, perception_config,
                                          resolve_config)
from atgjax.utils.io import atomic_write_json
from atgjax.utils.provenance import git_sha

__all__ = ["default_config", "run_from_config", "run"]


def _log(msg: str, t0: float, enabled: bool = True) -> None:
    if enabled:
        print(f"[socket_placement {time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


def _versions() -> dict[str, str]:
    import flax
    import jax
    import mujoco

    return {"python": platform.python_version(), "jax": jax.__version__, "flax": flax.__version__,
            "mujoco": mujoco.__version__, "atgjax": __import__("atgjax").__version__}


def build_sim(cfg: dict[str, Any]):
    """The scene, weights and `SocketSim` of a resolved config. Returns (sim, weights identity)."""
    from atgjax.sim.scenes import build_model, name_id
    from atgjax.perception import perception_params
    from atgjax.studies.pipeline import SocketSim
    from atgjax.vision import resolve_weights

    model = build_model(cfg["scene"]["name"])
    cam = cfg["camera"]
    if cam.get("fovy_deg") is not None:  # a narrower view of the same fixed camera (documented in the config)
        model.cam_fovy[name_id(model, "camera", cam["name"])] = float(cam["fovy_deg"])
    params, identity = resolve_weights(cfg["vision"]["weights"], cfg["vision"]["arch"], include_fc=False)
    pcfg, lcfg = perception_config(cfg), loop_config(cfg)
    sim = SocketSim(model, perception_params(model, params), pcfg, lcfg, seed=int(cfg["seed"]))
    sim.approach_height_m = float(cfg["demos"]["approach_height_m"])
    return sim, identity


def _pad(rows: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([rows, np.repeat(rows[-1:], n - len(rows), axis=0)]) if len(rows) < n else rows


def _learn_pool(cfg, demos, demo_views, variants, head_geoms, log) -> tuple[dict, dict]:
    """Learn every variant's ATG policy from one pool's demonstrations.

    Returns:
      (variant key -> `VVPolicy` or None (no a_VV edge learned), variant key -> info dict for summary.json).
    """
    from atgjax.perception import features_on_geoms
    from atgjax.studies.socket_demos import learn_policy

    cap = 2 * int(cfg["demos"]["pool_size"])
    policies, atg_info = {}, {}
    for key, (_, idx) in variants.items():
        try:
            pol, sel, seat = learn_policy([demos[i] for i in idx], int(cfg["action"]["n_pairs"]), cap,
                                          float(cfg["action"]["stability_tol_m"]))
            on_head = features_on_geoms(sel.tool_uv[0], sel.valid, demo_views["geom_id"][0, idx[0]], head_geoms)
            policies[key] = pol
            atg_info[key] = {"demos": idx, "rule": sel.rule, "tool_ids": sel.tool_ids, "target_ids": sel.target_ids,
                             "offsets_m": sel.offsets, "valid": sel.valid, "variance_m2": sel.variance_m2,
                             "hand_distance_m": sel.hand_distance_m, "tool_uv": sel.tool_uv[0],
                             "on_socket_head": on_head,
                             "on_socket_head_fraction": float(on_head.sum() / max(sel.valid.sum(), 1)),
                             "seat_offset_m": seat, "learned": bool(sel.valid.any())}
        except ValueError as exc:  # the learner refused these demonstrations: the ATG has no a_VV edge
            policies[key] = None
            atg_info[key] = {"demos": idx, "learned": False, "error": str(exc)}
        log(f"ATG {key} from demos {idx}: {'ok' if atg_info[key]['learned'] else 'no a_VV learned'}")
    return policies, atg_info


def _sweep_calls(sim, pools, jobs, pools_per_call) -> list[tuple[list[int], Any]]:
    """Group the jobs (pool, variant key, csv variant, n) into sweep calls of `pools_per_call` pools each
    (None: every pool in one call). Every call gets the same ATG count (the widest group; narrower ones are
    padded with repeats of their last ATG, whose output columns are never read), so all calls share one
    compiled program. Returns [(job indices of the call's leading columns, AgentStatic)]."""
    n_pools = len(pools)
    g = n_pools if pools_per_call is None else min(int(pools_per_call), n_pools)
    groups = [[a for a, j in enumerate(jobs) if start <= j[0] < start + g] for start in range(0, n_pools, g)]
    width = max(len(js) for js in groups)
    learned = [pol for pool in pools for pol in pool["policies"].values() if pol is not None]
    if not learned:
        raise ValueError("demonstrations: no ATG of any pool has an a_VV edge")
    calls = []
    for js in groups:
        pols = [pools[jobs[a][0]]["policies"][jobs[a][1]] for a in js]
        if all(pol is None for pol in pols):  # no a_VV edge in this group: idle policies shaped like a learned one
            idle = learned[0].replace(valid=jnp.zeros_like(learned[0].valid),
                                      seat_offset=jnp.zeros_like(learned[0].seat_offset))
            pols = [idle] * len(pols)
        padded = pols + [pols[-1]] * (width - len(pols))
        calls.append((js, sim.agent_static(padded)))
    return calls


def run_from_config(config: dict[str, Any], out_dir) -> dict[str, Any]:
    """Run the study of `config` (merged over `default_config()`) into `out_dir`; returns the summary dict
    (with a one-line "headline")."""
    return run(resolve_config(config), Path(out_dir))


def run(cfg: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """The study of a resolved config into `out_dir`, stage by stage: set-up → per demonstration pool, record →
    learn (→ refine) → sweep → summarise → pictures and report. Returns the summary."""
    from atgjax.utils.jaxsetup import enable_compilation_cache

    import jax

    if not jax.config.jax_compilation_cache_dir:  # compiles dominate on small CPUs; a rerun reuses them
        enable_compilation_cache()
    t0 = time.perf_counter()
    verbose = bool(cfg["run"]["progress"])

    def log(msg: str) -> None:
        _log(msg, t0, verbose)

    timings: dict[str, float] = {}
    out_dir.mkdir(parents=True, exist_ok=True)
    store = res.TrialStore(out_dir, config_fingerprint(cfg), resume=bool(cfg["run"]["resume"]))
    log(f"set-up (resumed {store.resumed} finished trials)")
    sim, identity = build_sim(cfg)
    g = cfg["grid"]
    full_grid = grid_mod.paper_grid(g["r_xy_m"], g["r_theta_rad"], g["b_xy_m"])
    trials = grid_mod.select_trials(full_grid, g["max_trials"], seed=int(cfg["seed"]))
    timings["setup_s"] = time.perf_counter() - t0
    pools = [_pool(cfg, sim, p, timings, log) for p in range(int(cfg["demos"]["n_pools"]))]
    t = time.perf_counter()
    _sweep(cfg, sim, pools, full_grid, trials, store, log)
    timings["sweep_s"] = time.perf_counter() - t
    timings.update({f"stage_{k}": v for k, v in sim.timings.items()})
    summary = _summarise(cfg, pools, store, full_grid, trials, identity)
    summary["timings_s"] = {**timings, "total_s": time.perf_counter() - t0}
    _write_outputs(summary, pools, out_dir, sim, log)
    log(f"done: {summary['headline']}")
    return summary


def _variants(dc: dict[str, Any]) -> dict[str, tuple[str, list[int]]]:
    """The ATGs a pool learns: variant key -> (csv variant, demonstration indices)."""
    pair = [int(i) for i in dc["table2_pair"]]
    variants = {f"n{n}": (res.MAIN_VARIANT, list(range(n))) for n in dc["n_demos"]}
    variants["single_b"] = ("single_demo2", [pair[1]])
    if pair != [0, 1]:
        variants["single_a"] = ("single_demo1", [pair[0]])
        variants["distilled_ab"] = ("distilled_pair", pair)
    return variants


def _pool(cfg: dict[str, Any], sim, p: int, timings: dict[str, float], log) -> dict[str, Any]:
    """Demonstration pool p (never the test grid): its scripted demonstrations (seed demos.seed + p), the ATGs
    learned from them and, when enabled, their refined offsets."""
    from atgjax.sim.truth import socket_head_geom_ids
    from atgjax.studies.refine import refine_offsets
    from atgjax.studies.socket_demos import record_demonstrations

    dc, chunk = cfg["demos"], int(cfg["run"]["chunk_trials"])
    t = time.perf_counter()
    perts = grid_mod.sample_demo_perturbations(int(dc["pool_size"]), int(dc["seed"]) + p, dc["r_xy_radius_m"],
                                               dc["r_theta_range_rad"], dc["b_xy_radius_m"])
    log(f"pool {p}/{dc['n_pools']}: recording {len(perts)} scripted demonstrations")
    demos, views = record_demonstrations(sim, perts, max(chunk, len(perts)), float(dc["approach_height_m"]),
                                         float(dc["press_m"]))
    timings["demonstrations_s"] = timings.get("demonstrations_s", 0.0) + time.perf_counter() - t
    variants = _variants(dc)
    policies, atg_info = _learn_pool(cfg, demos, views, variants, socket_head_geom_ids(sim.model),
                                     lambda msg: log(f"pool {p}: {msg}"))
    if cfg["refine"]["enabled"]:
        t = time.perf_counter()
        rc = cfg["refine"]
        # each demonstration's own start world (never the test grid), as recorded: same batch, same compile
        demo_worlds = sim.make(_pad(perts, max(chunk, len(perts))))
        for n in rc["n_demos"]:
            base = policies.get(f"n{n}")
            if base is None:
                continue
            pol, info = refine_offsets(base, demos[:n], int(rc["steps"]), float(rc["learning_rate"]), sim,
                                       demo_worlds, rc["move_steps"])
            policies[f"refined_n{n}"] = pol
            variants[f"refined_n{n}"] = ("refined", list(range(n)))
            atg_info[f"refined_n{n}"] = {"demos": list(range(n)), "learned": True, **info}
        timings["refine_s"] = timings.get("refine_s", 0.0) + time.perf_counter() - t
    return {"perturbations": perts, "views": views, "variants": variants, "policies": policies, "atg_info": atg_info}


def _sweep(cfg: dict[str, Any], sim, pools, full_grid, trials, store, log) -> None:
    """Every trial under every pool's ATGs: one jitted program per chunk of trials (the agent loop for every trial
    and ATG, vmapped over trials and the ATGs of every pool, the trial axis sharded over devices). Finished chunks
    are stored after each chunk (resume); trials already in the store are not rerun."""
    chunk, n_pools = int(cfg["run"]["chunk_trials"]), len(pools)
    jobs = [(p, key, csv_v, len(idx)) for p, pool in enumerate(pools) for key, (csv_v, idx) in pool["variants"].items()]
    calls = _sweep_calls(sim, pools, jobs, cfg["run"]["pools_per_call"])
    done_trials = 0
    for ci in range(-(-len(trials) // chunk)):
        sel_trials = trials[ci * chunk:(ci + 1) * chunk]
        m = len(sel_trials)  # padded trials (rows >= m) are dropped below
        new_rows: dict[str, list[dict[str, Any]]] = {}
        worlds = None
        for call_jobs, static in calls:
            todo = [(col, a) for col, a in enumerate(call_jobs)
                    if not store.done(jobs[a][2], jobs[a][3], sel_trials, pool=jobs[a][0]).all()]
            if not todo:
                continue
            worlds = sim.make(_pad(full_grid[sel_trials], chunk)) if worlds is None else worlds
            out = sim.agent_sweep(worlds, static, chunk)  # (chunk, ATGs of this call, padded columns never read)
            for col, a in todo:
                p, _, csv_v, n = jobs[a]
                search = {k: out[k][:m, col] for k in ("search_needed", "search_found") if k in out}
                new_rows.setdefault(csv_v, []).extend(res.trial_rows(
                    n, sel_trials, full_grid[sel_trials], out["socket_error_m"][:m, col], out["success"][:m, col],
                    out["iterations"][:m, col], pool=p, seated_error_m=out["seated_error_m"][:m, col], **search))
        for csv_v, rows in new_rows.items():
            store.add(csv_v, rows)
        done_trials += len(sel_trials)
        log(f"sweep: {done_trials}/{len(trials)} trials x {len(jobs)} ATGs ({n_pools} pool{'s' if n_pools > 1 else ''})")


def _summarise(cfg: dict[str, Any], pools, store, full_grid, trials, identity) -> dict[str, Any]:
    """summary.json's content from the stored trials and the pools' ATGs (Fig. 11 per n, Table II, goals)."""
    from atgjax.studies import report

    dc, g = cfg["demos"], cfg["grid"]
    n_pools = len(pools)
    pair = [int(i) for i in dc["table2_pair"]]
    atg_info = pools[0]["atg_info"]
    main = res.summarize_errors(store.get(res.MAIN_VARIANT))
    for n, s in main.items():
        fracs = [pool["atg_info"].get(f"n{n}", {}).get("on_socket_head_fraction") for pool in pools]
        known = [f for f in fracs if f is not None]
        # one pool: that pool's ATG; several: the mean over the pools whose ATG was learned (and the list)
        s["tool_features_on_head_fraction"] = fracs[0] if n_pools == 1 else (float(np.mean(known)) if known else None)
        if n_pools > 1:
            s["per_pool_tool_features_on_head_fraction"] = fracs
        rows_n = [r for r in store.get(res.MAIN_VARIANT) if r["n_demos"] == n]
        # The a_VV edge ran at least once (tool and target found, some pair's features re-found).
        s["a_vv_executed_fraction"] = float(np.mean([r["iterations"] > 0 for r in rows_n])) if rows_n else None
    refined = res.summarize_errors(store.get("refined")) if store.get("refined") else {}
    single_b = res.summarize_errors(store.get("single_demo2")).get(1)

    def rate(s):
        return None if not s else {"successes": s["successes"], "trials": s["n_trials"], "rate": s["success_rate"]}

    table2 = {"distilled": rate(main.get(2)) if pair == [0, 1] else rate(res.summarize_errors(store.get("distilled_pair")).get(2)),
              "single_1": rate(main.get(1)) if pair == [0, 1] else rate(res.summarize_errors(store.get("single_demo1")).get(1)),
              "single_2": rate(single_b)}
    ns = sorted(main)
    headline = ("socket placement: mean error " + ", ".join(f"n={n}: {main[n]['mean_error_m'] * 1000:.1f} mm" for n in ns)
                + "; seated " + ", ".join(f"n={n}: {main[n]['successes']}/{main[n]['n_trials']}" for n in ns))
    if n_pools > 1:
        headline += f" (over {n_pools} demonstration pools)"
    return {
        "headline": headline,
        "n_trials": int(len(trials)),
        "grid_is_paper": bool(g["max_trials"] is None and full_grid.shape == grid_mod.paper_grid().shape
                              and np.allclose(full_grid, grid_mod.paper_grid())),
        "metric": ("socket_error_m: |socket tip - (bolt top + demonstrated approach height on the bolt axis)| after "
                   "the closed-loop a_VV, before seating (Fig. 11); success (mated): seated at the end, after the "
                   "a_RP drop and its structural search (tip within seated_tol_m of its seated pose, simulator truth)"),
        "success_threshold_m": float(cfg["metric"]["seated_tol_m"]),
        "success_threshold_source": "scene radial clearance 1.0 mm + 1.0 mm contact/weld compliance",
        "n_pools": n_pools,
        "pool_seeds": [int(dc["seed"]) + p for p in range(n_pools)],
        "per_n_demos": main, "refined_per_n_demos": refined, "single_demo2": single_b, "table2": table2,
        "table2_aggregation": (f"successes and trials summed over the {n_pools} demonstration pools "
                               f"({len(trials)} trials per ATG and pool)" if n_pools > 1 else "one demonstration pool"),
        "fig11_shape": report.curve_shape(main), "goals": report.goal_checks(main, table2), "atgs": atg_info,
        "refine": {"note": _refine_note(main, refined, atg_info)
                   + (f" (errors over all {n_pools} pools; demo losses of pool 0)" if n_pools > 1 else "")
                   + REFINE_EXPLANATION,
                   "loss_curves_m2": {k: v.get("loss_curve_m2") for k, v in atg_info.items() if k.startswith("refined")}}
        if refined else {},
        "resumed_trials": int(store.resumed),
        "config": cfg, "versions": _versions(), "git_sha": git_sha(), "weights": identity,
        "demonstration_perturbations": pools[0]["perturbations"],
        **({"demonstration_perturbations_by_pool": [pool["perturbations"] for pool in pools],
            "atgs_by_pool": [pool["atg_info"] for pool in pools]} if n_pools > 1 else {}),
        "simplifications": SIMPLIFICATIONS,
    }


def _write_outputs(summary: dict[str, Any], pools, out_dir: Path, sim=None, log=None) -> None:
    """The accuracy plot (error bars across pools), pool 0's selected tool features, the trial videos (when
    output.videos and a `sim` is given), summary.json and report.md."""
    from atgjax.studies import plots, report

    curves = {"ATG": summary["per_n_demos"]}
    if summary["refined_per_n_demos"]:
        curves["ATG + refined offsets"] = summary["refined_per_n_demos"]
    plots.plot_accuracy_vs_demos(curves, out_dir / "accuracy_vs_demos.png")
    atg_info, demo_views = pools[0]["atg_info"], pools[0]["views"]
    panels = []
    for n in (1, 2, 5):
        info = atg_info.get(f"n{n}")
        if info and info.get("learned"):
            panels.append({"title": f"n = {n} ({info['rule']})", "rgb": demo_views["rgb"][0, 0],
                           "uv": info["tool_uv"], "valid": info["valid"]})
    if panels:
        plots.plot_selected_features(panels, out_dir / "features.png")
    # relative to out_dir: report.md shows them in any Markdown viewer
    summary["pictures"] = {"accuracy": "accuracy_vs_demos.png", "features": "features.png" if panels else None}
    if sim is not None and summary["config"]["output"]["videos"]:  # after the results: atgjax.studies.videos
        from atgjax.studies.videos import write_study_videos

        summary["videos"] = write_study_videos(summary, pools, sim, out_dir, log)
        summary["timings_s"]["videos_s"] = summary["videos"]["seconds"]
    atomic_write_json(out_dir / "summary.json", summary)
    report.write_report(summary, out_dir / "report.md")


REFINE_EXPLANATION = (
    ". Method (atgjax.studies.refine): the loss runs the first a_VV move through MJX physics from each "
    "demonstration's own start world (perception held at the recorded observation; contacts off in the "
    "differentiated free-space move, compared with the study's move as free_space_check_m) against the "
    "demonstrated relation (socket tip approach_height_m above the bolt top), differentiated with forward-mode "
    "Jacobians through the MJX steps, Adam via optax. The offsets act only through their mean over pairs (one "
    "common shift of the goals), so refinement can remove the demonstrations' mean tip error, not their scatter "
    "about it; compare the errors above to judge whether it helped.")


SIMPLIFICATIONS = [
    "The arm is a floating hand translated by its slide position actuators (orientation kept); the grasp is a weld.",
    "The a_VV goal uses the learned (tool, target) feature pairs; the hand translation minimising phi_V is solved "
    "in closed form for features moving rigidly with the hand, then executed by MuJoCo/MJX physics.",
    "The ATG (tool, target, interaction aspects, the paired a_VV edges, the a_RP seating edge) is built by "
    "atgjax.learn.build_atg; its a_VV edge is selected on the host by atgjax.graph.shortest_path. Each trial runs "
    "on the agent loop (atgjax.agent): at every step it observes, updates a Bayes filter "
    "per cluster over the task's aspect nodes (tool, target, interaction, seated; the memory holds the "
    "demonstrations' tool and target aspects, the interaction and seated nodes are reached by the filter's "
    "prediction with the executed action), takes the joint MAP with distinct nodes for the two clusters, and "
    "plans with atgjax.graph.planner.plan_from_maps (the a_VV is usable only while both its tool and target "
    "nodes are observed); the background nodes of the built ATG are not in the task (no aspect of theirs is "
    "memorised).",
    "Features are conv5-only (8 per cluster) because the untrained embedded weights give conv4/conv3 tuple ids "
    "that do not repeat across scenes; a distilled a_VV keeps only pairs whose tuples are seen in every "
    "demonstration, so more demonstrations can leave fewer pairs.",
    "The seating a_RP's structural search (atgjax.actions.search) is a spiral with a force-controlled descent and a "
    "sideways seating check, reading the wrist force sensor and the hand's slides (when enabled in the config); "
    "success is the simulator's truth, the robot's own verdict is reported beside it.",
    "The embedded AlexNet weights are an untrained seeded initialisation unless a weights file is given.",
]


def _refine_note(main, refined, atg_info) -> str:
    parts = []
    for n, s in sorted(refined.items()):
        base = main.get(n)
        info = atg_info.get(f"refined_n{n}", {})
        if base:
            parts.append(f"n={n}: mean error {base['mean_error_m'] * 1000:.1f} → {s['mean_error_m'] * 1000:.1f} mm "
                         f"(demo loss {info.get('loss_before_m2', float('nan')):.2e} → "
                         f"{info.get('loss_after_m2', float('nan')):.2e} m², max offset change "
                         f"{info.get('offset_change_m', float('nan')) * 1000:.2f} mm; demos' mean tip error "
                         f"{info.get('mean_error_before_m', float('nan')) * 1e6:.1f} → "
                         f"{info.get('mean_error_after_m', float('nan')) * 1e6:.1f} µm)")
    return "; ".join(parts)
