"""Perception of one simulated world: render → plane + clusters → features (demonstrations, trials, the agent).

    render (JAX ray caster, `atgjax.sim.render`) → depth → RANSAC table plane → Euclidean clusters →
    dilated cluster masks → hierarchical CNN features per cluster (`atgjax.vision.hierarchical_features`)
    → feature xyz camera → world → `atgjax.perception.Observation` (+ the robot frames)

One function for demonstrations and test trials alike, so both see the world the same way. Unbatched and
jit-able (vmap it over worlds); the static sizes live in `PerceptionConfig`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry import se3
from atgjax.geometry.masks import segment_objects
from atgjax.perception.observation import Observation
from atgjax.sim.render import camera_intrinsics, camera_pose, render
from atgjax.sim.shading import Shading, shading_from_model
from atgjax.sim.sensors import FRAME_INDEX, robot_frames
from atgjax.vision.hierarchical import hierarchical_features


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Static sizes of perception (hashable; changing one recompiles).

    The defaults are the socket study's (`atgjax.studies.socket_config.default_config` reads them from here, so
    there is one set of numbers): 8 conv5 features per cluster (the untrained embedded weights' conv4 / conv3
    tuples do not repeat across views, docs/repeatability.md; the papers' (3, 3, 3) goes with trained weights) and
    a 3 cm clustering distance (joins the palm and the grasped ratchet, 2.1 cm apart, into one tool cluster).

    Attributes:
      camera: camera name in the scene (fixed in the world).
      width, height: image size, pixels (fed to AlexNet at this resolution).
      n_per_layer: (N5, N4, N3) features traced per layer.
      arch: AlexNet variant.
      max_clusters: feature clusters kept (largest first).
      cluster_distance_m, ransac_iters, ransac_threshold_m, dilate_px, min_cluster_px: segmentation knobs.
      pixels_per_chunk: rays cast at a time by the renderer (memory bound).
      features: "cnn" (hierarchical CNN features, the paper's) or "oracle" (a diagnostic: fixed object-frame
        points of the tool and the bolt platform read from the simulator, `ORACLE_POINTS`, as perfectly
        re-identified features; separates the ATG loop's accuracy from the perception's).
      precision: matmul/conv precision of the CNN ("highest": full float32 everywhere, so a GPU reproduces the
        CPU's feature choices: the top-N filter ranking and the trace are discrete decisions that TF32's
        ~1e-3 relative error flips; "default": the backend's fastest, TF32 on recent NVIDIA GPUs).
    """

    camera: str = "overhead"
    width: int = 99
    height: int = 99
    n_per_layer: tuple = (8, 0, 0)
    arch: str = "caffenet"
    max_clusters: int = 2
    cluster_distance_m: float = 0.03
    ransac_iters: int = 64
    ransac_threshold_m: float = 0.005
    dilate_px: int = 2
    min_cluster_px: int = 20
    pixels_per_chunk: int | None = None
    precision: str = "highest"
    features: str = "cnn"

    def __post_init__(self):
        if self.features not in ("cnn", "oracle"):
            raise ValueError(f"features: expected 'cnn' or 'oracle', got {self.features!r}")


# The oracle's features: (body, object-frame points) per cluster slot, tool first (socket_placement scene,
# metres, see atgjax/sim/assets/socket_placement.xml): handle, head, socket centre and tip; bolt top and base,
# plate centre and corners.
ORACLE_POINTS = (
    ("ratchet", ((-0.04, 0.0, 0.007), (0.03, 0.0, 0.007), (0.09, 0.0, 0.007), (0.13, 0.0, 0.01),
                 (0.13, 0.02, 0.01), (0.13, -0.02, 0.01), (0.13, 0.0, -0.03), (0.13, 0.0, -0.0465))),
    ("bolt_platform", ((0.0, 0.0, 0.030), (0.0, 0.0, 0.010), (-0.05, 0.0, 0.010), (0.05, 0.05, 0.010),
                       (0.05, -0.05, 0.010), (-0.05, 0.05, 0.010), (-0.05, -0.05, 0.010), (0.05, 0.0, 0.010))),
)


@struct.dataclass
class PerceptionParams:
    """Array inputs of perception shared by every world (a pytree: never recompiles when contents change).

    Attributes:
      cnn: AlexNet parameters (conv1..conv5).
      shading: per-geom colours / patterns for the renderer.
      oracle_body: (C,) int32 body ids of the oracle's clusters (`ORACLE_POINTS` by default: C = 2; -1 if the
        scene lacks the body);
      oracle_local: (C, 8, 3) their object-frame points (used only with `PerceptionConfig.features="oracle"`).
    """

    cnn: dict
    shading: Shading
    oracle_body: jnp.ndarray | None = None
    oracle_local: jnp.ndarray | None = None


@struct.dataclass
class View:
    """What one observation saw, for pictures and the socket-head statistics (not used by the controller).

    Attributes:
      rgb: (H, W, 3) in [0, 1]; geom_id: (H, W) int32 renderer segmentation (-1 none);
      labels: (H, W) int32 cluster slot per pixel (-1 none).
    """

    rgb: jnp.ndarray
    geom_id: jnp.ndarray
    labels: jnp.ndarray


