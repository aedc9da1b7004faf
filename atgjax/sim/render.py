"""Batched RGB-D + segmentation renderer in JAX by ray casting, vmapped over worlds. Casters: "scan" (default, every
backend: `atgjax.sim.raycast`, every geom tested in turn on whole images; primitives only) and "mjx" (one `mjx.ray`
per pixel, vmapped over pixels: any geom type, meshes included); same hits and colours up to float rounding.
Measured (`atgjax bench render`, docs/benchmarks.md, 227², socket scene): "scan" 70.6 ms vs "mjx" 381 ms for 4
worlds on the 2-core CPU, 2.57 ms vs 6.29 ms for 125 worlds on an H100 (where the geom loop unrolled in Python,
once a third caster, took 2.66 ms and 3.6x the compile time: removed).

Intrinsics are exactly `atgjax.geometry.Camera.from_mujoco(model, camera, width, height)` (pinhole from the
camera's fovy, square pixels, pixel centres at +0.5); the camera frame is MuJoCo's (x right, y up, looking
down −z) and its world pose is `data.cam_xpos / cam_xmat`. Depth is the distance along the optical axis.

Shading (`atgjax.sim.shading`, shared by every caster): the geom's colour (geom rgba, material rgba, or a
texture's 3-D checker) times Lambertian lighting from the model's first light, with analytic normals per
primitive (meshes face the camera). Only geoms of groups 0-2 with non-zero alpha are seen (collision-only geoms
are group 3, alpha 0).
`render_reference` renders the same view with `mujoco.Renderer` (needs MUJOCO_GL=egl headless).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry.camera import Camera
from atgjax.sim import raycast
from atgjax.sim.shading import TYPE_ORDER, Shading, flat_shading, scene_light, shade

VISIBLE_GROUPS = (1, 1, 1, 0, 0, 0)


@struct.dataclass
class RenderOutput:
    """One view (a batch adds a leading axis).

    Attributes:
      rgb: (H, W, 3) float32 in [0, 1]; depth: (H, W) float32 metres along the optical axis, 0 = no hit;
      geom_id: (H, W) int32, −1 = no hit; body_id: (H, W) int32, −1 = no hit.
    """

    rgb: jnp.ndarray
    depth: jnp.ndarray
    geom_id: jnp.ndarray
    body_id: jnp.ndarray


def _cam_id(mjx_model, camera) -> int:
    if isinstance(camera, (int, np.integer)):
        cam = int(camera)
    else:
        from atgjax.sim.scenes import name_id

        cam = name_id(mjx_model, "camera", camera)
    if not 0 <= cam < mjx_model.ncam:
        raise ValueError(f"camera: no camera {camera!r} in the model (it has {mjx_model.ncam})")
    return cam


def camera_intrinsics(mjx_model, camera, width: int, height: int) -> Camera:
    """`Camera` of `camera` (id or name) at width x height; equals `Camera.from_mujoco` (works under jit)."""
    cam = _cam_id(mjx_model, camera)
    fovy = jnp.asarray(mjx_model.cam_fovy)[cam]
    f = 0.5 * height / jnp.tan(jnp.deg2rad(fovy) / 2.0)
    return Camera(fx=f.astype(jnp.float32), fy=f.astype(jnp.float32), cx=jnp.asarray(width / 2.0, jnp.float32),
                  cy=jnp.asarray(height / 2.0, jnp.float32), width=int(width), height=int(height))


def camera_pose(mjx_model, data, camera):
    """World pose of `camera`: (pos (..., 3), rot (..., 3, 3)) camera-to-world, MuJoCo camera frame."""
    cam = _cam_id(mjx_model, camera)
    return data.cam_xpos[..., cam, :], data.cam_xmat[..., cam, :, :]


def _shade_ray(mjx_model, data, shading, types, gid, hit, ray_dir):
    """RGB (3,) of one hit (gid >= 0) at world point `hit` seen along unit `ray_dir` (`atgjax.sim.shading.shade`
    in the hit geom's frame; `types`: the static geom types of the model)."""
    g = jnp.maximum(gid, 0)
    rot = data.geom_xmat[g]
    p = rot.T @ (hit - data.geom_xpos[g])
    v = rot.T @ ray_dir
    light, ambient, diffuse = scene_light(mjx_model)
    light_local = rot.T @ light
    gtype = jnp.asarray(np.asarray(mjx_model.geom_type), jnp.int32)[g]
    return shade(gtype, types, tuple(mjx_model.geom_size[g]), tuple(p), tuple(v), tuple(light_local), ambient,
                 diffuse, shading.pattern[g], shading.cell[g], shading.rgb1[g], shading.rgb2[g])


METHODS = ("scan", "mjx")


def render(mjx_model, data, camera, width: int, height: int, shading: Shading | None = None,
           pixels_per_chunk: int | None = None, method: str = "scan", geoms: tuple[int, ...] | None = None,
           rgb: bool = True) -> RenderOutput:
    """Render one world from `camera` by ray casting. Takes unbatched data: vmap for batches, or use
    `render_batch`. jit-able (camera, width, height, pixels_per_chunk, method, geoms, rgb static).

    Args:
      mjx_model: `mjx.put_model(model)`; data: one world's `mjx.Data` after kinematics (cam_xpos, geom_xpos).
      camera: camera id or name; width, height: pixels.
      shading: `shading_from_model(model)`; None = flat geom / material colours.
      pixels_per_chunk: method "mjx" only: cast this many rays at a time (lax.map over chunks) to bound memory;
        None = all. (The other casters keep no per-pixel intermediates beyond their outputs.)
      method: "scan" (default): `atgjax.sim.raycast`, the geoms tested one after another on whole images, a
        `lax.scan` over each geom type's geoms (primitives only; 5x faster than "mjx" on the CPU, 2.4x on an
        H100); "mjx": one `mjx.ray` per pixel, vmapped (the original path, any geom type: the one for meshes).
        Both give the same hits and colours up to float rounding (tests/test_render_fused.py).
      geoms: method "scan" only: the geom ids to test (e.g. `visible_geoms(model, camera, width, height)`, which
        drops static geoms outside the view); None = every geom of groups 0-2.
      rgb: False skips shading (RenderOutput.rgb is None): depth + segmentation only.

    Returns:
      `RenderOutput` rgb (H, W, 3), depth (H, W), geom_id (H, W), body_id (H, W).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if geoms is not None and method == "mjx":
        raise ValueError("geoms: method='mjx' takes no geom list (use 'scan')")
    with jax.numpy_rank_promotion("allow"):  # mjx.ray broadcasts implicitly
        return _render(mjx_model, data, camera, width, height, shading, pixels_per_chunk, method, geoms, rgb)


def _render(mjx_model, data, camera, width, height, shading, pixels_per_chunk, method, geoms, want_rgb):
    from mujoco import mjx

    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"width/height: expected positive pixel counts, got {width} x {height}")
    if shading is None:
        shading = flat_shading(mjx_model)
    intr = camera_intrinsics(mjx_model, camera, width, height)
    body_of = jnp.asarray(np.asarray(mjx_model.geom_bodyid), jnp.int32)
    if method != "mjx":
        geoms = raycast.renderable_geoms(mjx_model, VISIBLE_GROUPS) if geoms is None else _order(mjx_model, geoms)
        rgb, depth, gid = raycast.cast(mjx_model, data, _cam_id(mjx_model, camera), intr.fx, intr.fy, intr.cx, intr.cy,
                                       width, height, geoms, shading, want_rgb)
        body = jnp.where(gid >= 0, body_of[jnp.maximum(gid, 0)], -1)
        return RenderOutput(rgb=None if rgb is None else rgb.astype(jnp.float32), depth=depth.astype(jnp.float32),
                            geom_id=gid, body_id=body.astype(jnp.int32))
    cam_pos, cam_rot = camera_pose(mjx_model, data, camera)
    rays_cam = intr.pixel_rays().reshape(-1, 3)  # (P, 3), z = -1
    rays_world = rays_cam @ cam_rot.T
    length = jnp.linalg.norm(rays_world, axis=-1)
    unit = rays_world / length[:, None]
    types = tuple(sorted(set(np.asarray(mjx_model.geom_type).tolist()) & set(TYPE_ORDER)))

    def cast(vec):
        dist, gid = mjx.ray(mjx_model, data, cam_pos, vec, geomgroup=VISIBLE_GROUPS)
        hit = gid >= 0
        rgb = _shade_ray(mjx_model, data, shading, types, gid, cam_pos + dist * vec, vec) if want_rgb else jnp.zeros(3)
        return jnp.where(hit, rgb, 0.0), jnp.where(hit, dist, 0.0), jnp.where(hit, gid, -1)

    n_pix = unit.shape[0]
    if pixels_per_chunk is None or pixels_per_chunk >= n_pix:
        rgb, dist, gid = jax.vmap(cast)(unit)
    else:
        chunk = int(pixels_per_chunk)
        n_chunks = -(-n_pix // chunk)
        padded = jnp.concatenate([unit, jnp.tile(unit[:1], (n_chunks * chunk - n_pix, 1))]).reshape(n_chunks, chunk, 3)
        rgb, dist, gid = jax.lax.map(jax.vmap(cast), padded)
        rgb, dist, gid = rgb.reshape(-1, 3)[:n_pix], dist.reshape(-1)[:n_pix], gid.reshape(-1)[:n_pix]
    depth = dist / length  # ray length per unit depth along the optical axis
    body = jnp.where(gid >= 0, body_of[jnp.maximum(gid, 0)], -1)
    return RenderOutput(rgb=rgb.reshape(height, width, 3).astype(jnp.float32) if want_rgb else None,
                        depth=depth.reshape(height, width).astype(jnp.float32),
                        geom_id=gid.reshape(height, width).astype(jnp.int32),
                        body_id=body.reshape(height, width).astype(jnp.int32))


def _order(mjx_model, geoms) -> tuple[int, ...]:
    """`geoms` (ids) checked and put in `mjx.ray`'s test order (by type, then id), so ties break the same way."""
    allowed = raycast.renderable_geoms(mjx_model, VISIBLE_GROUPS)
    want = {int(g) for g in geoms}
    if not want <= set(allowed):
        raise ValueError(f"geoms: {sorted(want - set(allowed))} are not renderable geoms of groups 0-2")
    return tuple(g for g in allowed if g in want)


def visible_geoms(model, camera, width: int, height: int, margin_m: float = 0.01) -> tuple[int, ...]:
    """Renderable geoms (groups 0-2, mjx.ray order) less the static ones a fixed camera cannot see.

    A geom is dropped only if its body is welded to the world, the camera is fixed in the world, and the geom's
    bounding sphere (`geom_rbound` + margin_m, at the model's rest pose) lies wholly behind the camera or outside
    one of the four side planes of the width x height view frustum, so no pixel ray can reach it: rendering with
    the result gives the same image as with every geom. Planes (rbound 0: unbounded) are always kept.
    Host side: `model` is a `mujoco.MjModel`; use the result as `render(..., geoms=...)` (static).
    """
    import mujoco

    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"model: expected a mujoco.MjModel, got {type(model).__name__}")
    cam = _cam_id(model, camera)
    keep = list(raycast.renderable_geoms(model, VISIBLE_GROUPS))
    fixed_cam = model.body_weldid[model.cam_bodyid[cam]] == 0 and model.cam_mode[cam] == mujoco.mjtCamLight.mjCAMLIGHT_FIXED
    if not fixed_cam:
        return tuple(keep)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    intr = Camera.from_mujoco(model, cam, int(width), int(height))
    tan_x, tan_y = 0.5 * width / float(intr.fx), 0.5 * height / float(intr.fy)
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    out = []
    for g in keep:
        r = float(model.geom_rbound[g]) + margin_m
        if model.body_weldid[model.geom_bodyid[g]] != 0 or model.geom_rbound[g] <= 0:
            out.append(g)
            continue
        x, y, z = rot.T @ (data.geom_xpos[g] - pos)  # camera frame, looking down -z
        dists = (z, (x + tan_x * z) / np.hypot(1, tan_x), (-x + tan_x * z) / np.hypot(1, tan_x),
                 (y + tan_y * z) / np.hypot(1, tan_y), (-y + tan_y * z) / np.hypot(1, tan_y))
        if max(dists) <= r:  # inside every half-space (expanded by r): maybe seen
            out.append(g)
    return tuple(out)


