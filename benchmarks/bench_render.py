"""Benchmark: JAX ray-cast renderer (`atgjax.sim.render_batch`, RGB + depth + geom/body ids) vs mujoco.Renderer.

    atgjax bench render [--quick] [--json benchmarks/results/render-<device>-<date>.json]

The socket-placement scene from the head camera at 227 x 227 for a batch of worlds (paper-grid perturbations).
Variants side by side (same worlds, same run): method "mjx" (one `mjx.ray` per pixel: the caster for meshes),
"scan" (the default whole-image caster) and "scan" depth + segmentation only (rgb=False). Reference in the same run:
`mujoco.Renderer` (OpenGL via MUJOCO_GL=egl) rendering the same worlds one after another, RGB + depth (two passes,
as a user needs both). Rows give frames/s = worlds / time. `--quick`: 4 worlds (CPU). Full: 125 worlds.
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
    from atgjax.sim.raycast import renderable_geoms
    from atgjax.utils.io import atomic_write_json
    from atgjax.sim.render import VISIBLE_GROUPS, visible_geoms

    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    shading = sim.shading_from_model(model)
    size = 227
    n_worlds = 4 if quick else 125
    grid = sim.paper_grid()
    idx = np.arange(n_worlds) % 125
    pert = sim.Perturbation.create(np.asarray(grid.r_xy)[idx], np.asarray(grid.r_theta)[idx], np.asarray(grid.b_xy)[idx])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    # static culling (`visible_geoms`) drops nothing for the head camera (torso / head bounds reach into its view)
    n_all = len(renderable_geoms(mjx_model, VISIBLE_GROUPS))
    n_visible = len(visible_geoms(model, sim.HEAD_CAMERA, size, size))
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
    # (label, method, geoms, rgb, pixels_per_chunk); the first is the previous default
    variants = [("mjx", "mjx", None, True, 8192 if quick else None), ("scan", "scan", None, True, None),
                ("scan depth+seg only", "scan", None, False, None)]
    rows = []
    for label, method, geoms, rgb, chunk in variants:
        def ours(method=method, geoms=geoms, rgb=rgb, chunk=chunk):
            return block(sim.render_batch(mjx_model, worlds.data, sim.HEAD_CAMERA, size, size, shading, chunk,
                                          method, geoms, rgb))

        t = time_fn(ours, repeats=3 if quick else 10)
        what = "RGB-D+seg" if rgb else "D+seg"
        rows.append(case(f"ray-cast {what} 227x227 [{label}]", n_worlds, t, "mujoco.Renderer RGB+depth (sequential)",
                         ref, variant=label, method=method, n_geoms_tested=len(geoms) if geoms else n_all,
                         frames_per_s=n_worlds / t["median_s"],
                         ref_frames_per_s=None if ref is None else n_worlds / ref["median_s"]))
        if json_out:  # keep what is measured so far if a later variant runs out of time
            atomic_write_json(json_out, {"name": "render", "partial": True, "cases": rows})
    best = min(rows, key=lambda r: r["ours_s"])
    return report("render", rows, json_out, ngeom=int(model.ngeom), n_renderable_geoms=n_all,
                  n_visible_geoms_head=n_visible, fastest=best["variant"],
                  fastest_frames_per_s=best["frames_per_s"])


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
