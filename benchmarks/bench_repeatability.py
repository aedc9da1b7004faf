"""Benchmark: feature repeatability across views (issue 14, "features that hold up").

    atgjax bench repeatability [--quick] [--json benchmarks/results/repeatability-<device>-<date>.json]
    python -m benchmarks.bench_repeatability [--quick] [--json OUT] [--weights A.npz,B.npz]
        [--scenes socket,drill,procedural] [--socket-sizes 99,163,227] [--n-seeds 3]

For view pairs (A, B) of one object whose rigid motion A → B is known from the simulator, the hierarchical
features (`atgjax.vision.hierarchical_features`) of both views are traced and matched by
`atgjax.vision.repeatability`: a valid feature of A is *re-found* if its tuple (f5, f4, f3) is a valid feature of
B within 5 mm (10 mm) of A's point mapped through the motion; "id found" drops the distance test; the median
localisation error is over the id-found features. Counts are pooled over the pairs of a case.

The mask fed to the network is the object's renderer segmentation (its body's pixels) dilated by `DILATE_PX`
(the study's 2 px), the point mask the undilated segmentation: the benchmark measures the features, not the
clustering. Images come from the JAX ray caster (`atgjax.sim.render`) as in the studies.

Scenes and motions:
  * "socket": the socket-placement scene as the study sees it (camera `overhead`, fovy 30°, 99 / 163 / 227 px),
    the ratchet held in the right hand at in-hand poses of the paper's grid (`atgjax.sim.make_worlds`): in-plane
    rotations r_θ by 0.1 and 0.2 rad and in-palm translations r_xy by 1 and 2 cm;
  * "drill": the drill scene from the head camera `head_rgbd` at 227 px, the drill yawed further about the
    vertical by 5°, 10°, 20°, 30° and moved by 1 / 2 cm on the table;
  * "procedural": held-out seeds `HELDOUT_SEEDS` of `atgjax.sim.procedural.procedural_scene` (camera "view",
    227 px): yaw 5°–30°, rotations about the camera's optical axis by 0.1 / 0.2 rad, translations of 1 / 2 cm.
    (Training data must not use these seeds.)

Levers (each a case field): weights ("untrained-seed0" = `resolve_weights(None)`, the embedded default;
"untrained-seed1" = the same init with seed 1; every file of --weights / $ATGJAX_REPEAT_WEIGHTS, comma-separated),
N per layer ((3, 3, 3) and (8, 0, 0)), localisation ("guided" = the guided-backprop centroid, the default; "peak" =
the guided map's largest pixel; "cell" = the receptive-field centre of the feature's lowest unit; the last two with
the default weights and the files only), image resolution (socket). References (same pairs):
"random" = random object pixels with random filter ids (chance for the whole test, ≈ 0); "random-pixels" = the
default weights' ids at random object pixels (chance of the distance test alone, given the identity);
"centroid" = the default weights' ids, every feature at the object pixel nearest the silhouette's 2-D centroid (a
"feature" that only tracks the mask's shape: it moves with the object under image-plane motions, not under yaw).
`spread_from_centroid_mm` (each case) = median 3-D distance of the valid features from that centroid point: how
much of the object the features cover (compare "random-pixels", the object's own spread).

There is no speed reference: the JSON's cases carry the metric values (`atgjax.vision.repeatability.as_dict`) and
`ours_s` = seconds per traced view. `--quick` (≈ 2–3 min on the 2-core CPU): the socket scene at 99 px, 6 views.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from benchmarks._common import device_name  # noqa: E402

DILATE_PX = 2  # the study's mask dilation (socket_config clusters.dilate_px)
SOCKET_FOVY_DEG = 30.0  # the study's narrower overhead view (socket_config camera.fovy_deg)
HELDOUT_SEEDS = tuple(range(900_000, 900_008))  # procedural objects the training must never see
TOLERANCES_M = (0.005, 0.01)
ENV_WEIGHTS = "ATGJAX_REPEAT_WEIGHTS"


# ---------------------------------------------------------------- views: (label, motion parameters)

def _socket_views(quick: bool) -> list[tuple[str, tuple[float, float], float]]:
    """(label, r_xy (m), r_θ (rad)) in-hand poses of the ratchet (the paper's grid values)."""
    views = [("nominal", (0.0, 0.0), 0.0), ("rθ+0.1", (0.0, 0.0), 0.1), ("rθ-0.1", (0.0, 0.0), -0.1),
             ("rθ+0.2", (0.0, 0.0), 0.2), ("rxy+1x", (0.01, 0.0), 0.0), ("rxy+2x", (0.02, 0.0), 0.0)]
    if not quick:
        views += [("rθ-0.2", (0.0, 0.0), -0.2), ("rxy+1y", (0.0, 0.01), 0.0), ("rxy+2y", (0.0, 0.02), 0.0)]
    return views


def _socket_pairs(views) -> list[tuple[int, int, str]]:
    """Ordered pairs of views that differ by one pure motion: in-plane 0.1 / 0.2 rad, translation 1 / 2 cm."""
    pairs = []
    for (i, (_, xy_a, th_a)), (j, (_, xy_b, th_b)) in itertools.permutations(enumerate(views), 2):
        d_xy, d_th = np.subtract(xy_b, xy_a), th_b - th_a
        if np.allclose(d_xy, 0) and round(abs(d_th), 3) in (0.1, 0.2):
            pairs.append((i, j, f"in-plane {abs(d_th):.1f} rad"))
        elif abs(d_th) < 1e-9 and np.count_nonzero(np.abs(d_xy) > 1e-9) == 1 and round(np.abs(d_xy).sum(), 3) in (
                0.01, 0.02):
            pairs.append((i, j, f"translation {np.abs(d_xy).sum() * 100:.0f} cm"))
    return pairs


def _free_views(kinds: tuple[str, ...]) -> list[tuple[str, str, float]]:
    """(label, kind, amount) rigid motions of a free object from its start pose: "yaw" (degrees, about world z
    through the object origin), "inplane" (radians, about the camera's optical axis through the origin),
    "tx" / "ty" (metres along world x / y)."""
    views = [("start", "none", 0.0)]
    views += [(f"yaw {d:g}°", "yaw", d) for d in (5.0, 10.0, 20.0, 30.0)]
    if "inplane" in kinds:
        views += [(f"in-plane {r:g} rad", "inplane", r) for r in (0.1, 0.2)]
    views += [("tx 1 cm", "tx", 0.01), ("ty 2 cm", "ty", 0.02)]
    return views


def _free_pairs(views) -> list[tuple[int, int, str]]:
    """Both directions of: each motion from the start, and yaw differences of 5° / 10° / 20° between yawed views."""
    pairs, yaw = [], {i: a for i, (_, k, a) in enumerate(views) if k in ("yaw", "none")}
    for i, (_, kind, amount) in enumerate(views):
        if kind == "none":
            continue
        label = {"yaw": f"yaw {amount:g}°", "inplane": f"in-plane {amount:g} rad",
                 "tx": f"translation {amount * 100:g} cm", "ty": f"translation {amount * 100:g} cm"}[kind]
        pairs += [(0, i, label), (i, 0, label)]
    for (i, a), (j, b) in itertools.permutations(yaw.items(), 2):
        if 0 not in (i, j) and abs(b - a) in (5.0, 10.0, 20.0):
            pairs.append((i, j, f"yaw {abs(b - a):g}°"))
    return pairs


def _rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _free_body_data(model, body: str, camera: str, views):
    """Batched `mjx.Data` of `model` with the free body `body` moved rigidly per view (C MuJoCo kinematics)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from atgjax.sim.scenes import name_id

    b = name_id(model, "body", body)
    adr = int(model.jnt_qposadr[model.body_jntadr[b]])
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    mujoco.mj_camlight(model, d)
    pos0, rot0 = d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()
    optical_axis = -d.cam_xmat[name_id(model, "camera", camera)].reshape(3, 3)[:, 2]
    out = []
    for _, kind, amount in views:
        rot, shift = np.eye(3), np.zeros(3)
        if kind == "yaw":
            rot = _rotation((0, 0, 1), math.radians(amount))
        elif kind == "inplane":
            rot = _rotation(optical_axis, amount)
        elif kind in ("tx", "ty"):
            shift[0 if kind == "tx" else 1] = amount
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (rot @ rot0).reshape(-1))
        dv = mujoco.MjData(model)
        dv.qpos[:] = model.qpos0
        dv.qpos[adr : adr + 3] = pos0 + shift  # rotations about the body origin
        dv.qpos[adr + 3 : adr + 7] = quat
        mujoco.mj_kinematics(model, dv)
        mujoco.mj_camlight(model, dv)
        out.append(mjx.put_data(model, dv))
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *out)


# ---------------------------------------------------------------- scenes

def _scenes(names, quick: bool, socket_sizes, n_seeds: int) -> list[dict]:
    """Scene specs: {name, model, body, camera, sizes, views (labels), pairs, data (batched mjx.Data)}."""
    from mujoco import mjx

    from atgjax.sim.scenes import build_model, name_id
    from atgjax.sim.worlds import Perturbation, make_worlds

    specs = []
    if "socket" in names:
        model = build_model("socket_placement")
        model.cam_fovy[name_id(model, "camera", "overhead")] = SOCKET_FOVY_DEG
        views = _socket_views(quick)
        pert = Perturbation.create([v[1] for v in views], [v[2] for v in views], np.zeros((len(views), 2)))
        data = make_worlds(model, pert).data
        specs.append(dict(name="socket", model=model, body="ratchet", camera="overhead", sizes=tuple(socket_sizes),
                          views=[v[0] for v in views], pairs=_socket_pairs(views), data=data))
    if "drill" in names:
        model = build_model("drill")
        views = _free_views(())
        specs.append(dict(name="drill", model=model, body="drill", camera="head_rgbd", sizes=(227,),
                          views=[v[0] for v in views], pairs=_free_pairs(views),
                          data=_free_body_data(model, "drill", "head_rgbd", views)))
    if "procedural" in names:
        from atgjax.sim.procedural import OBJECT_BODY, PART_TYPES, VIEW_CAMERA, procedural_scene

        views = _free_views(("inplane",))
        for seed in HELDOUT_SEEDS[:n_seeds]:
            model = procedural_scene(seed, part_types=PART_TYPES)  # one part of each type: one layout, one compile
            specs.append(dict(name="procedural", seed=seed, model=model, body=OBJECT_BODY, camera=VIEW_CAMERA,
                              sizes=(99,) if quick else (227,), views=[v[0] for v in views],
                              pairs=_free_pairs(views), data=_free_body_data(model, OBJECT_BODY, VIEW_CAMERA, views)))
    for s in specs:
        s["mjx_model"] = mjx.put_model(s["model"])
        s["body_id"] = name_id(s["model"], "body", s["body"])
    return specs


@functools.lru_cache(maxsize=None)
def _feature_fn(n_per_layer: tuple[int, int, int], localize: str):
    """jit(hierarchical_features) for one view ("guided": production; "peak" / "cell": the reference forms of
    `atgjax._reference.localisation`); the camera is an argument (one compile per image size)."""
    import jax

    from atgjax._reference.localisation import hierarchical_features_variant
    from atgjax.vision.hierarchical import hierarchical_features

    def fn(params, rgb, depth, mask, point_mask, camera):
        if localize == "guided":
            return hierarchical_features(params, rgb, depth, mask, camera, n_per_layer, "caffenet",
                                         point_mask=point_mask)
        return hierarchical_features_variant(params, rgb, depth, mask, camera, n_per_layer, "caffenet",
                                             point_mask=point_mask, localize=localize)

    return jax.jit(fn)


def _render_views(spec, size: int):
    """Per view: rgb, depth, mask (dilated segmentation), point mask, camera, camera pose, object pose."""
    import jax.numpy as jnp

    from atgjax.geometry.camera import depth_to_points
    from atgjax.geometry.masks import dilate
    from atgjax.sim.render import camera_intrinsics, camera_pose, render_batch, visible_geoms
    from atgjax.sim.shading import shading_from_model

    mm, cam = spec["mjx_model"], spec["camera"]
    geoms = visible_geoms(spec["model"], cam, size, size)
    out = render_batch(mm, spec["data"], cam, size, size, shading_from_model(spec["model"]), geoms=geoms)
    seg = out.body_id == spec["body_id"]
    camera = camera_intrinsics(mm, cam, size, size)
    cam_pos, cam_rot = camera_pose(mm, spec["data"], cam)
    points = [depth_to_points(out.depth[i], camera) for i in range(seg.shape[0])]
    views = dict(rgb=out.rgb, depth=out.depth, mask=dilate(seg.astype(jnp.float32), DILATE_PX), point_mask=seg,
                 points=jnp.stack([p for p, _ in points]), point_ok=jnp.stack([ok for _, ok in points]) & seg,
                 camera=camera, cam_pos=cam_pos, cam_rot=cam_rot, obj_pos=spec["data"].xpos[:, spec["body_id"]],
                 obj_rot=spec["data"].xmat[:, spec["body_id"]], object_px=np.asarray(seg.sum((1, 2))))
    views["centroid"] = _silhouette_centroids(views)
    return views


def _silhouette_centroids(views) -> np.ndarray:
    """(V, 3) world point of the object pixel nearest each view's 2-D silhouette centroid (object pixels with
    depth): where a feature that only tracks the mask's shape would sit."""
    from atgjax.geometry import se3

    out = []
    for i in range(views["rgb"].shape[0]):
        ok = np.asarray(views["point_ok"][i])
        rows, cols = np.nonzero(ok)
        k = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
        p = np.asarray(views["points"][i])[rows[k], cols[k]]
        out.append(np.asarray(se3.camera_to_world(p[None], views["cam_pos"][i], views["cam_rot"][i]))[0])
    return np.stack(out).astype(np.float32)


