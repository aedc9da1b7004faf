"""MuJoCo scenes of the papers' tasks: `build_model(name)` and their documented dimensions.

Every scene shares `assets/robot.xml`: a table (top at z = 0.75 m) and a torso with two floating hands
standing in for Robonaut-2. The robot faces +x; world z is up.

Simplifications (documented, deliberate):
  * Each arm is a floating hand: 3 slide joints (world x, y, z) then 3 hinge joints (palm x, y, z, applied in
    that order, R = Rx·Ry·Rz) on the body `<side>_hand`, all driven by position actuators whose zero is the
    home pose in the XML. R2's 7-DoF arm is replaced by a reach limit: the controllers keep the palm inside a
    sphere of radius `REACH_RADIUS_M` around the shoulder site (`atgjax.actions.controllers`).
  * Fingers (index, middle, thumb) have one closing hinge each (0 = open, +1.4 rad = closed).
  * Hands and fingers have gravity compensation (R2's arm controllers); tools do not, so their weight loads
    the wrist force sensor (`<side>_wrist_force`, site `<side>_wrist` in the palm body).
  * The grasp of the socket-placement study is a weld equality `grasp` between `right_palm` and `ratchet`
    at the (perturbed) in-hand pose; `atgjax.sim.worlds` sets it per world.
  * Contacts are limited to what the task measures (contype/conaffinity): socket-placement simulates only the
    socket's 6 ring capsules + cap sphere against the bolt capsule and an invisible plane at the plate top.
  * Collision geometry is boxes, capsules, spheres and planes only: MJX has no cylinder-box collisions and
    `mjx.ray` does not see cylinders. Collision-only geoms are in group 3 with alpha 0 (never rendered).

Socket/bolt (socket_placement, ratchet_task): the socket's collision ring is 6 capsules of radius 4.5 mm
whose axes lie on a circle of radius 11.5 mm, so the inner radius is 7.0 mm; the bolt is a vertical capsule of
radius 6.0 mm, so the radial clearance of the seated socket over the bolt is 1.0 mm. The bolt top is 20 mm
above the plate; the socket is 25.5 mm deep (ring bottom to cap), so a seated socket rests on the plate with
its tip (site `socket_tip`) at the plate top, on the bolt axis.

Ratchet task (ratchet_task): the tool holder (mocap `tool_holder`) is a base of 8 x 6 x 4.5 cm with two posts whose
inner faces are 32 mm apart (the 24 mm handle lies between them on the base, its grip point 52 mm above the holder
origin). The bolt platform's plate collides (invisible box, touched only by the socket's ring) and carries a nut that
turns on the hinge `bolt_turn` about the bolt axis, driven through six spring-loaded lugs (capsules of radius 0.4 mm,
8 mm tall, on the ring's 11.5 mm circle, sliding 9.7 mm along axes tilted 15 deg): a ratchet, see
`atgjax.sim.ratchet`. The engagement is by contact (no socket-nut equality switched on and off by the step loop),
so every `mj_step` / `mjx.step` tightens and a socket pulled off the bolt stops turning it. Contact bits: the ring
capsules have contype 1 | 4; the plate box and the lugs conaffinity 4 only, so nothing else (handle, cap sphere,
fingers) is tested against them.
"""

from __future__ import annotations

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent / "assets"

SCENES = ("socket_placement", "ratchet_task", "drill")

TABLE_TOP_Z_M = 0.75
REACH_RADIUS_M = 0.75  # palm reach sphere around each shoulder site

# Documented dimensions (metres). tests/test_sim_scenes.py checks them against the compiled models.
DIMENSIONS = {
    "table_top_z": TABLE_TOP_Z_M,
    "plate_top_z": 0.76,
    "plate_half_size_xy": 0.06,
    "bolt_radius": 0.006,
    "bolt_height_above_plate": 0.020,
    "socket_ring_radius": 0.0115,
    "socket_ring_capsule_radius": 0.0045,
    "socket_inner_radius": 0.0070,
    "socket_radial_clearance": 0.0010,
    "socket_depth": 0.0255,
    "socket_tip_in_ratchet": (0.13, 0.0, -0.0465),
    "ratchet_handle_half_size": (0.075, 0.012, 0.007),
    "ratchet_head_half_size": (0.025, 0.022, 0.010),
    "grasp_nominal_pos_in_palm": (0.0, 0.0, -0.018),
    "handle_width": 0.024,  # ratchet handle across its y axis (2 x 12 mm box half-size)
    # open gap across the palm (y) between the index/middle capsules (axes at +30 mm, radius 7 mm) and the thumb
    # capsule (axis at -30 mm, radius 8 mm): 60 - 7 - 8 = 45 mm (drill.xml's header comment says 4.4 cm)
    "finger_opening": 0.045,
    "drill_handle_width": 0.034,  # drill handle's larger horizontal extent (its x: 2 x 17 mm; y is 30 mm)
    "palm_half_size": (0.045, 0.035, 0.010),
    "reach_radius": REACH_RADIUS_M,
    # ratchet_task: tool holder (holder frame = the mocap body's, z up), the ratchet resting in it, the nut's lugs
    "holder_base_half_size": (0.04, 0.03, 0.0225),
    "holder_post_half_size": (0.03, 0.005, 0.015),
    "holder_post_top_z": 0.075,  # posts' top above the holder origin
    "holder_slot_half_width": 0.016,  # half the gap between the posts' inner faces (posts at y = +-21 mm, 5 mm thick)
    "ratchet_handle_center_in_ratchet": (0.03, 0.0, 0.0),  # handle box centre in the ratchet (grip point) frame
    "ratchet_rest_z_in_holder": 0.052,  # grip point above the holder origin, handle flat on the base (45 + 7 mm)
    "nut_lug_circle_radius": 0.0115,  # lug axes on the socket ring's circle, around the bolt axis
    "nut_lug_radius": 0.0004,
    "nut_lug_height": 0.008,  # lug top above the plate top (at its upper limit)
    "nut_lug_travel": 0.00973,  # slide range along the tilted axis: (8 + 0.4 + 1 mm) / cos 15 deg
}

