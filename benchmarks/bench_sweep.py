"""Benchmark `sweep`: the socket-placement sweep (125 trials × ATGs from 1..5 demonstrations) as one jitted,
vmapped, sharded program vs the same per-trial program called trial by trial, on the same device.

    atgjax bench sweep [--quick] [--json benchmarks/results/sweep-<device>-<date>.json]

Both sides run `atgjax.studies.pipeline.episode` (observe → every ATG's a_VV loop → seat) on the same worlds
and policies; ours is `SocketSim.sweep` (vmap over trials and ATGs, `sharded_map` over devices), the
reference `run_sequential` (one trial per jitted call). Compile is reported separately (first call). The
sequential side times `n_sequential` trials and scales the median per-trial time to the full trial count
(stated in the row). Demonstration recording and ATG learning are set-up, not timed.
Quick mode: a toy size (2 trials, ATGs from 1 and 2 demonstrations, 67-px images).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks import _common

TOY = {"grid": {"max_trials": 2}, "demos": {"pool_size": 2, "n_demos": [1, 2]},
       "camera": {"width_px": 67, "height_px": 67}, "controller": {"max_iterations": 1},
       "refine": {"enabled": False}, "run": {"chunk_trials": 2, "progress": False}}


def _setup(overrides):
    from atgjax.studies import grid as grid_mod
    from atgjax.studies.socket_config import resolve_config
    from atgjax.studies.socket_demos import learn_policy, record_demonstrations
    from atgjax.studies.socket_placement import build_sim

    cfg = resolve_config(overrides)
    sim, _ = build_sim(cfg)
    dc = cfg["demos"]
    perts = grid_mod.sample_demo_perturbations(int(dc["pool_size"]), int(dc["seed"]), dc["r_xy_radius_m"],
                                               dc["r_theta_range_rad"], dc["b_xy_radius_m"])
    chunk = int(cfg["run"]["chunk_trials"])
    demos, _ = record_demonstrations(sim, perts, max(chunk, len(perts)), float(dc["approach_height_m"]),
                                     float(dc["press_m"]))
    policies = []
    for n in dc["n_demos"]:
        try:
            policies.append(learn_policy(demos[:n], int(cfg["action"]["n_pairs"]), 2 * int(dc["pool_size"]),
                                         float(cfg["action"]["stability_tol_m"]))[0])
        except ValueError:
            policies.append(None)
    g = cfg["grid"]
    full = grid_mod.paper_grid(g["r_xy_m"], g["r_theta_rad"], g["b_xy_m"])
    trials = grid_mod.select_trials(full, g["max_trials"], seed=int(cfg["seed"]))
    return cfg, sim, sim.episode_static(policies), full[trials]


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax

    from atgjax.studies.pipeline import run_sequential
    from atgjax.utils.jaxsetup import enable_compilation_cache

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
    t = time.perf_counter()
    cfg, sim, static, rows = _setup(TOY if quick else {"refine": {"enabled": False}})
    setup_s = time.perf_counter() - t
    worlds = sim.make(rows)
    n, a = len(rows), int(static.policies.valid.shape[0])
    ec = sim.episode_config()

    ours = _common.time_fn(lambda: _common.block(sim.sweep(worlds, static)), repeats=1 if quick else 2)
    n_seq = n if quick else 16
    sub = jax.tree_util.tree_map(lambda x: x[:n_seq], worlds)
    t = time.perf_counter()
    run_sequential(jax.tree_util.tree_map(lambda x: x[:1], worlds), static, ec)  # compile + one trial
    seq_first = time.perf_counter() - t
    per_trial = []
    for i in range(n_seq):
        one = jax.tree_util.tree_map(lambda x: x[i:i + 1], sub)
        t = time.perf_counter()
        run_sequential(one, static, ec)
        per_trial.append(time.perf_counter() - t)
    med = statistics.median(per_trial)
    ref = {"median_s": med * n, "first_s": seq_first}
    # Agreement: the batched program and the sequential one give the same trial results.
    batched = sim.sweep(jax.tree_util.tree_map(lambda x: x[:2], worlds), static)
    seq = run_sequential(jax.tree_util.tree_map(lambda x: x[:2], worlds), static, ec)
    max_diff = float(np.max(np.abs(batched["socket_error_m"] - seq["socket_error_m"])))
    row = _common.case(
        f"sweep {n} trials x {a} ATGs", f"{n}x{a}", ours, "sequential (one trial per call)", ref,
        image_px=int(cfg["camera"]["width_px"]), max_iterations=int(cfg["controller"]["max_iterations"]),
        devices=len(jax.devices()), sequential_trials_timed=n_seq,
        sequential_per_trial_s=med, sequential_compile_s=max(0.0, seq_first - med),
        reference_note=f"median of {n_seq} single-trial calls x {n} trials",
        max_abs_error_diff_m=max_diff, setup_s=setup_s)
    return _common.report("sweep", [row], json_out)


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    main(args.quick, args.json)
