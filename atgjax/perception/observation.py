"""`Observation`: what the robot perceives at one time step (feature clusters, robot frames, force).

The one data model shared by perception (`atgjax.perception.observe`), demonstrations (`atgjax.learn`, where
keyframes are stacked `Observation`s) and the agent loop (`atgjax.agent`).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Observation:
    """What the robot perceives at one keyframe: feature clusters, robot frames, force (a plain pytree).

    Shapes are for one keyframe; stacked keyframes / demonstrations add leading axes (T, ...) / (D, T, ...),
    so a batch of demonstrations can be recorded with `vmap` and split on the host.

    Attributes:
      feature_ids: (C, K, 3) int32 hierarchical feature tuple (f5, f4, f3), -1 below the feature's level.
      feature_level: (C, K) int32 the feature's lowest conv layer (5, 4 or 3).
      feature_response: (C, K) float32 response of the feature's lowest-layer filter.
      feature_xyz: (C, K, 3) float32 world frame, metres.
      feature_uv: (C, K, 2) float32 pixel (u right, v down) in the keyframe's image (for drawings).
      feature_valid: (C, K) bool.
      cluster_valid: (C,) bool: cluster slot c holds an observed feature cluster.
      frame_pos: (R, 3) float32 robot frame origins (names in `Demonstration.frame_names`), world, metres.
      frame_rot: (R, 3, 3) float32 robot frame orientations, world.
      holding: (R,) bool proprioceptive grasp flag: the hand whose palm is frame r is closed on an object.
      force: (3,) float32 forearm load-cell force, body frame, newtons (000 §III-A3).
      force_valid: () bool.
      cam_pos: (3,) float32 camera position, world; cam_rot: (3, 3) camera orientation (MuJoCo cam_xmat).
      rgb: (H, W, 3) float32 in [0, 1] or None; depth: (H, W) metres or None;
      cluster_labels: (H, W) int32 cluster slot per pixel (-1 none) or None.
    """

    feature_ids: jnp.ndarray
    feature_level: jnp.ndarray
    feature_response: jnp.ndarray
    feature_xyz: jnp.ndarray
    feature_uv: jnp.ndarray
    feature_valid: jnp.ndarray
    cluster_valid: jnp.ndarray
    frame_pos: jnp.ndarray
    frame_rot: jnp.ndarray
    holding: jnp.ndarray
    force: jnp.ndarray
    force_valid: jnp.ndarray
    cam_pos: jnp.ndarray
    cam_rot: jnp.ndarray
    rgb: jnp.ndarray | None = None
    depth: jnp.ndarray | None = None
    cluster_labels: jnp.ndarray | None = None

    @property
    def num_clusters(self) -> int:
        return self.feature_ids.shape[-3]

    @property
    def num_features(self) -> int:
        return self.feature_ids.shape[-2]

    @property
    def num_frames(self) -> int:
        return self.frame_pos.shape[-2]
