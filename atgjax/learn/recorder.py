"""Recording a demonstration step by step (000 §III-B1: the user marks intermediate steps and names the
demonstration type of each).

Example (the observe function renders the scene and extracts clusters + features, e.g. from `atgjax.sim`):

    >>> rec = Recorder("socket_on_bolt", frame_names, observe)
    >>> rec.keyframe()                       # the start
    >>> ...  # teleoperate: move the socket over the bolt
    >>> rec.keyframe(kind="VV", label="socket on bolt")
    >>> demo = rec.finish()
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from atgjax.learn.demonstration import Demonstration, Observation, Step, check_observation, stack_observations


class Recorder:
    """Collects keyframes and the step types between them, then makes a `Demonstration`.

    Args:
      task: task name; frame_names: robot frame names (order of `Observation.frame_pos`).
      observe: callable returning the current `Observation` (one keyframe); called at each `keyframe()`.
      camera, meta: passed to the `Demonstration`.
    """

    def __init__(self, task: str, frame_names, observe: Callable[[], Observation], *, camera=None,
                 meta: dict | None = None):
        if not callable(observe):
            raise TypeError(f"observe: expected a callable returning an Observation, got {type(observe).__name__}")
        self.task, self.frame_names, self.observe = task, tuple(frame_names), observe
        self.camera, self.meta = camera, dict(meta or {})
        self.observations: list[Observation] = []
        self.steps: list[Step] = []

    def keyframe(self, kind: str | None = None, **step) -> Observation:
        """Mark a keyframe now. The first keyframe takes no `kind`; every later one names the demonstration type
        of the step that led to it ("RV", "RP" or "VV", with `Step`'s options: hand, reference,
        structural_search, search_sigma_m, label). Returns the observation recorded.

        Raises:
          ValueError: `kind` given for the first keyframe or missing for a later one; an observation with no
            feature clusters.
        """
        if not self.observations and kind is not None:
            raise ValueError(f"kind: the first keyframe has no preceding step, got kind={kind!r}")
        if self.observations and kind is None:
            raise ValueError("kind: name the demonstration type of the step that led here ('RV', 'RP' or 'VV')")
        new_step = Step(kind, **step) if kind is not None else None
        obs = jax.tree_util.tree_map(np.asarray, self.observe())
        check_observation(obs, f"keyframe {len(self.observations)}")
        if not np.asarray(obs.cluster_valid).any():
            raise ValueError(f"keyframe {len(self.observations)}: no feature clusters observed")
        self.observations.append(obs)
        if new_step is not None:
            self.steps.append(new_step)
        return obs

    def finish(self) -> Demonstration:
        """The recorded `Demonstration` (needs at least two keyframes)."""
        if len(self.observations) < 2:
            raise ValueError(f"keyframes: a demonstration needs at least 2 keyframes, recorded {len(self.observations)}")
        return Demonstration(self.task, self.frame_names, stack_observations(self.observations), tuple(self.steps),
                             camera=self.camera, meta=self.meta)


def observation_from_features(hf, cluster_valid, frame_pos, frame_rot, cam_pos, cam_rot, *, holding=None,
                              force=None, force_valid=None, rgb=None, depth=None, cluster_labels=None) -> Observation:
    """An `Observation` from per-cluster hierarchical features in the camera frame (traceable: jit / vmap it).

    Args:
      hf: `HierarchicalFeatures` with a leading cluster axis: ids (C, K, 3), level (C, K), response (C, K),
        uv (C, K, 2), xyz (C, K, 3) camera frame, valid (C, K).
      cluster_valid: (C,) bool; frame_pos: (R, 3), frame_rot: (R, 3, 3) world; cam_pos (3,), cam_rot (3, 3)
        the camera's world pose (MuJoCo cam_xpos, cam_xmat).
      holding: (R,) bool (default False); force: (3,) body frame, N (default zeros, force_valid False).

    Returns:
      `Observation` with feature_xyz in the world frame (x_world = cam_rot @ x_cam + cam_pos).
    """
    import jax.numpy as jnp

    r = frame_pos.shape[-2]
    xyz_world = hf.xyz @ jnp.swapaxes(cam_rot, -1, -2) + cam_pos[None, None, :]
    return Observation(
        feature_ids=hf.ids.astype(jnp.int32), feature_level=hf.level.astype(jnp.int32),
        feature_response=hf.response.astype(jnp.float32), feature_xyz=xyz_world.astype(jnp.float32),
        feature_uv=hf.uv.astype(jnp.float32), feature_valid=hf.valid & cluster_valid[:, None],
        cluster_valid=cluster_valid, frame_pos=frame_pos.astype(jnp.float32), frame_rot=frame_rot.astype(jnp.float32),
        holding=jnp.zeros((r,), bool) if holding is None else holding,
        force=jnp.zeros((3,), jnp.float32) if force is None else force.astype(jnp.float32),
        force_valid=jnp.asarray(force is not None if force_valid is None else force_valid),
        cam_pos=cam_pos.astype(jnp.float32), cam_rot=cam_rot.astype(jnp.float32),
        rgb=rgb, depth=depth, cluster_labels=cluster_labels)


def demonstrations_from_batch(keyframes: Observation, task: str, frame_names, steps, *, camera=None,
                              metas=None) -> list[Demonstration]:
    """Split keyframes recorded in batch, leading axes (D, T, ...), into D `Demonstration`s (host side)."""
    n = int(np.shape(keyframes.feature_ids)[0])
    metas = metas or [{} for _ in range(n)]
    host = jax.tree_util.tree_map(np.asarray, keyframes)
    return [Demonstration(task, tuple(frame_names), jax.tree_util.tree_map(lambda x: x[d], host), tuple(steps),
                          camera=camera, meta=dict(metas[d])) for d in range(n)]