def observe(mjx_model, data, params: PerceptionParams, key, cfg: PerceptionConfig, holding=True):
    """Observe one world.

    Args:
      mjx_model: `mjx.Model` of the scene; data: one world's `mjx.Data` (after forward/step).
      params: `PerceptionParams`.
      key: PRNG key for RANSAC.
      cfg: `PerceptionConfig` (static).
      holding: () bool, the right hand holds a tool (the proprioceptive grasp flag).

    Returns:
      (Observation with C = cfg.max_clusters clusters of K features each, feature xyz in the world frame;
       View of the image).
    """
    out = render(mjx_model, data, cfg.camera, cfg.width, cfg.height, params.shading, cfg.pixels_per_chunk)
    camera = camera_intrinsics(mjx_model, cfg.camera, cfg.width, cfg.height)
    cam_pos, cam_rot = camera_pose(mjx_model, data, cfg.camera)
    seg = segment_objects(out.depth, camera, key, max_clusters=cfg.max_clusters, n_iters=cfg.ransac_iters,
                          plane_threshold=cfg.ransac_threshold_m, cluster_distance=cfg.cluster_distance_m,
                          min_size=cfg.min_cluster_px, dilate_px=cfg.dilate_px)

    def one_cluster(mask, c):
        return hierarchical_features(params.cnn, out.rgb, out.depth, mask, camera, tuple(cfg.n_per_layer), cfg.arch,
                                     point_mask=seg.labels == c)

    if cfg.features == "oracle":
        n_oracle = int(params.oracle_body.shape[0])  # `perception_params(..., oracle_points=)`'s clusters
        if cfg.max_clusters != n_oracle:
            raise ValueError(f"cfg.max_clusters: the oracle has {n_oracle} clusters, got {cfg.max_clusters}")
        ids, level, response, xyz_world, uv, valid = _oracle_features(data, params, camera, cam_pos, cam_rot)
        cluster_valid = jnp.any(valid, axis=-1)
    else:
        with jax.default_matmul_precision(cfg.precision):  # read at trace time: sets the CNN's conv precision
            hf = jax.vmap(one_cluster)(seg.masks, jnp.arange(cfg.max_clusters))
        ids, level, response, uv = hf.ids, hf.level, hf.response, hf.uv
        xyz_world = se3.camera_to_world(hf.xyz, cam_pos, cam_rot)
        valid = hf.valid & seg.cluster_valid[:, None]
        cluster_valid = seg.cluster_valid
    frame_pos, frame_rot = robot_frames(mjx_model, data)
    holding_flags = jnp.zeros((frame_pos.shape[0],), bool).at[FRAME_INDEX["right_palm"]].set(jnp.asarray(holding))
    obs = Observation(
        feature_ids=ids, feature_level=level, feature_response=response,
        feature_xyz=jnp.where(valid[..., None], xyz_world, 0.0), feature_uv=uv, feature_valid=valid,
        cluster_valid=cluster_valid & jnp.any(valid, axis=-1), frame_pos=frame_pos, frame_rot=frame_rot,
        holding=holding_flags, force=jnp.zeros((3,), jnp.float32), force_valid=jnp.asarray(False),
        cam_pos=cam_pos, cam_rot=cam_rot)
    return obs, View(rgb=out.rgb, geom_id=out.geom_id, labels=seg.labels)


def perception_params(model, cnn_params, oracle_points=ORACLE_POINTS) -> PerceptionParams:
    """`PerceptionParams` for an `mujoco.MjModel` and AlexNet parameters (host side).

    oracle_points: the oracle's clusters, ((body name, ((x, y, z) object frame, metres) * K), ...), tool first
    (default `ORACLE_POINTS`; every cluster the same K)."""
    import mujoco

    bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b, _ in oracle_points], np.int32)
    local = np.array([pts for _, pts in oracle_points], np.float32)
    return PerceptionParams(cnn=cnn_params, shading=shading_from_model(model), oracle_body=jnp.asarray(bodies),
                            oracle_local=jnp.asarray(local))


def _oracle_features(data, params: PerceptionParams, camera, cam_pos, cam_rot):
    """Ground-truth features (diagnostic): `ORACLE_POINTS` in the world, ids (100 c + k, -1, -1), level 5."""
    from atgjax.geometry.camera import project_points

    body = jnp.maximum(params.oracle_body, 0)
    pos, rot = data.xpos[body], data.xmat[body].reshape(-1, 3, 3)  # (C, 3), (C, 3, 3)
    xyz = pos[:, None, :] + jnp.einsum("cij,ckj->cki", rot, params.oracle_local)
    c, k = xyz.shape[:2]
    ids = jnp.stack([100 * jnp.arange(c)[:, None] + jnp.arange(k)[None, :],
                     jnp.full((c, k), -1), jnp.full((c, k), -1)], axis=-1).astype(jnp.int32)
    valid = jnp.broadcast_to((params.oracle_body >= 0)[:, None], (c, k))
    uv, _ = project_points(se3.world_to_camera(xyz.reshape(-1, 3), cam_pos, cam_rot), camera)
    return ids, jnp.full((c, k), 5, jnp.int32), jnp.ones((c, k), jnp.float32), xyz, uv.reshape(c, k, 2), valid


def features_on_geoms(uv, valid, geom_id, geom_ids) -> np.ndarray:
    """Which features lie on the given geoms according to the renderer's segmentation (host side).

    Args:
      uv: (..., K, 2) pixels; valid: (..., K) bool; geom_id: (H, W) segmentation of the same image;
      geom_ids: geoms that count (e.g. the socket head's).

    Returns:
      (..., K) bool: valid and the pixel under uv shows one of `geom_ids`.
    """
    uv = np.asarray(uv)
    h, w = np.asarray(geom_id).shape
    col = np.clip(np.floor(uv[..., 0]).astype(int), 0, w - 1)
    row = np.clip(np.floor(uv[..., 1]).astype(int), 0, h - 1)
    hit = np.isin(np.asarray(geom_id)[row, col], np.asarray(geom_ids))
    return hit & np.asarray(valid, bool)
