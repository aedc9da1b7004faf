"""Surface colours of the JAX renderers (`atgjax.sim.render`, every caster): one shading model, written once.

A hit on geom g is coloured by the geom's colour (geom rgba, or its material's rgba, or for a checker-textured
material the texture's two colours painted as a 3-D checker of the texture's cell size in the geom's local
frame), times Lambertian lighting from the model's first light: ambient + diffuse · max(0, n·(−l)). Normals are
analytic per primitive (plane, sphere, capsule, ellipsoid, box) and flipped to face the ray; a degenerate or
unknown normal (meshes, height fields) faces the camera. Every vector is in the hit geom's frame, so the same
`shade` serves the per-pixel `mjx.ray` caster and the whole-image caster (`atgjax.sim.raycast`): vectors are
3-tuples of arrays of any common shape (scalars for one ray, (H, W) for an image).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

PATTERN_NONE, PATTERN_CHECKER = 0, 1
# mjtGeom ids of the primitives the renderers shade analytically, in `mjx.ray`'s test order
PLANE, SPHERE, CAPSULE, ELLIPSOID, BOX = 0, 2, 3, 4, 6
TYPE_ORDER = (PLANE, SPHERE, CAPSULE, ELLIPSOID, BOX)


@struct.dataclass
class Shading:
    """Per-geom colours and patterns (host-built from an MjModel by `shading_from_model`).

    Attributes: rgb1, rgb2: (ngeom, 3) in [0, 1]; pattern: (ngeom,) int32 (0 flat, 1 checker); cell: (ngeom,) metres.
    """

    rgb1: jnp.ndarray
    rgb2: jnp.ndarray
    pattern: jnp.ndarray
    cell: jnp.ndarray


def shading_from_model(model) -> Shading:
    """Colours and checker patterns of every geom of a `mujoco.MjModel`, mirroring its materials/textures."""
    import mujoco

    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"model: expected a mujoco.MjModel, got {type(model).__name__}")
    n = model.ngeom
    rgb1 = np.array(model.geom_rgba[:, :3], np.float32)
    rgb2 = rgb1.copy()
    pattern = np.zeros(n, np.int32)
    cell = np.ones(n, np.float32)
    role_rgb = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    for g in range(n):
        mat = model.geom_matid[g]
        if mat < 0:
            continue
        rgb1[g] = rgb2[g] = model.mat_rgba[mat, :3]
        tex = model.mat_texid[mat, role_rgb]
        if tex < 0:
            continue
        w, h, adr, nc = model.tex_width[tex], model.tex_height[tex], model.tex_adr[tex], model.tex_nchannel[tex]
        img = np.asarray(model.tex_data[adr : adr + w * h * nc]).reshape(h, w, nc)[..., :3] / 255.0
        tint = model.mat_rgba[mat, :3]
        rgb1[g], rgb2[g] = img[0, 0] * tint, img[0, w // 2] * tint
        pattern[g] = PATTERN_CHECKER
        # With texuniform, mujoco.Renderer paints one checker cell per 1 / texrepeat metres.
        cell[g] = 1.0 / max(float(model.mat_texrepeat[mat, 0]), 1e-6)
    return Shading(jnp.asarray(rgb1), jnp.asarray(rgb2), jnp.asarray(pattern), jnp.asarray(cell))


def flat_shading(mjx_model) -> Shading:
    """Flat geom / material colours of an `mjx.Model` (no texture): what the renderers use without a `Shading`."""
    matid = jnp.asarray(mjx_model.geom_matid)
    rgba = jnp.where((matid >= 0)[:, None], mjx_model.mat_rgba[jnp.maximum(matid, 0)], mjx_model.geom_rgba)
    return Shading(rgba[:, :3], rgba[:, :3], jnp.zeros((mjx_model.ngeom,), jnp.int32), jnp.ones((mjx_model.ngeom,)))


def scene_light(mjx_model):
    """(unit direction (3,), ambient (3,), diffuse (3,)) of the model's first light (a default top light if none)."""
    if mjx_model.nlight:
        light = mjx_model.light_dir[0]
        ambient, diffuse = mjx_model.light_ambient[0], mjx_model.light_diffuse[0]
    else:
        light, ambient, diffuse = jnp.array([0.0, 0.0, -1.0]), jnp.full(3, 0.3), jnp.full(3, 0.7)
    return light / jnp.linalg.norm(light), ambient, diffuse


