"""Procedurally generated objects for training and benchmarking the CNN features: random primitives on a table.

A procedural scene is a table (a checker-textured box, top at z = 0), ONE free-jointed body named "object" made of
n random primitives (boxes, capsules, spheres, ellipsoids: MJX ray casting has no cylinders), each with its own
`<material>` (flat colour or a builtin checker texture), one directional light and a fixed camera "view" looking
at the object's rest position. None of the studies' objects (ratchet, bolt, drill, holder) or poses appear.

Two faces share one part distribution (`sample_parts`, JAX, seeded by a key):
  * host: `procedural_scene(seed, n_parts)` -> `mujoco.MjModel` with the parts baked into MJCF (render it with
    `atgjax.sim.render.render(mjx.put_model(model), data, "view", W, H, shading_from_model(model))`);
  * device: a template model of fixed part types (`procedural_scene(..., part_types=...)`) is re-dressed per
    sample inside jit by `dress(mjx_model, data, shading, parts, light, object_pos, object_rot)`, which overrides
    the parts' sizes, local poses, colours / checker patterns, the light and the object's world pose without
    rebuilding or recompiling anything (parts beyond `n_active` shrink to 0.1 mm inside part 0).

Frames: world z up, table top at z = 0, object rest position `OBJECT_REST_M`; part poses are in the object
body's frame; metres, radians.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry.se3 import quat_to_mat
from atgjax.sim.shading import PATTERN_CHECKER, Shading

# mjtGeom ids of the primitives the ray caster supports (no planes for parts)
SPHERE, CAPSULE, ELLIPSOID, BOX = 2, 3, 4, 6
PART_TYPES = (BOX, CAPSULE, SPHERE, ELLIPSOID)
PART_TYPE_NAMES = {BOX: "box", CAPSULE: "capsule", SPHERE: "sphere", ELLIPSOID: "ellipsoid"}
OBJECT_BODY = "object"
VIEW_CAMERA = "view"
OBJECT_REST_M = (0.0, 0.0, 0.10)  # object body origin at rest, world frame
TABLE_HALF_SIZE_M = (0.5, 0.5, 0.02)

# The part distribution (metres): half-extents, offsets of parts 1.. from the object origin, checker cells.
SIZE_RANGE_M = (0.010, 0.045)
CAPSULE_RADIUS_RANGE_M = (0.008, 0.025)
OFFSET_HALF_RANGE_M = (0.05, 0.05, 0.035)
CELL_RANGE_M = (0.008, 0.03)
TEXTURE_PROB = 0.5
HIDDEN_SIZE_M = 1e-4


@struct.dataclass
class Parts:
    """P parts of one object (object frame, metres). Part 0 sits at the object origin and is always active.

    Attributes:
      size: (P, 3) MuJoCo geom sizes (box half-extents; capsule (radius, half-length, ·); sphere (radius, ·, ·);
        ellipsoid radii); pos: (P, 3) part centre; quat: (P, 4) part orientation (w, x, y, z);
      rgb1, rgb2: (P, 3) colours in [0, 1] (rgb2 = the checker's second colour); pattern: (P,) int32 (0 flat,
        1 checker); cell: (P,) checker cell size in metres; active: (P,) bool.
    """

    size: jnp.ndarray
    pos: jnp.ndarray
    quat: jnp.ndarray
    rgb1: jnp.ndarray
    rgb2: jnp.ndarray
    pattern: jnp.ndarray
    cell: jnp.ndarray
    active: jnp.ndarray


@struct.dataclass
class Light:
    """One directional light: dir (3,) unit, world frame (pointing from the light); ambient, diffuse (3,)."""

    dir: jnp.ndarray
    ambient: jnp.ndarray
    diffuse: jnp.ndarray


def sample_parts(key, part_types: tuple[int, ...], n_active=None) -> Parts:
    """Random sizes, poses, colours and textures for parts of the static types `part_types` (mjtGeom ids).

    Args:
      key: PRNG key; part_types: (P,) static tuple of mjtGeom ids from `PART_TYPES`;
      n_active: number of active parts (int or traced scalar in [1, P]); None = all P.

    Returns:
      `Parts` with (P, ...) arrays; inactive parts have size `HIDDEN_SIZE_M` at the origin (inside part 0).
    """
    n = len(part_types)
    if n < 1 or any(int(t) not in PART_TYPES for t in part_types):
        raise ValueError(f"part_types: expected a non-empty tuple of mjtGeom ids from {PART_TYPES}, got {part_types!r}")
    k_size, k_cap, k_pos, k_quat, k_c1, k_c2, k_tex, k_cell = jax.random.split(key, 8)
    types = np.asarray(part_types, np.int32)
    size = jax.random.uniform(k_size, (n, 3), minval=SIZE_RANGE_M[0], maxval=SIZE_RANGE_M[1])
    radius = jax.random.uniform(k_cap, (n,), minval=CAPSULE_RADIUS_RANGE_M[0], maxval=CAPSULE_RADIUS_RANGE_M[1])
    is_cap = jnp.asarray(types == CAPSULE)
    size = size.at[:, 0].set(jnp.where(is_cap, radius, size[:, 0]))
    size = jnp.where(jnp.asarray(types == SPHERE)[:, None], jnp.broadcast_to(size[:, :1], (n, 3)), size)
    half = jnp.asarray(OFFSET_HALF_RANGE_M, jnp.float32)
    pos = jax.random.uniform(k_pos, (n, 3), minval=-1.0, maxval=1.0) * half[None, :]
    pos = pos.at[0].set(0.0)
    quat = jax.random.normal(k_quat, (n, 4))
    quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)  # uniform on SO(3)
    rgb1 = jax.random.uniform(k_c1, (n, 3), minval=0.05, maxval=0.95)
    rgb2 = jax.random.uniform(k_c2, (n, 3), minval=0.05, maxval=0.95)
    pattern = (jax.random.uniform(k_tex, (n,)) < TEXTURE_PROB).astype(jnp.int32) * PATTERN_CHECKER
    rgb2 = jnp.where(pattern[:, None] == PATTERN_CHECKER, rgb2, rgb1)
    cell = jax.random.uniform(k_cell, (n,), minval=CELL_RANGE_M[0], maxval=CELL_RANGE_M[1])
    active = jnp.arange(n) < (n if n_active is None else n_active)
    size = jnp.where(active[:, None], size, HIDDEN_SIZE_M)
    pos = jnp.where(active[:, None], pos, 0.0)
    return Parts(size=size, pos=pos, quat=quat, rgb1=rgb1, rgb2=rgb2, pattern=pattern, cell=cell, active=active)


def sample_light(key) -> Light:
    """A random directional light: azimuth uniform, elevation 30–90°, grey ambient 0.15–0.45, diffuse 0.4–0.8."""
    k_az, k_el, k_amb, k_dif = jax.random.split(key, 4)
    az = jax.random.uniform(k_az, (), minval=-math.pi, maxval=math.pi)
    el = jax.random.uniform(k_el, (), minval=math.radians(30.0), maxval=math.radians(90.0))
    direction = -jnp.stack([jnp.cos(el) * jnp.cos(az), jnp.cos(el) * jnp.sin(az), jnp.sin(el)])
    ambient = jax.random.uniform(k_amb, (), minval=0.15, maxval=0.45) * jnp.ones(3)
    diffuse = jax.random.uniform(k_dif, (), minval=0.4, maxval=0.8) * jnp.ones(3)
    return Light(dir=direction, ambient=ambient, diffuse=diffuse)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def _camera_axes(pos, target) -> np.ndarray:
    """MuJoCo xyaxes (6,) of a camera at `pos` looking at `target` (world z up): x right, y up."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return np.concatenate([right, np.cross(right, forward)])


