"""Pinhole camera model and depth <-> points.

Camera frame convention (as MuJoCo's): x right, y up, the camera looks down -z. Pixel (u, v) has
u to the right and v downwards, with the pixel centre at integer + 0.5 coordinates measured from
the image's top-left corner (so pixel index (row i, col j) has centre (u, v) = (j + 0.5, i + 0.5)).
Depth is the distance along the optical axis in metres (positive), 0 or NaN where missing.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Camera:
    """Pinhole intrinsics. A pytree: fx, fy, cx, cy are array leaves; width, height are static.

    Attributes:
      fx, fy: focal lengths in pixels.
      cx, cy: principal point in pixels (image centre = width / 2, height / 2).
      width, height: image size in pixels (static).
    """

    fx: jnp.ndarray
    fy: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    width: int = struct.field(pytree_node=False)
    height: int = struct.field(pytree_node=False)

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> "Camera":
        """Intrinsics of a MuJoCo camera with vertical field of view `fovy_deg` (degrees), square pixels."""
        if not (0.0 < float(fovy_deg) < 180.0):
            raise ValueError(f"fovy_deg: expected a value in (0, 180) degrees, got {fovy_deg!r}")
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"width/height: expected positive pixel counts, got {width!r} x {height!r}")
        f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(
            fx=jnp.asarray(f, jnp.float32),
            fy=jnp.asarray(f, jnp.float32),
            cx=jnp.asarray(width / 2.0, jnp.float32),
            cy=jnp.asarray(height / 2.0, jnp.float32),
            width=int(width),
            height=int(height),
        )

    @classmethod
    def from_mujoco(cls, model, camera: int | str, width: int, height: int) -> "Camera":
        """Intrinsics of camera `camera` (id or name) of an `mujoco.MjModel` rendered at width x height."""
        import mujoco

        cam_id = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0 or cam_id >= model.ncam:
            raise ValueError(f"camera: no camera {camera!r} in the model (it has {model.ncam})")
        return cls.from_fovy(float(model.cam_fovy[cam_id]), width, height)

    def pixel_rays(self) -> jnp.ndarray:
        """Unit-depth ray directions in the camera frame for every pixel centre: (height, width, 3), z = -1."""
        v, u = jnp.meshgrid(jnp.arange(self.height) + 0.5, jnp.arange(self.width) + 0.5, indexing="ij")
        x = (u - self.cx) / self.fx
        y = -(v - self.cy) / self.fy
        return jnp.stack([x, y, -jnp.ones_like(x)], axis=-1)


def depth_to_points(depth: jnp.ndarray, camera: Camera) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Back-project a depth image to 3-D points in the camera frame.

    Args:
      depth: (H, W) metres along the optical axis; 0 or NaN = missing.
      camera: intrinsics with (height, width) == depth.shape.

    Returns:
      points: (H, W, 3) camera frame, metres (zeros where missing).
      valid: (H, W) bool, True where depth is finite and > 0.
    """
    valid = jnp.isfinite(depth) & (depth > 0)
    d = jnp.where(valid, depth, 0.0)
    points = camera.pixel_rays() * d[..., None]
    return points, valid


def project_points(points_cam: jnp.ndarray, camera: Camera) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Project camera-frame points to pixels.

    Args:
      points_cam: (..., 3) camera frame, metres.

    Returns:
      uv: (..., 2) pixel coordinates (u right, v down; pixel centres at +0.5).
      depth: (...,) metres along the optical axis (positive in front of the camera).
    """
    z = -points_cam[..., 2]
    safe = jnp.where(jnp.abs(z) > 1e-9, z, 1e-9)
    u = camera.fx * points_cam[..., 0] / safe + camera.cx
    v = -camera.fy * points_cam[..., 1] / safe + camera.cy
    return jnp.stack([u, v], axis=-1), z