def _spread_m(feats, views) -> list[float]:
    """3-D distances (m) of every valid feature from its view's silhouette-centroid point."""
    d = np.linalg.norm(feats["xyz"] - views["centroid"][:, None, :], axis=-1)
    return d[feats["valid"]].tolist()


def _trace_views(views, params, n_per_layer, localize):
    """Features of every view as numpy: ids (V, K, 3), level (V, K), xyz_world (V, K, 3), valid (V, K); s/view."""
    import jax

    from atgjax.geometry import se3

    fn = _feature_fn(tuple(n_per_layer), localize)
    rows, times = [], []
    with jax.default_matmul_precision("highest"):  # the study's setting: a GPU makes the CPU's feature choices
        for i in range(views["rgb"].shape[0]):
            t = time.perf_counter()
            hf = jax.block_until_ready(fn(params, views["rgb"][i], views["depth"][i], views["mask"][i],
                                          views["point_mask"][i], views["camera"]))
            times.append(time.perf_counter() - t)
            rows.append((hf.ids, hf.level, se3.camera_to_world(hf.xyz, views["cam_pos"][i], views["cam_rot"][i]),
                         hf.valid))
    out = {k: np.stack([np.asarray(r[n]) for r in rows]) for n, k in enumerate(("ids", "level", "xyz", "valid"))}
    return out, times