def dot3(a, b):
    """a · b of two 3-tuples of arrays."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def normalize3(v):
    """(v / |v| as a 3-tuple, |v|), safe at v = 0."""
    n = jnp.sqrt(dot3(v, v))
    inv = 1.0 / jnp.maximum(n, 1e-12)
    return (v[0] * inv, v[1] * inv, v[2] * inv), n


def local_normal(gtype: int, size, p):
    """Outward normal (3-tuple) of primitive `gtype` (static mjtGeom id) at local point p; size: 3-tuple."""
    if gtype == PLANE:
        one = jnp.ones_like(p[0])
        return (0.0 * one, 0.0 * one, one)
    if gtype == SPHERE:
        return normalize3(p)[0]
    if gtype == CAPSULE:
        return normalize3((p[0], p[1], p[2] - jnp.clip(p[2], -size[1], size[1])))[0]
    if gtype == ELLIPSOID:
        return normalize3(tuple(p[k] / jnp.square(jnp.maximum(size[k], 1e-9)) for k in range(3)))[0]
    if gtype != BOX:
        raise ValueError(f"gtype: expected one of {TYPE_ORDER}, got {gtype}")
    r = [jnp.abs(p[k]) / jnp.maximum(size[k], 1e-9) for k in range(3)]
    ax0 = (r[0] >= r[1]) & (r[0] >= r[2])  # the first maximum, as jnp.argmax
    ax1 = ~ax0 & (r[1] >= r[2])
    ax2 = ~ax0 & ~ax1
    return tuple(jnp.where(ax, jnp.sign(p[k]), 0.0) for k, ax in enumerate((ax0, ax1, ax2)))


def shade(gtype, types, size, p, v, light, ambient, diffuse, pattern, cell, rgb1, rgb2):
    """RGB (..., 3) of hits on primitives, every vector in the hit geom's local frame (module docstring).

    Args:
      gtype: (...) int mjtGeom type of the hit geom; types: the static types that may occur (those of
        `TYPE_ORDER` get their analytic normal, any other type faces the camera).
      size: 3-tuple of (...) geom sizes; p: 3-tuple of (...) hit point, metres; v: 3-tuple of (...) ray
        direction (any length); light: 3-tuple of (...) unit light direction.
      ambient, diffuse: (3,) light colours; pattern: (...) int32 (`PATTERN_CHECKER` or not); cell: (...) checker
        cell, metres; rgb1, rgb2: (..., 3) the geom's colours in [0, 1].

    Returns:
      (..., 3) colour in [0, 1] (callers mask pixels without a hit).
    """
    n = [jnp.zeros_like(p[0])] * 3
    for t in sorted({int(t) for t in types} & set(TYPE_ORDER)):
        nt = local_normal(t, size, p)
        is_type = gtype == t
        n = [jnp.where(is_type, nt[i], n[i]) for i in range(3)]
    vu, _ = normalize3(v)
    nn = jnp.sqrt(dot3(n, n))
    n = [jnp.where(nn > 0.5, n[i], -vu[i]) for i in range(3)]  # degenerate / unknown normal: face the camera
    flip = jnp.where(dot3(n, vu) > 0, -1.0, 1.0)  # the side the ray sees
    cos = flip * dot3(n, light)
    q = [jnp.floor((p[i] - 0.5 * cell * n[i]) / cell) for i in range(3)]  # checker cell, just inside the surface
    odd = jnp.mod(q[0] + q[1] + q[2], 2.0) > 0.5
    checker = (pattern == PATTERN_CHECKER) & odd
    base = jnp.where(checker[..., None], rgb2, rgb1)
    lit = ambient + diffuse * jnp.maximum(0.0, -cos)[..., None]
    return jnp.clip(base * lit, 0.0, 1.0)