# Nominal poses in the XML (world frame, metres).
HAND_HOME_M = {"right": (0.45, -0.15, 0.90), "left": (0.45, 0.25, 0.90)}
SHOULDER_M = {"right": (0.0, -0.25, 1.25), "left": (0.0, 0.25, 1.25)}
BOLT_PLATFORM_HOME_M = {"socket_placement": (0.6, -0.15, 0.75), "ratchet_task": (0.62, -0.05, 0.75)}

# Camera names (all scenes).
HEAD_CAMERA = "head_rgbd"
OVERHEAD_CAMERA = "overhead"


def scene_path(name: str) -> Path:
    """Path of scene `name`'s MJCF file."""
    if name not in SCENES:
        raise ValueError(f"name: expected one of {SCENES}, got {name!r}")
    return ASSETS_DIR / f"{name}.xml"


def build_model(name: str, max_contact_points: int | None = None):
    """Compile scene `name` ("socket_placement", "ratchet_task" or "drill") to a `mujoco.MjModel`.

    Args:
      max_contact_points: MJX only (C MuJoCo ignores it): keep the K deepest of the scene's potential contacts
        per step (the MJCF custom numeric `max_contact_points`), so the constraint solver has 4K contact rows
        instead of 4 per potential contact (socket_placement: 20 potential, 80 rows, + 12 weld / limit rows). Exact while at most K
        contacts penetrate at once (contacts with positive distance carry no force); None = all contacts.

    Raises:
      ValueError: unknown scene name or a non-positive max_contact_points.
    """
    import mujoco

    if max_contact_points is None:
        return mujoco.MjModel.from_xml_path(str(scene_path(name)))
    if int(max_contact_points) <= 0:
        raise ValueError(f"max_contact_points: expected a positive count or None, got {max_contact_points!r}")
    spec = mujoco.MjSpec.from_file(str(scene_path(name)))
    spec.add_numeric(name="max_contact_points", data=[float(int(max_contact_points))], size=1)
    return spec.compile()


def name_id(model, kind: str, name: str) -> int:
    """Id of the named object (`kind` one of "body", "geom", "site", "joint", "actuator", "camera", "sensor",
    "equality") in an `mujoco.MjModel` or `mjx.Model`.

    Raises:
      ValueError: no such object.
    """
    import mujoco

    obj = getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}")
    if isinstance(model, mujoco.MjModel):
        idx = mujoco.mj_name2id(model, obj, name)
    else:
        from mujoco import mjx

        idx = mjx.name2id(model, obj, name)
    if idx is None or idx < 0:
        raise ValueError(f"{kind} {name!r}: not in the model")
    return int(idx)


def hand_joint_names(side: str) -> tuple[str, ...]:
    """Joint (= actuator) names of one hand, in actuator order: x, y, z, rx, ry, rz, index, middle, thumb."""
    if side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
    p = "rh" if side == "right" else "lh"
    return tuple(f"{p}_{j}" for j in ("x", "y", "z", "rx", "ry", "rz", "index", "middle", "thumb"))


ARM_JOINTS = slice(0, 6)  # within hand_joint_names(side): the floating-hand "arm" (3 slide + 3 hinge)
WRIST_JOINTS = slice(3, 6)
FINGER_JOINTS = slice(6, 9)

__all__ = [
    "ARM_JOINTS",
    "ASSETS_DIR",
    "BOLT_PLATFORM_HOME_M",
    "DIMENSIONS",
    "FINGER_JOINTS",
    "HAND_HOME_M",
    "HEAD_CAMERA",
    "OVERHEAD_CAMERA",
    "REACH_RADIUS_M",
    "SCENES",
    "SHOULDER_M",
    "TABLE_TOP_Z_M",
    "WRIST_JOINTS",
    "build_model",
    "hand_joint_names",
    "name_id",
    "scene_path",
]