def _random_views(views, n_per_layer, key_seed: int, keep_ids=None):
    """The references: random filter ids (or `keep_ids`' ids and levels) at random object pixels."""
    import jax

    from atgjax.geometry import se3
    from atgjax.vision.repeatability import random_features

    rows = []
    for i in range(views["rgb"].shape[0]):
        hf = random_features(jax.random.fold_in(jax.random.PRNGKey(key_seed), i), views["point_ok"][i],
                             views["points"][i], tuple(n_per_layer))
        xyz = np.asarray(se3.camera_to_world(hf.xyz, views["cam_pos"][i], views["cam_rot"][i]))
        if keep_ids is None:
            rows.append((np.asarray(hf.ids), np.asarray(hf.level), xyz, np.asarray(hf.valid)))
        else:
            rows.append((keep_ids["ids"][i], keep_ids["level"][i], xyz, keep_ids["valid"][i] & np.asarray(hf.valid)))
    return {k: np.stack([r[n] for r in rows]) for n, k in enumerate(("ids", "level", "xyz", "valid"))}


def _match(feats, views, pairs):
    """`FeatureMatches` (P, K) of all pairs (vmapped `match_features`)."""
    import jax

    from atgjax.vision.repeatability import match_features, motion_between

    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    motion = jax.vmap(motion_between)(views["obj_pos"][a], views["obj_rot"][a], views["obj_pos"][b],
                                      views["obj_rot"][b])
    return jax.vmap(match_features)(feats["ids"][a], feats["level"][a], feats["xyz"][a], feats["valid"][a],
                                    feats["ids"][b], feats["xyz"][b], feats["valid"][b], motion)


