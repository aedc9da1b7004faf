"""The aspects of an observation's clusters: feature clusters → `atgjax.aspects.Aspect` (one per cluster).

The aspect memory (`atgjax.aspects.AspectBank`) of a task and every observation it is compared with must use
one convention; this is it: feature positions and the location frames (the paper's shoulders and palms,
`atgjax.aspects.DEFAULT_LOCATION_FRAMES`) in the world frame, no force, no proprioceptive entries.
"""

from __future__ import annotations

import jax.numpy as jnp

from atgjax.aspects import DEFAULT_LOCATION_FRAMES, Aspect
from atgjax.perception.observation import Observation
from atgjax.sim.sensors import FRAME_INDEX

LOCATION_FRAMES = DEFAULT_LOCATION_FRAMES  # aspects' location descriptor: the paper's shoulders and palms


def observation_aspects(obs: Observation) -> Aspect:
    """Aspects (C stacked) of one observation's clusters; world frame for xyz and the location frames.

    Args:
      obs: one time step's `Observation` (C clusters of K features; `obs.frame_pos` indexed by
        `atgjax.sim.sensors.FRAME_INDEX`).

    Returns:
      `Aspect` with a leading (C,) axis (invalid features carry ids -1 and response 0).
    """
    idx = jnp.asarray([FRAME_INDEX[n] for n in LOCATION_FRAMES])
    c = obs.feature_ids.shape[0]
    frames = jnp.broadcast_to(obs.frame_pos[idx][None], (c, idx.shape[0], 3))
    w = obs.feature_valid.astype(jnp.float32)
    pts = jnp.where(obs.feature_valid[..., None], obs.feature_xyz, 0.0)  # invalid slots may hold anything
    centroid = jnp.sum(pts, axis=1) / jnp.maximum(jnp.sum(w, axis=1), 1.0)[:, None]
    return Aspect(
        ids=jnp.where(obs.feature_valid[..., None], obs.feature_ids, -1), level=obs.feature_level,
        response=jnp.where(obs.feature_valid, obs.feature_response, 0.0),
        xyz=jnp.where(obs.feature_valid[..., None], obs.feature_xyz, 0.0),
        valid=obs.feature_valid, centroid=centroid, frames_xyz=frames, frames_valid=jnp.ones(frames.shape[:2], bool),
        force=jnp.zeros((c, 3)), force_valid=jnp.zeros((c,), bool), proprio=jnp.zeros((c, 0, 3)),
        proprio_valid=jnp.zeros((c, 0), bool))
