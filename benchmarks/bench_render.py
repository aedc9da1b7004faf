"""Benchmark: JAX ray-cast renderer (`atgjax.sim.render_batch`, RGB + depth + geom/body ids) vs mujoco.Renderer.

    atgjax bench render [--quick] [--json benchmarks/results/render-<device>-<date>.json]

The socket-placement scene from the head camera at 227 x 227 for a batch of worlds (paper-grid perturbations).
Reference in the same run: `mujoco.Renderer` (OpenGL via MUJOCO_GL=egl) rendering the same worlds one after
another, RGB + depth (two passes, as a user needs both). Rows give frames/s = worlds / time.
`--quick`: 4 worlds (CPU, under a minute). Full: 125 worlds.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from benchmarks._common import block, case, report, time_fn  # noqa: E402


def main(quick: bool = False, json_out: str | None = None) -> dict:
    import mujoco
    import numpy as np
    from mujoco import mjx

    from atgjax import sim

    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    shading = sim.shading_from_model(model)
    size = 227
    n_worlds = 4 if quick else 125
    grid = sim.paper_grid()
    idx = np.arange(n_worlds) % 125
    pert = sim.Perturbation.create(np.asarray(grid.r_xy)[idx], np.asarray(grid.r_theta)[idx], np.asarray(grid.b_xy)[idx])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    chunk = None if not quick else 8192
    ours = time_fn(lambda: block(sim.render_batch(mjx_model, worlds.data, sim.HEAD_CAMERA, size, size, shading, chunk)),
                   repeats=3 if quick else 10)
    ref = None
    try:
        pairs = [sim.to_mujoco_data(model, worlds, i) for i in range(n_worlds)]
        renderer = mujoco.Renderer(model, size, size)

        def reference():
            for m, d in pairs:
                renderer.update_scene(d, camera=sim.HEAD_CAMERA)
                renderer.render()
                renderer.enable_depth_rendering()
                renderer.update_scene(d, camera=sim.HEAD_CAMERA)
                renderer.render()
                renderer.disable_depth_rendering()

        ref = time_fn(reference, repeats=3)
    except Exception as err:  # noqa: BLE001 - no OpenGL context: report ours only
        print(f"[render] mujoco.Renderer unavailable: {err}")
    row = case("ray-cast RGB-D+seg 227x227", n_worlds, ours, "mujoco.Renderer RGB+depth (sequential)", ref,
               frames_per_s=n_worlds / ours["median_s"],
               ref_frames_per_s=None if ref is None else n_worlds / ref["median_s"])
    return report("render", [row], json_out, ngeom=int(model.ngeom))


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