def _weights_options(paths) -> list[tuple[str, dict, dict]]:
    import jax

    from atgjax.vision import init_params, params_sha256, resolve_weights

    params, identity = resolve_weights(None, "caffenet", include_fc=False)
    out = [("untrained-seed0" if not identity.get("trained") and identity.get("origin") == "default"
            else f"default ({identity.get('source')})", params, identity)]
    p1 = init_params(jax.random.PRNGKey(1), "caffenet", include_fc=False)
    out.append(("untrained-seed1", p1, {"source": "seeded He init, seed 1 (UNTRAINED)", "sha256": params_sha256(p1),
                                        "trained": False}))
    for path in paths:
        params, identity = resolve_weights(path, "caffenet", include_fc=False)
        out.append((os.path.basename(path), params, identity))
    return out


def main(quick: bool = False, json_out: str | None = None, weights: str | None = None, scenes: str | None = None,
         socket_sizes: str | None = None, n_seeds: int | None = None, localizes: str | None = None) -> dict:
    from atgjax.utils.jaxsetup import enable_compilation_cache
    from atgjax.vision.repeatability import as_dict, summarize

    import jax

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
    t_start = time.perf_counter()
    paths = [p for p in (weights or os.environ.get(ENV_WEIGHTS) or "").split(",") if p.strip()]
    names = tuple((scenes or ("socket" if quick else "socket,drill,procedural")).split(","))
    sizes = tuple(int(s) for s in (socket_sizes or ("99" if quick else "99,163,227")).split(","))
    n_seeds = int(n_seeds if n_seeds is not None else (0 if quick else 3))
    locs = tuple((localizes or ("guided" if quick else "guided,peak,cell")).split(","))
    n_options = ((3, 3, 3), (8, 0, 0))
    options = _weights_options(paths)
    specs = _scenes(names, quick, sizes, n_seeds)
    print(f"[repeatability] {len(specs)} scene(s), weights {[o[0] for o in options]}, set up in "
          f"{time.perf_counter() - t_start:.1f} s", flush=True)

    # Per (scene name, size, config): pooled FeatureMatches over its pairs (procedural seeds pooled).
    pooled: dict[tuple, dict] = {}
    info: dict[tuple, dict] = {}

    def add(key, matches, labels, seconds=None, spread=None):
        entry = pooled.setdefault(key, {"m": [], "labels": [], "s": [], "spread": []})
        entry["m"].append(matches)
        entry["labels"] += labels
        entry["s"] += seconds or []
        entry["spread"] += spread or []

    for spec in specs:
        for size in spec["sizes"]:
            t0 = time.perf_counter()
            views = _render_views(spec, size)
            scene_key = (spec["name"], size)
            info.setdefault(scene_key, {"object_px": [], "n_views": 0, "n_pairs": 0, "seeds": []})
            info[scene_key]["object_px"] += views["object_px"].tolist()
            info[scene_key]["n_views"] += len(spec["views"])
            info[scene_key]["n_pairs"] += len(spec["pairs"])
            if "seed" in spec:
                info[scene_key]["seeds"].append(spec["seed"])
            labels = [p[2] for p in spec["pairs"]]
            print(f"[repeatability] {spec['name']}{' seed %d' % spec['seed'] if 'seed' in spec else ''} {size} px: "
                  f"{len(spec['views'])} views rendered ({time.perf_counter() - t0:.1f} s), object "
                  f"{int(views['object_px'].min())}-{int(views['object_px'].max())} px", flush=True)
            for n_per_layer in n_options:
                for loc in locs:
                    for w_label, params, _ in options:
                        if loc != "guided" and w_label == "untrained-seed1":
                            continue  # other localisations: the default weights and any given files
                        t1 = time.perf_counter()
                        feats, secs = _trace_views(views, params, n_per_layer, loc)
                        add(scene_key + (n_per_layer, loc, w_label), _match(feats, views, spec["pairs"]), labels, secs,
                            _spread_m(feats, views))
                        print(f"[repeatability]   N={n_per_layer} {loc:6s} {w_label}: {time.perf_counter() - t1:.1f} s",
                              flush=True)
                        if loc == "guided" and w_label == options[0][0]:
                            rnd = _random_views(views, n_per_layer, 7, keep_ids=feats)
                            add(scene_key + (n_per_layer, "-", "random-pixels"), _match(rnd, views, spec["pairs"]),
                                labels, spread=_spread_m(rnd, views))
                            cen = dict(feats, xyz=np.broadcast_to(views["centroid"][:, None, :], feats["xyz"].shape))
                            add(scene_key + (n_per_layer, "-", "centroid"), _match(cen, views, spec["pairs"]), labels,
                                spread=_spread_m(cen, views))
                rnd = _random_views(views, n_per_layer, 11)
                add(scene_key + (n_per_layer, "-", "random"), _match(rnd, views, spec["pairs"]), labels,
                    spread=_spread_m(rnd, views))

    cases = []
    for key, entry in pooled.items():
        scene, size, n_per_layer, loc, w_label = key
        m = jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *entry["m"])
        labels = np.array(entry["labels"])
        secs = entry["s"]
        for motion in ["all"] + sorted(set(labels.tolist())):
            sel = np.ones(len(labels), bool) if motion == "all" else labels == motion
            rep = summarize(jax.tree_util.tree_map(lambda x: x[sel], m), TOLERANCES_M)
            row = {"case": f"{scene} {size}px N={list(n_per_layer)} {loc} {w_label} [{motion}]", "size": size,
                   "scene": scene, "resolution_px": size, "n_per_layer": list(n_per_layer), "localize": loc,
                   "weights": w_label, "motion": motion, "n_pairs": int(sel.sum()),
                   "ours_s": float(np.median(secs)) if secs else None,
                   "spread_from_centroid_mm": float(np.median(entry["spread"]) * 1e3) if entry["spread"] else None,
                   "reference": "-" if loc == "-" else "random ids at random object pixels",
                   "reference_s": None, "ratio": None, "compile_s": None}
            row.update(as_dict(rep))
            cases.append(row)
    _print_table(cases)
    scene_info = {f"{k[0]} {k[1]}px": {"n_views": v["n_views"], "n_pairs": v["n_pairs"], "seeds": v["seeds"],
                                       "object_px_median": float(np.median(v["object_px"]))} for k, v in info.items()}
    return _report(cases, json_out, options, scene_info, quick, t_start)


