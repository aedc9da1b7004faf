"""Benchmark `sweep`: the socket-placement sweep (125 trials × ATGs from 1..5 demonstrations) as one jitted,
vmapped, sharded program vs the same per-trial program called trial by trial, on the same device.

    atgjax bench sweep [--quick] [--json benchmarks/results/sweep-<device>-<date>.json]

Both sides run the study's trial on the agent loop (`atgjax.studies.pipeline.agent_trials`: per step observe →
Bayes filter → `plan_from_maps` → a_VV / a_RP → MJX physics, every ATG) on the same worlds and ATGs; ours is
`SocketSim.agent_sweep` (every trial and ATG in one program, `sharded_map` over devices), the reference the same
function jitted for one trial and called trial by trial on the CPU. Compile is reported separately (first call). The
sequential side times `n_sequential` trials and scales the median per-trial time to the full trial count
(stated in the row). Demonstration recording and ATG learning are set-up, not timed.
Quick mode: a toy size (2 trials, ATGs from 1 and 2 demonstrations, 67-px images).

Environment: `ATGJAX_BENCH_POOLS=S` (default 1) learns the ATGs from S independent demonstration pools (pool p
seeded `demos.seed + p`, as the study's `demos.n_pools`) and stacks all of them into the one sweep: trials x
(S x demonstration counts) episodes per call (S x 625 for the full grid), for the multi-GPU scaling run. The row
reports `pools`, `trials`, `atgs`, `episodes` and `trials_per_s` (trial episodes per second).
`ATGJAX_BENCH_SEQ_TRIALS=K` (default 6, quick: every trial) sets how many trials the CPU baseline times.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from benchmarks import _common

TOY = {"grid": {"max_trials": 2}, "demos": {"pool_size": 2, "n_demos": [1, 2]},
       "camera": {"width_px": 67, "height_px": 67}, "controller": {"max_iterations": 1},
       "refine": {"enabled": False}, "run": {"chunk_trials": 2, "progress": False}}


def _pools() -> int:
    raw = os.environ.get("ATGJAX_BENCH_POOLS", "1")
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"ATGJAX_BENCH_POOLS: expected an integer >= 1, got {raw!r}")
    return n


def _setup(overrides, n_pools: int = 1):
    from atgjax.studies import grid as grid_mod
    from atgjax.studies.socket_config import resolve_config
    from atgjax.studies.socket_demos import learn_policy, record_demonstrations
    from atgjax.studies.socket_placement import build_sim

    cfg = resolve_config(overrides)
    sim, _ = build_sim(cfg)
    dc = cfg["demos"]
    chunk = int(cfg["run"]["chunk_trials"])
    policies = []  # pool-major: pool 0's ATGs for every n, then pool 1's, ...
    for p in range(n_pools):
        perts = grid_mod.sample_demo_perturbations(int(dc["pool_size"]), int(dc["seed"]) + p, dc["r_xy_radius_m"],
                                                   dc["r_theta_range_rad"], dc["b_xy_radius_m"])
        demos, _ = record_demonstrations(sim, perts, max(chunk, len(perts)), float(dc["approach_height_m"]),
                                         float(dc["press_m"]))
        for n in dc["n_demos"]:
            try:
                policies.append(learn_policy(demos[:n], int(cfg["action"]["n_pairs"]), 2 * int(dc["pool_size"]),
                                             float(cfg["action"]["stability_tol_m"]))[0])
            except ValueError:
                policies.append(None)
    g = cfg["grid"]
    full = grid_mod.paper_grid(g["r_xy_m"], g["r_theta_rad"], g["b_xy_m"])
    trials = grid_mod.select_trials(full, g["max_trials"], seed=int(cfg["seed"]))
    return cfg, sim, sim.agent_static(policies), full[trials]


def _stage(msg, t0):
    print(f"[sweep] {time.perf_counter() - t0:7.1f} s  {msg}", flush=True)


def _sequential(sim):
    """The per-trial reference: `agent_trials` for one world, jitted once, called trial by trial (`device`: where
    the world and the ATGs are put; the program follows its arguments)."""
    import jax

    from atgjax.studies.pipeline import agent_trials_fn

    fn = jax.jit(agent_trials_fn(sim.agent_episode()))

    def run(worlds, static, device):
        static = jax.device_put(static, device)
        outs = []
        for i in range(worlds.n_worlds):
            w = jax.device_put(jax.tree_util.tree_map(lambda x: x[i:i + 1], worlds), device)
            outs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[0], jax.block_until_ready(fn(w, static))))
        return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *outs)

    return run


def _physics_only(sim, worlds, n_atgs: int, lc):
    """The sweep's physics alone: the same B x A worlds rolled for as many steps as one trial's moves, seating and
    search take (one program)."""
    import jax
    import jax.numpy as jnp

    from atgjax.sim.rollout import rollout

    rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_atgs, axis=0), worlds)
    n_steps = (int(lc.max_iterations) + int(lc.seat_rollouts)) * int(lc.move_steps) + int(lc.search_steps())
    fn = jax.jit(lambda w: rollout(sim.mjx_model, w, n_steps, record_every=n_steps)[0].data.qpos)
    return (lambda: _common.block(fn(rep))), n_steps, rep.n_worlds


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax

    from atgjax.utils.jaxsetup import enable_compilation_cache

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
    _common.log_slow_compiles()
    t0 = time.perf_counter()
    n_pools = _pools()
    cfg, sim, static, rows = _setup(TOY if quick else {"refine": {"enabled": False}}, n_pools)
    setup_s = time.perf_counter() - t0
    _stage(f"set-up ({n_pools} demonstration pool(s) recorded, ATGs learned) {setup_s:.1f} s", t0)
    worlds = sim.make(rows)
    n, a = len(rows), int(jax.tree_util.tree_leaves(static.tasks)[0].shape[0])
    run_sequential = _sequential(sim)

    box = {}

    def run_ours():
        box["out"] = _common.block(sim.agent_sweep(worlds, static))

    ours = _common.time_fn(run_ours, repeats=1 if quick else 3)
    _stage(f"agent sweep: first call {ours['first_s']:.1f} s, warm {ours['median_s']:.3f} s", t0)

    # Physics share of the sweep: the same worlds and step count, physics alone.
    phys_fn, n_steps, n_phys = _physics_only(sim, worlds, a, sim.lcfg)
    phys = _common.time_fn(phys_fn, repeats=1 if quick else 3)
    share = phys["median_s"] / ours["median_s"]
    _stage(f"physics alone ({n_phys} worlds x {n_steps} steps): warm {phys['median_s']:.3f} s = {100 * share:.1f} % "
           "of the sweep", t0)

    # The reference: the same episode trial by trial on the CPU (one trial per jitted call).
    cpu = jax.devices("cpu")[0]
    n_seq = min(n, int(os.environ.get("ATGJAX_BENCH_SEQ_TRIALS", n if quick else 6)))
    sub = jax.tree_util.tree_map(lambda x: x[:n_seq], worlds)
    t = time.perf_counter()
    run_sequential(jax.tree_util.tree_map(lambda x: x[:1], worlds), static, cpu)  # compile + one trial
    seq_first = time.perf_counter() - t
    _stage(f"CPU trial-by-trial: first call {seq_first:.1f} s", t0)
    per_trial, seq_errs = [], []
    for i in range(n_seq):
        one = jax.tree_util.tree_map(lambda x: x[i:i + 1], sub)
        t = time.perf_counter()
        seq_one = run_sequential(one, static, cpu)
        per_trial.append(time.perf_counter() - t)
        seq_errs.append(seq_one["socket_error_m"][0])
    med = statistics.median(per_trial)
    _stage(f"CPU trial-by-trial: {med:.2f} s per trial (median of {n_seq})", t0)
    ref = {"median_s": med * n, "first_s": seq_first}
    # Agreement: the batched program (this device) and the sequential one (CPU) on the timed trials.
    diff = np.abs(box["out"]["socket_error_m"][:n_seq] - np.stack(seq_errs))
    max_diff = float(np.max(diff))
    _stage(f"agreement with the CPU on {n_seq} trials x {a} ATGs: max |diff| {max_diff * 1e3:.3f} mm, "
           f"{int(np.sum(diff > 1e-4))} of {diff.size} differ by > 0.1 mm", t0)
    pools_s = f" ({n_pools} pools)" if n_pools > 1 else ""
    row = _common.case(
        f"sweep {n} trials x {a} ATGs{pools_s}", f"{n}x{a}", ours, "same episode trial by trial on the CPU", ref,
        image_px=int(cfg["camera"]["width_px"]), max_iterations=int(cfg["controller"]["max_iterations"]),
        devices=len(jax.devices()), device_kind=_common.device_name(), cpu_cores=os.cpu_count(),
        sequential_trials_timed=n_seq, sequential_per_trial_s=med, sequential_compile_s=max(0.0, seq_first - med),
        reference_note=f"median of {n_seq} single-trial calls on the CPU x {n} trials",
        max_abs_error_diff_m=max_diff, n_differ_over_0p1mm=int(np.sum(diff > 1e-4)), n_compared=int(diff.size),
        precision=sim.pcfg.precision, setup_s=setup_s, trials_per_s=n * a / ours["median_s"],
        pools=n_pools, trials=n, atgs=a, atgs_per_pool=a // n_pools, episodes=n * a,
        grid_trials_per_s=n / ours["median_s"])
    prow = _common.case(
        f"physics alone, {n_phys} worlds x {n_steps} steps", n_phys, phys, "the agent sweep (all stages)",
        {"median_s": ours["median_s"]}, physics_share_of_sweep=share, steps_per_s=n_phys * n_steps / phys["median_s"],
        ms_per_step=1e3 * phys["median_s"] / n_steps)
    return _common.report("sweep", [row, prow], json_out, physics_share_of_sweep=share, pools=n_pools,
                          episodes=n * a, trials_per_s=n * a / ours["median_s"])


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    main(args.quick, args.json)
