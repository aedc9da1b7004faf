"""Ground truth of the socket-placement task: socket / bolt positions and the geoms of the ratchet's parts.

Sites (see `atgjax.sim.scenes`): `socket_tip` (socket bottom centre, on its axis), `socket_center`,
`ratchet_head`, `bolt_top`, `bolt_base`. A seated socket has its tip on the bolt axis at the plate top, so the
socket-placement error of ICRA'17 §IV-D is `socket_error_m = |socket_tip − seated_socket_target|`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from atgjax.sim.scenes import DIMENSIONS, name_id

SOCKET_HEAD_GEOMS = ("ratchet_head", "ratchet_socket")  # visible geoms of the ratchet head + socket
RATCHET_GEOMS = ("ratchet_handle", "ratchet_head", "ratchet_socket")
BOLT_PLATFORM_GEOMS = ("bolt_plate", "bolt")


def _site(model, data, name):
    return data.site_xpos[..., name_id(model, "site", name), :]


def socket_position(model, data) -> jnp.ndarray:
    """(..., 3) world position of the socket tip (site `socket_tip`), metres."""
    return _site(model, data, "socket_tip")


def bolt_position(model, data) -> jnp.ndarray:
    """(..., 3) world position of the bolt top (site `bolt_top`), metres."""
    return _site(model, data, "bolt_top")


def seated_socket_target(model, data) -> jnp.ndarray:
    """(..., 3) where the socket tip is when seated: on the bolt axis at the plate top (world, metres)."""
    top = bolt_position(model, data)
    drop = DIMENSIONS["bolt_height_above_plate"]
    down = jnp.asarray([0.0, 0.0, drop], top.dtype).reshape((1,) * (top.ndim - 1) + (3,))
    return top - down


def socket_error(model, data) -> jnp.ndarray:
    """(...,) distance socket tip -> seated target, metres (0 = perfectly seated)."""
    return jnp.linalg.norm(socket_position(model, data) - seated_socket_target(model, data), axis=-1)


def is_seated(model, data, tol_m: float = 0.002) -> jnp.ndarray:
    """(...,) bool: the socket tip is within `tol_m` of the seated target (i.e. around the bolt, on the plate)."""
    return socket_error(model, data) <= tol_m


def geom_ids(model, names) -> np.ndarray:
    """(n,) int32 geom ids of the named geoms (host side)."""
    return np.array([name_id(model, "geom", n) for n in names], np.int32)


def socket_head_geom_ids(model) -> np.ndarray:
    """Geom ids of the ratchet head and socket (for "fraction of selected features on the socket head")."""
    return geom_ids(model, SOCKET_HEAD_GEOMS)


__all__ = [
    "BOLT_PLATFORM_GEOMS",
    "RATCHET_GEOMS",
    "SOCKET_HEAD_GEOMS",
    "bolt_position",
    "geom_ids",
    "is_seated",
    "seated_socket_target",
    "socket_error",
    "socket_head_geom_ids",
    "socket_position",
]