def _report(cases, json_out, options, scene_info, quick, t_start) -> dict:
    """The result dict of DESIGN.md's benchmark convention (name, device, jax_version, date, cases, ...)."""
    import datetime

    import jax

    from atgjax.utils.io import atomic_write_json

    result = {"name": "repeatability", "device": device_name(), "jax_version": jax.__version__,
              "date": datetime.date.today().isoformat(), "cases": cases, "quick": quick,
              "tolerances_m": list(TOLERANCES_M), "dilate_px": DILATE_PX, "scenes": scene_info,
              "weights": {label: {k: ident.get(k) for k in ("source", "sha256", "trained")}
                          for label, _, ident in options},
              "heldout_seeds": list(HELDOUT_SEEDS), "wall_s": time.perf_counter() - t_start}
    if json_out:
        atomic_write_json(json_out, result)
    return result


def _print_table(cases) -> None:
    """Pooled rows (all motions), then per-motion rows of the default configuration."""
    def line(c):
        f = lambda d: " ".join(f"{d[k] * 100:5.1f}" for k in ("conv5", "conv4", "conv3", "all"))  # noqa: E731
        med, spread = c["median_error_mm"]["all"], c["spread_from_centroid_mm"]
        return (f"{c['scene']:<10} {c['resolution_px']:>4} {str(c['n_per_layer']):<10} {c['localize']:<6} "
                f"{c['weights'][:18]:<18} {c['motion'][:18]:<18} {c['n_pairs']:>3} | {f(c['refound_5mm'])} | "
                f"{f(c['refound_10mm'])} | {f(c['id_found'])} | {'-' if med is None else f'{med:5.1f}':>6} | "
                f"{'-' if spread is None else f'{spread:5.1f}':>6}")

    head = (f"{'scene':<10} {'px':>4} {'N':<10} {'loc':<6} {'weights':<18} {'motion':<18} {'P':>3} | "
            f"{'re-found ≤5 mm (%) c5 c4 c3 all':<23} | {'≤10 mm':<23} | {'id found':<23} | err mm | spread")
    print(head)
    for c in cases:
        if c["motion"] == "all":
            print(line(c))
    print()
    print(head)
    for c in cases:
        if c["motion"] != "all" and c["localize"] == "guided" and c["weights"] == "untrained-seed0":
            print(line(c))


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--weights", help=f"comma-separated weights files (default ${ENV_WEIGHTS})")
    ap.add_argument("--scenes", help="comma-separated: socket, drill, procedural")
    ap.add_argument("--socket-sizes", help="comma-separated image sizes of the socket scene, px")
    ap.add_argument("--n-seeds", type=int, help="procedural held-out seeds")
    ap.add_argument("--localize", help="comma-separated: guided, peak, cell")
    a = ap.parse_args()
    main(a.quick, a.json, a.weights, a.scenes, a.socket_sizes, a.n_seeds, a.localize)