def procedural_scene(seed: int, n_parts: int = 4, part_types: tuple[int, ...] | None = None,
                     camera_distance_m: float = 0.45, camera_elevation_deg: float = 35.0,
                     camera_azimuth_deg: float = 0.0, fovy_deg: float = 40.0):
    """Build a table + one random free-jointed object "object" + camera "view" as a `mujoco.MjModel`.

    Args:
      seed: the object's seed (types, sizes, poses, colours, textures, light, table colour); same seed, same model.
      n_parts: number of primitives (≥ 1); ignored when part_types is given.
      part_types: explicit mjtGeom ids of the parts (a training template); None = drawn from `PART_TYPES` by seed.
      camera_distance_m, camera_elevation_deg, camera_azimuth_deg: camera "view" on a sphere around the object's
        rest position `OBJECT_REST_M` (azimuth 0 = camera on the −x side, looking along +x); fovy_deg: its field
        of view.

    Returns:
      `mujoco.MjModel`: geom 0 the table, geoms 1..P the object's parts in order (`object_geom_ids`).

    Raises:
      ValueError: n_parts < 1, unknown part types, or a camera distance / fovy out of range.
    """
    import mujoco

    if part_types is None:
        if int(n_parts) < 1:
            raise ValueError(f"n_parts: expected at least 1 primitive, got {n_parts!r}")
        rng = np.random.default_rng(int(seed))
        part_types = tuple(int(PART_TYPES[i]) for i in rng.integers(0, len(PART_TYPES), int(n_parts)))
    part_types = tuple(int(t) for t in part_types)
    if not float(camera_distance_m) > 0.0:
        raise ValueError(f"camera_distance_m: expected a positive distance, got {camera_distance_m!r}")
    if not 0.0 < float(fovy_deg) < 180.0:
        raise ValueError(f"fovy_deg: expected a value in (0, 180), got {fovy_deg!r}")
    k_parts, k_light, k_table = jax.random.split(jax.random.PRNGKey(int(seed)), 3)
    parts = jax.tree_util.tree_map(np.asarray, sample_parts(k_parts, part_types))
    light = jax.tree_util.tree_map(np.asarray, sample_light(k_light))
    table_rgb = np.asarray(jax.random.uniform(k_table, (2, 3), minval=0.3, maxval=0.8))

    el, az = math.radians(camera_elevation_deg), math.radians(camera_azimuth_deg)
    target = np.asarray(OBJECT_REST_M)
    cam_pos = target + camera_distance_m * np.array([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az),
                                                     math.sin(el)])
    assets = [f'<texture name="table_tex" type="2d" builtin="checker" width="64" height="64" '
              f'rgb1="{_fmt(table_rgb[0])}" rgb2="{_fmt(table_rgb[1])}"/>',
              '<material name="table_mat" texture="table_tex" texrepeat="10 10" texuniform="true"/>']
    geoms = []
    for i, gtype in enumerate(part_types):
        name = f"part{i}"
        if int(parts.pattern[i]) == PATTERN_CHECKER:
            assets.append(f'<texture name="{name}_tex" type="2d" builtin="checker" width="64" height="64" '
                          f'rgb1="{_fmt(parts.rgb1[i])}" rgb2="{_fmt(parts.rgb2[i])}"/>')
            repeat = 1.0 / float(parts.cell[i])
            assets.append(f'<material name="{name}_mat" texture="{name}_tex" texrepeat="{repeat:.6g} {repeat:.6g}" '
                          'texuniform="true"/>')
        else:
            assets.append(f'<material name="{name}_mat" rgba="{_fmt(parts.rgb1[i])} 1"/>')
        geoms.append(f'<geom name="{name}" type="{PART_TYPE_NAMES[gtype]}" size="{_fmt(parts.size[i])}" '
                     f'pos="{_fmt(parts.pos[i])}" quat="{_fmt(parts.quat[i])}" material="{name}_mat" mass="0.05"/>')
    xml = f"""<mujoco model="procedural_{int(seed)}">
  <option gravity="0 0 0"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>
    {chr(10).join('    ' + a for a in assets).strip()}
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 2" dir="{_fmt(light.dir)}" ambient="{_fmt(light.ambient)}"
           diffuse="{_fmt(light.diffuse)}"/>
    <geom name="table" type="box" size="{_fmt(TABLE_HALF_SIZE_M)}" pos="0 0 {-TABLE_HALF_SIZE_M[2]}"
          material="table_mat"/>
    <camera name="{VIEW_CAMERA}" pos="{_fmt(cam_pos)}" xyaxes="{_fmt(_camera_axes(cam_pos, target))}"
            fovy="{float(fovy_deg):.6g}"/>
    <body name="{OBJECT_BODY}" pos="{_fmt(target)}">
      <freejoint name="object_free"/>
      {chr(10).join('      ' + g for g in geoms).strip()}
    </body>
  </worldbody>
</mujoco>
"""
    return mujoco.MjModel.from_xml_string(xml)


