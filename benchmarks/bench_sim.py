"""Benchmark: socket-placement physics, MJX (jitted rollout, vmap over worlds) vs C MuJoCo on the host.

    atgjax bench sim [--quick] [--json benchmarks/results/sim-<device>-<date>.json]

Each world is one perturbation of the paper grid (weld in-hand pose, bolt offset); the hand is driven open-loop
down onto the plate so socket-bolt contacts happen. Ours: `atgjax.sim.rollout` (lax.scan over steps, vmap over
worlds). References in the same run: C MuJoCo stepping the same worlds one after another on one thread
(`mujoco.mj_step` loop), and `mujoco.rollout.rollout` on all host cores (one MjModel per world: the weld relpose
differs). Times are for the whole rollout; the rows also give ms per step and steps/s (worlds × steps / time).
`--quick`: 8 worlds x 20 steps, few repeats (CPU, under a minute). Full: 125 and 625 worlds x 100 steps.
"""

from __future__ import annotations

import copy
import os

import numpy as np

from benchmarks._common import block, case, report, time_fn


def _worlds(model, mjx_model, n_worlds):
    from atgjax import sim

    grid = sim.paper_grid()
    idx = np.arange(n_worlds) % 125
    pert = sim.Perturbation.create(np.asarray(grid.r_xy)[idx], np.asarray(grid.r_theta)[idx], np.asarray(grid.b_xy)[idx])
    return sim.make_worlds(model, pert, mjx_model=mjx_model)


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import jax
    import mujoco
    from mujoco import mjx
    from mujoco import rollout as mj_rollout

    from atgjax import sim

    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    sizes = (8,) if quick else (125, 625)
    n_steps = 20 if quick else 100
    repeats = 3 if quick else 5
    nthread = os.cpu_count() or 1
    cases = []
    for n_worlds in sizes:
        worlds = _worlds(model, mjx_model, n_worlds)
        ctrl = np.zeros((n_worlds, model.nu), np.float32)
        ctrl[:, 2] = -0.12  # lower the right hand (the socket lands on the bolt / plate)
        ours = time_fn(lambda: block(sim.rollout(mjx_model, worlds, n_steps, ctrl=ctrl)[0].data.qpos), repeats=repeats)

        models, datas, states = [], [], []
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        for i in range(n_worlds):
            m, d = sim.to_mujoco_data(model, worlds, i)
            models.append(m)
            datas.append(d)
            st = np.empty(mujoco.mj_stateSize(m, spec))
            mujoco.mj_getState(m, d, st, spec)
            states.append(st)
        states = np.array(states)

        def sequential():
            for m, d, st in zip(models, datas, states):
                mujoco.mj_setState(m, d, st, spec)
                d.ctrl[:] = ctrl[0]
                for _ in range(n_steps):
                    mujoco.mj_step(m, d)

        ref_seq = time_fn(sequential, repeats=max(1, repeats // 2))
        thread_datas = [copy.copy(datas[0]) for _ in range(nthread)]
        controls = np.repeat(ctrl[:, None, :].astype(np.float64), n_steps, axis=1)

        def pooled():
            mj_rollout.rollout(models, thread_datas, states, controls, nstep=n_steps)

        ref_pool = time_fn(pooled, repeats=repeats)
        steps = n_worlds * n_steps
        extra = dict(n_steps=n_steps, ms_per_step=1e3 * ours["median_s"] / n_steps,
                     steps_per_s=steps / ours["median_s"])
        cases.append(case("socket_placement rollout", n_worlds, ours, "C MuJoCo sequential (1 thread)", ref_seq,
                          ref_steps_per_s=steps / ref_seq["median_s"], **extra))
        cases.append(case("socket_placement rollout", n_worlds, ours, f"mujoco.rollout ({nthread} threads)", ref_pool,
                          ref_steps_per_s=steps / ref_pool["median_s"], **extra))
    return report("sim", cases, json_out, timestep_s=float(model.opt.timestep), host_threads=nthread)


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
