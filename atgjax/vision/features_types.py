"""The `HierarchicalFeatures` pytree: the output of the hierarchical CNN feature trace (ICRA'17 §III-A)."""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class HierarchicalFeatures:
    """A fixed-size set of hierarchical CNN features of one feature cluster.

    K = N5 + N5*N4 + N5*N4*N3 slots (39 for N = 3); slot order is the tree's breadth-first order.

    Attributes:
      ids: (K, 3) int32 filter tuple (f5, f4, f3), -1 below the feature's level.
      level: (K,) int32 the feature's lowest conv layer (5, 4 or 3).
      response: (K,) float32 maximum partial derivative of the lowest-layer filter
        (the conv5 activation for conv5-level features).
      uv: (K, 2) float32 pixel location (u right, v down) of the guided-backprop mean.
      xyz: (K, 3) float32 3-D point at `uv`, camera frame, metres.
      valid: (K,) bool: the feature exists (non-zero response, valid depth).
    """

    ids: jnp.ndarray
    level: jnp.ndarray
    response: jnp.ndarray
    uv: jnp.ndarray
    xyz: jnp.ndarray
    valid: jnp.ndarray

    @property
    def num_slots(self) -> int:
        return self.ids.shape[-2]
