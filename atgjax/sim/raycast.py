"""Whole-image ray caster for `atgjax.sim.render(method="scan")`: the same rays, hits and shading
as the `mjx.ray` path, without per-pixel (ngeom, ...) intermediates.

Per world, each geom g of a static list gets its camera-to-geom transform once: origin o_g = R_gᵀ (c − x_g) and
direction map M_g = R_gᵀ R_cam (R_g, x_g its world rotation / position, c, R_cam the camera's). A pixel's camera
ray is d = ((u + ½ − cx)/fx, −(v + ½ − cy)/fy, −1) (`Camera.pixel_rays`), so in geom g's frame the ray is
p(t) = o_g + t M_g d and t is directly the depth along the optical axis (d_z = −1). The geoms are tested one after
another (a `lax.scan` per geom type) keeping only the running nearest hit (t, slot): each
test is one fused elementwise pass over (H, W); the winner's local hit point and ray are recomputed afterwards.
Intersections follow `mjx.ray` per primitive (plane, sphere, capsule, ellipsoid, box; same order: by type, then
geom id; the first minimum wins); the winner is coloured by `atgjax.sim.shading.shade` with every vector in the
hit geom's frame (n·l = n_local·(R_gᵀ l)). Meshes / height fields are not supported here (use method="mjx").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.sim.shading import BOX, CAPSULE, ELLIPSOID, PLANE, SPHERE, TYPE_ORDER, dot3, scene_light, shade

MINVAL = 1e-15  # mujoco.mjMINVAL


def _safe_div(num, den):
    return num / (den + MINVAL * (den == 0))


def _quad(a, b, c):
    """Both roots of a x² + 2 b x + c = 0 (inf where no real / negative root), as `mjx.ray._ray_quad`."""
    det = b * b - a * c
    det2 = jnp.sqrt(jnp.maximum(det, 0.0))
    x0, x1 = _safe_div(-b - det2, a), _safe_div(-b + det2, a)
    bad = det < MINVAL
    return jnp.where(bad | (x0 < 0), jnp.inf, x0), jnp.where(bad | (x1 < 0), jnp.inf, x1)


def _hit_plane(size, p, v):
    x = -_safe_div(p[2], v[2])
    valid = (v[2] <= -MINVAL) & (x >= 0)
    for k in (0, 1):
        valid = valid & ((size[k] <= 0) | (jnp.abs(p[k] + x * v[k]) <= size[k]))
    return jnp.where(valid, x, jnp.inf)


def _hit_sphere(size, p, v):
    x0, x1 = _quad(dot3(v, v), dot3(v, p), dot3(p, p) - size[0] * size[0])
    return jnp.where(jnp.isinf(x0), x1, x0)


def _hit_capsule(size, p, v):
    r, h = size[0], size[1]
    x0, x1 = _quad(v[0] * v[0] + v[1] * v[1], v[0] * p[0] + v[1] * p[1], p[0] * p[0] + p[1] * p[1] - r * r)
    x = jnp.where(jnp.isinf(x0), x1, x0)
    x = jnp.where(jnp.abs(p[2] + x * v[2]) <= h, x, jnp.inf)
    vv = dot3(v, v)
    for side in (1.0, -1.0):
        dif = (p[0], p[1], p[2] - side * h)
        y0, y1 = _quad(vv, dot3(v, dif), dot3(dif, dif) - r * r)
        for y in (y0, y1):
            z = p[2] + y * v[2]
            on_cap = z >= h if side > 0 else z <= -h
            x = jnp.where(on_cap & (y < x), y, x)
    return x


def _hit_ellipsoid(size, p, v):
    s = [_safe_div(1.0, size[k] * size[k]) for k in range(3)]
    a = s[0] * v[0] * v[0] + s[1] * v[1] * v[1] + s[2] * v[2] * v[2]
    b = s[0] * v[0] * p[0] + s[1] * v[1] * p[1] + s[2] * v[2] * p[2]
    c = s[0] * p[0] * p[0] + s[1] * p[1] * p[1] + s[2] * p[2] * p[2] - 1.0
    x0, x1 = _quad(a, b, c)
    return jnp.where(jnp.isinf(x0), x1, x0)


def _hit_box(size, p, v):
    best = jnp.inf
    faces = ((1, 2), (0, 2), (0, 1))
    for side in (1.0, -1.0):
        for k in range(3):
            x = _safe_div(size[k] - p[k], v[k]) if side > 0 else -_safe_div(size[k] + p[k], v[k])
            i, j = faces[k]
            ok = (jnp.abs(p[i] + x * v[i]) <= size[i]) & (jnp.abs(p[j] + x * v[j]) <= size[j]) & (x >= 0)
            best = jnp.minimum(best, jnp.where(ok, x, jnp.inf))
    return best


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule, ELLIPSOID: _hit_ellipsoid, BOX: _hit_box}


def cast(mjx_model, data, cam_id: int, fx, fy, cx, cy, width: int, height: int, geoms: tuple[int, ...], shading,
         want_rgb: bool):
    """Ray-cast one world (unbatched) against the static list `geoms` (ids, in `mjx.ray` order): a `lax.scan` per
    geom type over that type's geoms (one small fused loop body per type).

    Returns:
      (rgb (H, W, 3) or None, depth (H, W) metres along the optical axis (0 = no hit), geom_id (H, W) int32 (−1)).
    """
    geoms = tuple(int(g) for g in geoms)
    gtypes = np.asarray(mjx_model.geom_type)[list(geoms)] if geoms else np.zeros(0, np.int32)
    v, u = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32) + 0.5, jnp.arange(width, dtype=jnp.float32) + 0.5,
                        indexing="ij")
    dcam = ((u - cx) / fx, -(v - cy) / fy, -jnp.ones_like(u))
    cam_pos, cam_rot = data.cam_xpos[cam_id], data.cam_xmat[cam_id]
    idx = jnp.asarray(geoms, jnp.int32) if geoms else jnp.zeros((0,), jnp.int32)
    rot = data.geom_xmat[idx]  # (K, 3, 3)
    org = jnp.einsum("kji,kj->ki", rot, cam_pos[None, :] - data.geom_xpos[idx])  # (K, 3) R_gᵀ (c − x_g)
    dmap = jnp.einsum("kji,jl->kil", rot, cam_rot)  # (K, 3, 3) R_gᵀ R_cam
    size = jnp.asarray(mjx_model.geom_size)[idx]
    matid = jnp.asarray(mjx_model.geom_matid)[idx]
    alpha_ok = (matid != -1) | (jnp.asarray(mjx_model.geom_rgba)[idx, 3] != 0)
    alpha_ok &= (matid == -1) | (jnp.asarray(mjx_model.mat_rgba)[jnp.maximum(matid, 0), 3] != 0)

    best = jnp.full((height, width), jnp.inf, jnp.float32)
    slot = jnp.full((height, width), -1, jnp.int32)

    def local_ray(o, m):
        return tuple(m[i, 0] * dcam[0] + m[i, 1] * dcam[1] + m[i, 2] * dcam[2] for i in range(3)), tuple(o)

    def test(carry, k, gtype, o, m, sz, ok):
        best, slot = carry
        d, o = local_ray(o, m)
        t = jnp.where(ok, _HIT[gtype](sz, o, d), jnp.inf)
        closer = t < best
        return jnp.where(closer, t, best), jnp.where(closer, k, slot)

    for gtype in TYPE_ORDER:
        ks = np.nonzero(gtypes == gtype)[0]
        if ks.size == 0:
            continue
        sel = jnp.asarray(ks, jnp.int32)

        def body(carry, xs, gtype=gtype):
            return test(carry, *xs[:1], gtype, *xs[1:]), None

        (best, slot), _ = jax.lax.scan(body, (best, slot), (sel, org[sel], dmap[sel], size[sel], alpha_ok[sel]))
    hit = jnp.isfinite(best)
    depth = jnp.where(hit, best, 0.0)
    s = jnp.maximum(slot, 0)
    gid = jnp.where(hit, idx[s], -1).astype(jnp.int32) if geoms else jnp.full((height, width), -1, jnp.int32)
    if not want_rgb:
        return None, depth, gid
    if not geoms:
        return jnp.zeros((height, width, 3), jnp.float32), depth, gid
    # the winning geom's local ray and hit point (recomputed from its transform: nothing else carried)
    o, m = org[s], dmap[s]  # (H, W, 3), (H, W, 3, 3)
    d = tuple(m[..., i, 0] * dcam[0] + m[..., i, 1] * dcam[1] + m[..., i, 2] * dcam[2] for i in range(3))
    p = tuple(o[..., i] + depth * d[i] for i in range(3))
    return _shade(mjx_model, shading, geoms, gtypes, rot, size, slot, hit, p, d), depth, gid


def _shade(mjx_model, shading, geoms, gtypes, rot, size, slot, hit, p, v):
    """(H, W, 3) colour of each pixel's hit (`atgjax.sim.shading.shade`), in the hit geom's local frame.

    rot (K, 3, 3) and size (K, 3) of the static geom list, slot (H, W) the winner's index into it (-1: none),
    p, v: 3-tuples of (H, W) local hit point and ray of the winner.
    """
    light, ambient, diffuse = scene_light(mjx_model)
    light_local = jnp.einsum("kji,j->ki", rot, light)  # (K, 3) R_gᵀ l
    s = jnp.maximum(slot, 0)
    gid = jnp.asarray(geoms, jnp.int32)[s]
    sz, lg = size[s], light_local[s]
    rgb = shade(jnp.asarray(gtypes, jnp.int32)[s], tuple(int(t) for t in gtypes), (sz[..., 0], sz[..., 1], sz[..., 2]),
                p, v, (lg[..., 0], lg[..., 1], lg[..., 2]), ambient, diffuse, shading.pattern[gid], shading.cell[gid],
                shading.rgb1[gid], shading.rgb2[gid])
    return jnp.where(hit[..., None], rgb, 0.0)


def renderable_geoms(mjx_model, groups) -> tuple[int, ...]:
    """Geom ids `mjx.ray(geomgroup=groups)` can hit, in its test order (by type, then id). Raises ValueError on
    meshes / height fields / SDFs (not in this caster)."""
    gtype = np.asarray(mjx_model.geom_type)
    group = np.asarray(mjx_model.geom_group)
    mask = np.asarray(groups, bool)[np.clip(group, 0, len(groups) - 1)] if len(groups) else np.ones(len(gtype), bool)
    other = mask & ~np.isin(gtype, TYPE_ORDER)
    if np.any(other):
        raise ValueError(f"method: the scan caster supports primitives only; geoms {np.nonzero(other)[0].tolist()} "
                         "are meshes / height fields / SDFs (use method='mjx')")
    return tuple(int(g) for t in TYPE_ORDER for g in np.nonzero(mask & (gtype == t))[0])