def object_geom_ids(model) -> np.ndarray:
    """(P,) int32 geom ids of the body "object"'s parts, in part order (an `MjModel` or `mjx.Model`)."""
    from atgjax.sim.scenes import name_id

    body = name_id(model, "body", OBJECT_BODY)
    return np.nonzero(np.asarray(model.geom_bodyid) == body)[0].astype(np.int32)


def dress(mjx_model, data, shading: Shading, geom_ids, parts: Parts, light: Light, object_pos, object_rot):
    """Re-dress a procedural template for one sample (jit/vmap-able): parts, light and object pose.

    Args:
      mjx_model: `mjx.put_model(procedural_scene(..., part_types=T))`; data: its `mjx.Data` after kinematics
        (table and camera poses are kept); shading: `shading_from_model(model)`; geom_ids: (P,) static
        `object_geom_ids(model)`; parts: `Parts` for the P part types T; light: `Light`;
      object_pos: (3,) object origin, world frame, metres; object_rot: (3, 3) object-to-world rotation.

    Returns:
      (mjx_model, data, shading) to pass to `atgjax.sim.render.render`: the parts' geom sizes, world poses
      (x_g = p + R p_g, R_g = R R(q_g)), colours and patterns, and the light replaced.
    """
    idx = jnp.asarray(np.asarray(geom_ids), jnp.int32)
    geom_rot = object_rot @ quat_to_mat(parts.quat)  # (P, 3, 3)
    geom_pos = object_pos[None, :] + parts.pos @ object_rot.T  # (P, 3)
    model = mjx_model.replace(
        geom_size=jnp.asarray(mjx_model.geom_size).at[idx].set(parts.size),
        light_dir=jnp.asarray(mjx_model.light_dir).at[0].set(light.dir),
        light_ambient=jnp.asarray(mjx_model.light_ambient).at[0].set(light.ambient),
        light_diffuse=jnp.asarray(mjx_model.light_diffuse).at[0].set(light.diffuse),
    )
    data = data.replace(geom_xpos=data.geom_xpos.at[idx].set(geom_pos), geom_xmat=data.geom_xmat.at[idx].set(geom_rot))
    shading = Shading(rgb1=shading.rgb1.at[idx].set(parts.rgb1), rgb2=shading.rgb2.at[idx].set(parts.rgb2),
                      pattern=shading.pattern.at[idx].set(parts.pattern), cell=shading.cell.at[idx].set(parts.cell))
    return model, data, shading


__all__ = [
    "Light",
    "OBJECT_BODY",
    "OBJECT_REST_M",
    "PART_TYPES",
    "Parts",
    "VIEW_CAMERA",
    "dress",
    "object_geom_ids",
    "procedural_scene",
    "quat_to_mat",
    "sample_light",
    "sample_parts",
]