@partial(jax.jit, static_argnames=("camera", "width", "height", "pixels_per_chunk", "method", "geoms", "rgb"))
def render_batch(mjx_model, data, camera, width: int, height: int, shading: Shading | None = None,
                 pixels_per_chunk: int | None = None, method: str = "scan", geoms: tuple[int, ...] | None = None,
                 rgb: bool = True) -> RenderOutput:
    """Jitted `render` vmapped over a batch of worlds (data with a leading axis B): outputs (B, H, W, ...)."""
    return jax.vmap(lambda d: render(mjx_model, d, camera, width, height, shading, pixels_per_chunk, method, geoms,
                                     rgb))(data)


def render_reference(model, data, camera, width: int, height: int, renderer=None):
    """Reference view with `mujoco.Renderer` (C MuJoCo, OpenGL; MUJOCO_GL=egl headless).

    Args: model `mujoco.MjModel`, data `mujoco.MjData` (forward-evaluated); renderer: reuse a
      `mujoco.Renderer(model, height, width)` (None = make and close one).

    Returns:
      dict rgb (H, W, 3) float32 [0, 1], depth (H, W) metres, geom_id (H, W) int32 (−1 = background/other).
    """
    import mujoco

    own = renderer is None
    renderer = mujoco.Renderer(model, height, width) if own else renderer
    try:
        opt = mujoco.MjvOption()
        opt.sitegroup[:] = 0
        renderer.update_scene(data, camera=camera, scene_option=opt)
        rgb = renderer.render().astype(np.float32) / 255.0
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera=camera, scene_option=opt)
        depth = renderer.render().astype(np.float32).copy()
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera, scene_option=opt)
        seg = renderer.render()
        renderer.disable_segmentation_rendering()
    finally:
        if own:
            renderer.close()
    geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
    far = depth >= 0.99 * model.stat.extent * model.vis.map.zfar
    depth = np.where((geom < 0) | far, 0.0, depth)
    return {"rgb": rgb, "depth": depth, "geom_id": geom}


__all__ = [
    "METHODS",
    "RenderOutput",
    "VISIBLE_GROUPS",
    "camera_intrinsics",
    "camera_pose",
    "render",
    "render_batch",
    "render_reference",
    "visible_geoms",
]
