"""View pairs of procedural objects with exact correspondences, generated on the device in jitted code.

One sample is two renders A, B of one random object (`atgjax.sim.procedural`: random parts, colours, checker
textures, light, pose) from the camera "view" slid along its axis by a random distance (scale), the object moved
between them by a known rigid motion (yaw about world z and tilt about the camera's horizontal axis, each uniform
in ±`max_view_deg`, then an in-plane rotation about the optical axis, uniform in ±`max_inplane_deg`, all about the
object origin, plus a shift uniform in ±`max_shift_m`).

Correspondences are exact, from the renderer: for each cell of the conv3–conv5 grid of A (CaffeNet's conv3, conv4
and conv5 share one grid: stride 16 px, `receptive_field_grid`), the pixel under the cell's receptive-field centre,
if it shows the object, is lifted to 3-D with its depth (camera frame x = d·((u − cx)/fx, −(v − cy)/fy, −1)), taken
to world (c + R_cam x), to the object frame of A (R_Aᵀ(w − p_A)), to B's world (p_B + R_B o) and projected into B;
it is kept where B sees the object at that pixel at the same depth (|d_B − z_B| ≤ `visible_tol_m`: not occluded,
not off-screen). Everything is a pure function of a key: same key, same batch, on any device.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry.masks import dilate
from atgjax.geometry.se3 import axis_angle_to_quat, quat_to_mat
from atgjax.sim import procedural
from atgjax.sim.render import camera_intrinsics, render
from atgjax.sim.shading import shading_from_model
from atgjax.utils.config import check_known_fields
from atgjax.vision.alexnet import CONV_LAYERS, arch_spec, conv_layer
from atgjax.vision.hierarchical import receptive_field_grid

# the template's part slots: the sampler activates the first n of them (n uniform in [min_parts, P])
DEFAULT_PART_TYPES = (procedural.BOX, procedural.CAPSULE, procedural.ELLIPSOID, procedural.SPHERE,
                      procedural.BOX, procedural.CAPSULE, procedural.ELLIPSOID, procedural.BOX)


@dataclasses.dataclass(frozen=True)
class PairConfig:
    """Static description of the view-pair distribution (units in the names: metres, degrees, pixels)."""

    image_size: int = 227
    part_types: tuple[int, ...] = DEFAULT_PART_TYPES
    min_parts: int = 2
    camera_distance_m: float = 0.6
    camera_elevation_deg: float = 45.0
    fovy_deg: float = 40.0
    distance_jitter_m: tuple[float, float] = (-0.2, 0.3)  # camera moved along its axis (scale)
    lateral_jitter_m: float = 0.04
    max_view_deg: float = 35.0
    max_inplane_deg: float = 20.0
    max_shift_m: float = 0.02
    visible_tol_m: float = 0.005
    mask_dilate_px: int = 2
    arch: str = "caffenet"

    @classmethod
    def from_dict(cls, cfg: dict) -> "PairConfig":
        """From a config section; unknown keys raise ValueError naming them."""
        check_known_fields(cls, cfg, "data")
        kw = dict(cfg)
        for key in ("part_types", "distance_jitter_m"):
            if key in kw:
                kw[key] = tuple(kw[key])
        if "part_types" in kw:
            by_name = {v: k for k, v in procedural.PART_TYPE_NAMES.items()}
            kw["part_types"] = tuple(by_name[t] if isinstance(t, str) else int(t) for t in kw["part_types"])
        out = cls(**kw)
        if not 1 <= out.min_parts <= len(out.part_types):
            raise ValueError(f"data.min_parts: expected 1..{len(out.part_types)}, got {out.min_parts}")
        if out.image_size < arch_spec(out.arch).min_size:
            raise ValueError(f"data.image_size: {out.arch} needs >= {arch_spec(out.arch).min_size}, got "
                             f"{out.image_size}")
        return out


@struct.dataclass
class PairBatch:
    """B view pairs (a single pair has no leading axis). G = cells of the conv3–5 grid (h·w).

    Attributes:
      rgb_a, rgb_b: (B, H, W, 3) in [0, 1]; mask_a, mask_b: (B, H, W) float32 dilated object masks (the masked
        forward's input mask); point_a, point_b: (B, H, W) bool undilated object pixels with depth;
      depth_a, depth_b: (B, H, W) metres; uv_b: (B, G, 2) where A's cell centres land in B (pixels, u right,
        v down); corr_valid: (B, G) bool the cell shows the object in A and is visible in B;
      motion: (B, 4, 4) the object's world-frame motion A → B; cam_pos: (3,), cam_rot: (3, 3) camera-to-world.
    """

    rgb_a: jnp.ndarray
    rgb_b: jnp.ndarray
    mask_a: jnp.ndarray
    mask_b: jnp.ndarray
    point_a: jnp.ndarray
    point_b: jnp.ndarray
    depth_a: jnp.ndarray
    depth_b: jnp.ndarray
    uv_b: jnp.ndarray
    corr_valid: jnp.ndarray
    motion: jnp.ndarray
    cam_pos: jnp.ndarray
    cam_rot: jnp.ndarray


def grid_shapes(arch: str, size: int) -> dict[str, tuple[int, int]]:
    """{layer: (h, w)} conv grid sizes of a size × size input (shapes only, no compute)."""
    spec = arch_spec(arch)
    out, n = {}, (size, size)
    params = {name: {"w": jnp.zeros(w), "b": jnp.zeros(b)} for name, (w, b) in spec.conv_shapes().items()}
    for name in CONV_LAYERS:
        shape = jax.eval_shape(lambda z, nm=name: conv_layer(params, nm, z, arch),
                               jax.ShapeDtypeStruct((1,) + n + (spec.convs[name].in_channels,), jnp.float32))
        n = tuple(shape.shape[1:3])
        out[name] = n
    return out


def cell_centres(arch: str, size: int, layer: str = "conv5") -> np.ndarray:
    """(G, 2) continuous pixel coordinates (u, v) of the receptive-field centres of `layer`'s grid cells,
    row-major over the (h, w) grid."""
    stride, offset = receptive_field_grid(arch)[layer]
    h, w = grid_shapes(arch, size)[layer]
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return np.stack([offset + stride * cols.ravel(), offset + stride * rows.ravel()], -1).astype(np.float32)


def _random_rotation(key):
    q = jax.random.normal(key, (4,))
    return quat_to_mat(q / jnp.linalg.norm(q))


def _axis_rot(axis, angle):
    return quat_to_mat(axis_angle_to_quat(axis, angle))


class PairSampler:
    """Host-built template + jitted `sample(key, batch)` -> `PairBatch` (see the module docstring).

    Example:
      >>> sampler = PairSampler(PairConfig(image_size=99))
      >>> batch = sampler.sample(jax.random.PRNGKey(0), 8)       # 8 pairs, on the default device
    """

    def __init__(self, cfg: PairConfig):
        from mujoco import mjx

        self.cfg = cfg
        model = procedural.procedural_scene(0, part_types=cfg.part_types, camera_distance_m=cfg.camera_distance_m,
                                            camera_elevation_deg=cfg.camera_elevation_deg, fovy_deg=cfg.fovy_deg)
        self.model = model
        self.mjx_model = mjx.put_model(model)
        data = mjx.make_data(self.mjx_model)
        self.data0 = mjx.camlight(self.mjx_model, mjx.kinematics(self.mjx_model, data))
        self.shading0 = shading_from_model(model)
        self.geom_ids = tuple(int(g) for g in procedural.object_geom_ids(model))
        self.object_body = int(model.geom_bodyid[self.geom_ids[0]])
        self.camera = camera_intrinsics(self.mjx_model, procedural.VIEW_CAMERA, cfg.image_size, cfg.image_size)
        self.cells = jnp.asarray(cell_centres(cfg.arch, cfg.image_size))
        self.grid = grid_shapes(cfg.arch, cfg.image_size)["conv5"]
        self._sample = jax.jit(self._sample_batch, static_argnums=1)

    def sample(self, key, batch: int) -> PairBatch:
        """`batch` pairs from `key` (jitted; a new batch size compiles once)."""
        if int(batch) < 1:
            raise ValueError(f"batch: expected a positive number of pairs, got {batch!r}")
        return self._sample(key, int(batch))

    def _sample_batch(self, key, batch):
        return jax.vmap(self.sample_one)(jax.random.split(key, batch))

    def _render(self, model, data, shading):
        s = self.cfg.image_size
        out = render(model, data, procedural.VIEW_CAMERA, s, s, shading)
        on = (out.body_id == self.object_body) & (out.depth > 0)
        return out.rgb, out.depth, on

    def sample_one(self, key) -> PairBatch:
        """One pair (unbatched; `sample` vmaps it)."""
        cfg = self.cfg
        n = len(cfg.part_types)
        keys = jax.random.split(key, 10)
        n_active = jax.random.randint(keys[0], (), cfg.min_parts, n + 1)
        parts = procedural.sample_parts(keys[1], cfg.part_types, n_active)
        light = procedural.sample_light(keys[2])
        cam_rot = self.data0.cam_xmat[0]
        view_axis = -cam_rot[:, 2]  # the camera looks down its −z
        right = cam_rot[:, 0]
        up = cam_rot[:, 1]
        rest = jnp.asarray(procedural.OBJECT_REST_M, jnp.float32)
        # the camera slides along its axis (scale), so the object stays above the table
        along = jax.random.uniform(keys[3], (), minval=cfg.distance_jitter_m[0], maxval=cfg.distance_jitter_m[1])
        cam_pos = rest - (cfg.camera_distance_m + along) * view_axis
        lat = jax.random.uniform(keys[4], (2,), minval=-cfg.lateral_jitter_m, maxval=cfg.lateral_jitter_m)
        pos_a = rest + lat[0] * right + lat[1] * up
        rot_a = _random_rotation(keys[5])
        ang = jax.random.uniform(keys[6], (3,), minval=-1.0, maxval=1.0)
        yaw, tilt = ang[0] * math.radians(cfg.max_view_deg), ang[1] * math.radians(cfg.max_view_deg)
        inplane = ang[2] * math.radians(cfg.max_inplane_deg)
        delta = (_axis_rot(view_axis, inplane) @ _axis_rot(right, tilt)
                 @ _axis_rot(jnp.array([0.0, 0.0, 1.0]), yaw))
        rot_b = delta @ rot_a
        pos_b = pos_a + jax.random.uniform(keys[7], (3,), minval=-cfg.max_shift_m, maxval=cfg.max_shift_m)

        views = []
        for pos, rot in ((pos_a, rot_a), (pos_b, rot_b)):
            model, data, shading = procedural.dress(self.mjx_model, self.data0, self.shading0, self.geom_ids, parts,
                                                    light, pos, rot)
            data = data.replace(cam_xpos=data.cam_xpos.at[0].set(cam_pos))
            views.append(self._render(model, data, shading))
        (rgb_a, depth_a, on_a), (rgb_b, depth_b, on_b) = views

        uv_b, valid = self._correspond(depth_a, on_a, depth_b, on_b, pos_a, rot_a, pos_b, rot_b, cam_pos, cam_rot)
        motion_rot = rot_b @ rot_a.T
        motion = jnp.eye(4).at[:3, :3].set(motion_rot).at[:3, 3].set(pos_b - motion_rot @ pos_a)
        mask_a = dilate(on_a.astype(jnp.float32), cfg.mask_dilate_px)
        mask_b = dilate(on_b.astype(jnp.float32), cfg.mask_dilate_px)
        return PairBatch(rgb_a=rgb_a, rgb_b=rgb_b, mask_a=mask_a, mask_b=mask_b, point_a=on_a, point_b=on_b,
                         depth_a=depth_a, depth_b=depth_b, uv_b=uv_b, corr_valid=valid, motion=motion,
                         cam_pos=cam_pos, cam_rot=cam_rot)

    def _correspond(self, depth_a, on_a, depth_b, on_b, pos_a, rot_a, pos_b, rot_b, cam_pos, cam_rot):
        """Where A's cell-centre pixels land in B, and whether B sees them (module docstring)."""
        s = self.cfg.image_size
        cam = self.camera
        pix = jnp.clip(jnp.floor(self.cells).astype(jnp.int32), 0, s - 1)  # (G, 2) (col, row)
        d = depth_a[pix[:, 1], pix[:, 0]]
        ok = on_a[pix[:, 1], pix[:, 0]]
        centre = pix.astype(jnp.float32) + 0.5  # depth was cast through the pixel's centre
        ray = jnp.stack([(centre[:, 0] - cam.cx) / cam.fx, -(centre[:, 1] - cam.cy) / cam.fy, -jnp.ones_like(d)], -1)
        world_a = cam_pos[None, :] + (d[:, None] * ray) @ cam_rot.T
        obj = (world_a - pos_a[None, :]) @ rot_a  # R_Aᵀ (w − p_A), row-vector form
        world_b = pos_b[None, :] + obj @ rot_b.T
        x_b = (world_b - cam_pos[None, :]) @ cam_rot  # R_camᵀ (w − c)
        z_b = -x_b[:, 2]
        safe = jnp.where(z_b > 1e-6, z_b, 1.0)
        uv_b = jnp.stack([cam.fx * x_b[:, 0] / safe + cam.cx, -cam.fy * x_b[:, 1] / safe + cam.cy], -1)
        inside = (z_b > 1e-6) & jnp.all((uv_b >= 0.0) & (uv_b < s), axis=-1)
        pb = jnp.clip(jnp.floor(uv_b).astype(jnp.int32), 0, s - 1)
        seen = on_b[pb[:, 1], pb[:, 0]] & (jnp.abs(depth_b[pb[:, 1], pb[:, 0]] - z_b) <= self.cfg.visible_tol_m)
        valid = ok & inside & seen
        return jnp.where(valid[:, None], uv_b, 0.0), valid


__all__ = ["DEFAULT_PART_TYPES", "PairBatch", "PairConfig", "PairSampler", "cell_centres", "grid_shapes"]
