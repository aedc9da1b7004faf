"""Structural search for mating (000 §III-A5, §IV-A): a spiral in the target's plane with a compliant descent.

The paper's mating edge "incorporates a structural search motion": the controller superimposes a search on the
demonstrated a_RP so that the insertion tolerates the a_VV's residual error. Here the search is a controller for
`atgjax.sim.rollout` (one world, called every `control_every` physics steps) that drives the right hand's three
position-controlled slides and reads only proprioception (the slides' joint positions, i.e. the hand position,
against their targets) and the wrist force / torque sensor (the paper's forearm load cell), as the paper's robot
would:

    start (after the demonstrated seating drop):
      blocked = wrist load (rest − now, along z) > block_n   (the socket rests on something, not on the plate)
      blocked → SEARCH, else → CHECK
    SEARCH  (one spiral point per tick): x, y = centre + spiral[k]; z by a force loop that holds a light press
            `press_n` on the contact (compliant descent: the grasp itself is compliant, so the wrist load, not the
            hand's position, tells where the socket is); the socket drops into place when its axis passes over
            the bolt: the hand falls `drop_m` below its highest point → DESCEND (hold that x, y; the demonstrated
            seating depth); spiral exhausted → GAVE_UP (back to the centre at the contact height: a clean stop)
    DESCEND (`descend_ticks`): press down to the demonstrated seating depth, then CHECK
    CHECK   (`check_ticks` each way): a probe of `wiggle_m` along +x with the press released: seated means the
            vertical load at the seating depth was light (< block_n: nothing but the plate under the socket) and
            the bolt holds the socket back sideways (wrist load along the probe > wiggle_n); a socket beside the
            bolt on the plate, or resting on / jammed against the bolt's top, fails one or the other; → DONE if seated,
            else the search resumes at the next spiral point (GAVE_UP when none is left)

`found` is what the robot believes; the study compares it with the simulator's truth (`atgjax.sim.truth`).
The spiral is Archimedean (r = pitch · θ / 2π) sampled at equal arc length `step_m` up to `radius_m`.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from flax import struct

IDLE, SEARCH, DESCEND, CHECK, DONE, GAVE_UP = 0, 1, 2, 3, 4, 5
MODE_NAMES = ("idle", "search", "descend", "check", "done", "gave_up")


def spiral_offsets(radius_m: float, pitch_m: float, step_m: float) -> np.ndarray:
    """(P, 2) offsets in the plane, metres: an Archimedean spiral from the centre (row 0 = (0, 0)) outwards.

    r(θ) = pitch_m · θ / 2π, points spaced `step_m` apart along the curve (arc length ≈ pitch θ² / 4π), the last at
    r ≤ radius_m. radius_m = 0 gives the centre only (no search).

    Raises:
      ValueError: a negative radius, or a non-positive pitch / step.
    """
    if not radius_m >= 0.0:
        raise ValueError(f"radius_m: expected >= 0 metres, got {radius_m}")
    if not (pitch_m > 0.0 and step_m > 0.0):
        raise ValueError(f"pitch_m, step_m: expected > 0 metres, got {pitch_m}, {step_m}")
    theta_max = 2.0 * math.pi * radius_m / pitch_m
    arc_max = pitch_m * theta_max**2 / (4.0 * math.pi)
    arcs = np.arange(0.0, arc_max + 1e-12, step_m)
    theta = np.sqrt(4.0 * math.pi * arcs / pitch_m)
    r = pitch_m * theta / (2.0 * math.pi)
    return np.stack([r * np.cos(theta), r * np.sin(theta)], axis=-1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Knobs of the spiral search (metres, newtons; a tick is one controller call of `control_every` steps).

    Attributes:
      radius_m: spiral radius (0 = no search: only the seating check runs).
      pitch_m: distance between spiral turns (about 2 × the radial clearance).
      step_m: spacing of the spiral's points along the curve (one point per tick).
      press_n: the contact load the compliant descent holds while searching.
      block_n: a load above this after the seating drop: the socket rests on something (search).
      gain_m_per_n, max_dz_m: the descent's force loop: z target += gain · (load − press_n) per tick, clipped.
      drop_m: the hand fell this far below its highest point of the search: the socket dropped into place.
      wiggle_m, wiggle_n: the seating check moves this far sideways; seated = the load rises above wiggle_n.
      descend_ticks, check_ticks: ticks of the final descent and of each half of the check.
      control_every: physics steps per tick.
    """

    radius_m: float = 0.006
    pitch_m: float = 0.0015
    step_m: float = 0.001
    press_n: float = 4.0
    block_n: float = 3.0
    gain_m_per_n: float = 0.0005
    max_dz_m: float = 0.002
    drop_m: float = 0.005
    wiggle_m: float = 0.003
    wiggle_n: float = 4.5
    descend_ticks: int = 8
    check_ticks: int = 4
    control_every: int = 5

    def __post_init__(self):
        for name in ("pitch_m", "step_m", "press_n", "block_n", "gain_m_per_n", "max_dz_m", "drop_m", "wiggle_m",
                     "wiggle_n"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"search.{name}: expected > 0, got {getattr(self, name)}")
        if not self.radius_m >= 0.0:
            raise ValueError(f"search.radius_m: expected >= 0 metres, got {self.radius_m}")
        for name in ("descend_ticks", "check_ticks", "control_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"search.{name}: expected >= 1, got {getattr(self, name)}")

    @property
    def n_points(self) -> int:
        return int(spiral_offsets(self.radius_m, self.pitch_m, self.step_m).shape[0])

    def max_ticks(self) -> int:
        """Ticks that always suffice: every spiral point, the descent and both halves of the check."""
        return self.n_points + self.descend_ticks + 2 * self.check_ticks + 1


@struct.dataclass
class SearchState:
    """Per-world state of the search (a pytree; batch it for `rollout`).

    Attributes:
      mode: () int32 IDLE / SEARCH / DESCEND / CHECK / DONE / GAVE_UP.
      k: () int32 ticks spent in the current mode.
      centre: (3,) the slides' targets when the search started (x, y: the a_VV's end; z: the seating depth).
      z_top: () the hand's highest z during the search (the contact height), metres (slide coordinates).
      hold: (3,) the slides' targets of the current DESCEND / CHECK phase.
      rest_force: (3,) wrist force with the tool hanging free (before the seating drop), body frame, newtons.
      found: () bool the check found the socket seated; checked: () bool the check ran.
      blocked0: () bool the socket rested on something after the drop (a search was needed).
      points: () int32 spiral points visited (the spiral index).
      rest_torque: (3,) wrist torque with the tool hanging free, body frame, N m.
      check_force, check_torque: (3,) the last check's wrist force / torque minus their rest values.
      descend_load: () the vertical load at the end of the last descent to the seating depth (at the start when no
        search was needed), newtons: a seated socket stands on the plate with the light demonstrated press.
    """

    mode: jnp.ndarray
    k: jnp.ndarray
    centre: jnp.ndarray
    z_top: jnp.ndarray
    hold: jnp.ndarray
    rest_force: jnp.ndarray
    found: jnp.ndarray
    checked: jnp.ndarray
    blocked0: jnp.ndarray
    points: jnp.ndarray
    rest_torque: jnp.ndarray = None
    check_force: jnp.ndarray = None
    check_torque: jnp.ndarray = None
    descend_load: jnp.ndarray = None


@struct.dataclass
class SpiralSearch:
    """The search controller for one hand's x / y / z slides: `(ctrl, state) = search(mjx_model, data, state)`.

    Build with `SpiralSearch.create(model, SearchConfig(...))`; `start(mjx_model, data, rest_force)` after the
    seating drop. In IDLE / DONE / GAVE_UP it leaves `data.ctrl` as it is. It reads the wrist force sensor, so run
    it in a rollout whose `record_every` equals `control_every` (sensors are fresh at every tick).
    """

    slide_qadr: tuple = struct.field(pytree_node=False)  # qpos addresses of the x, y, z slides
    slide_act: tuple = struct.field(pytree_node=False)  # actuator ids of the x, y, z slides
    force_adr: int = struct.field(pytree_node=False)  # sensordata address of the right wrist force sensor
    torque_adr: int = struct.field(pytree_node=False)  # ... and of its torque sensor
    wrist_site: int = struct.field(pytree_node=False)
    body_site: int = struct.field(pytree_node=False)
    descend_ticks: int = struct.field(pytree_node=False)
    check_ticks: int = struct.field(pytree_node=False)
    offsets: jnp.ndarray = None  # (P, 2) spiral, metres
    press_n: jnp.ndarray = None
    block_n: jnp.ndarray = None
    gain: jnp.ndarray = None
    max_dz: jnp.ndarray = None
    drop_m: jnp.ndarray = None
    wiggle_m: jnp.ndarray = None
    wiggle_n: jnp.ndarray = None

    @classmethod
    def create(cls, model, cfg: SearchConfig, side: str = "right") -> SpiralSearch:
        """The search for `side`'s hand of an `mujoco.MjModel` with the robot of `atgjax/sim/assets/robot.xml`."""
        from atgjax.sim.scenes import name_id

        prefix = {"right": "rh", "left": "lh"}.get(side)
        if prefix is None:
            raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
        qadr = tuple(int(model.jnt_qposadr[name_id(model, "joint", f"{prefix}_{a}")]) for a in "xyz")
        act = tuple(int(name_id(model, "actuator", f"{prefix}_{a}")) for a in "xyz")
        sid = name_id(model, "sensor", f"{side}_wrist_force")
        tid = name_id(model, "sensor", f"{side}_wrist_torque")
        f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return cls(qadr, act, int(model.sensor_adr[sid]), int(model.sensor_adr[tid]),
                   int(name_id(model, "site", f"{side}_wrist")),
                   int(name_id(model, "site", "body")), int(cfg.descend_ticks), int(cfg.check_ticks),
                   f32(spiral_offsets(cfg.radius_m, cfg.pitch_m, cfg.step_m)), f32(cfg.press_n), f32(cfg.block_n),
                   f32(cfg.gain_m_per_n), f32(cfg.max_dz_m), f32(cfg.drop_m), f32(cfg.wiggle_m), f32(cfg.wiggle_n))

    def hand(self, data):
        """(q (3,), target (3,)): the slides' positions (proprioception) and their actuator targets, metres."""
        return data.qpos[jnp.asarray(self.slide_qadr)], data.ctrl[jnp.asarray(self.slide_act)]

    def force(self, data, adr=None):
        """(3,) wrist force (or, with adr=torque_adr, torque) in the robot body frame, N (N m), as
        `atgjax.sim.sensors.wrist_force_body`."""
        adr = self.force_adr if adr is None else adr
        f_site = data.sensordata[adr:adr + 3]
        f_world = data.site_xmat[self.wrist_site] @ f_site
        return data.site_xmat[self.body_site].T @ f_world

    def wrist(self, data):
        """(6,) wrist force and torque in the robot body frame (the `rest` argument of a search's start)."""
        return jnp.concatenate([self.force(data), self.force(data, self.torque_adr)])

    def start(self, data, rest_force, rest_torque, enabled=True) -> SearchState:
        """The state right after the seating drop: SEARCH if the socket rests on something, else CHECK.

        Args:
          data: one world's `mjx.Data` after the drop (sensors fresh); rest_force: (3,) the wrist force with
            the tool hanging free, body frame; enabled: () bool, False = IDLE (no search, no check).
        """
        q, target = self.hand(data)
        load = rest_force[2] - self.force(data)[2]  # the support pushing the tool up
        blocked = load > self.block_n
        on = jnp.asarray(enabled)
        mode = jnp.where(on, jnp.where(blocked, SEARCH, CHECK), IDLE).astype(jnp.int32)
        f = jnp.asarray(False)
        return SearchState(mode=mode, k=jnp.asarray(0, jnp.int32), centre=target, z_top=q[2], hold=target,
                           rest_force=jnp.asarray(rest_force, jnp.float32), found=f, checked=f,
                           blocked0=blocked & on, points=jnp.asarray(0, jnp.int32),
                           rest_torque=jnp.asarray(rest_torque, jnp.float32), check_force=jnp.zeros((3,), jnp.float32),
                           check_torque=jnp.zeros((3,), jnp.float32),
                           descend_load=jnp.where(blocked, jnp.inf, load).astype(jnp.float32))

    def __call__(self, mjx_model, data, s: SearchState):
        q, target = self.hand(data)
        force = self.force(data)
        load = s.rest_force[2] - force[2]  # the support pushing the tool up, newtons
        n_points = self.offsets.shape[0]
        mode = s.mode
        is_s, is_d, is_c = mode == SEARCH, mode == DESCEND, mode == CHECK
        # SEARCH: the force loop holds press_n on the contact while x, y walk the spiral (index s.points); a fall
        # below the highest point reached since the search (re)started means the socket went over the bolt
        z_top = jnp.where(is_s, jnp.maximum(s.z_top, q[2]), s.z_top)
        dropped = (s.k > 0) & (q[2] < z_top - self.drop_m)
        p_next = s.points + 1
        exhausted = p_next >= n_points
        dz = jnp.clip(self.gain * (load - self.press_n), -self.max_dz, self.max_dz)
        spiral = jnp.concatenate([s.centre[:2] + self.offsets[jnp.minimum(p_next, n_points - 1)], target[2:] + dz])
        seat_here = jnp.concatenate([q[:2], s.centre[2:]])
        give_up = jnp.concatenate([s.centre[:2], z_top[None]])
        search_mode = jnp.where(dropped, DESCEND, jnp.where(exhausted, GAVE_UP, SEARCH))
        search_target = jnp.where(dropped, seat_here, jnp.where(exhausted, give_up, spiral))
        # DESCEND: the seating depth for descend_ticks, then CHECK around where it went down
        desc_done = s.k + 1 >= self.descend_ticks
        # CHECK: the first half moves wiggle_m along +x with the press released, the second half comes back. Seated =
        # the bolt holds the socket back: the wrist load along the probe rises above wiggle_n (body-frame +x, the
        # sign measured in the socket scene: a socket merely resting on or jammed against the bolt's top is pushed
        # the other way or not at all), decided at the turn; not seated -> the search goes on from the next spiral
        # point (or gives up when it has none left)
        wiggle = s.hold.at[0].add(self.wiggle_m).at[2].add(self.wiggle_m)
        half = s.k + 1 == self.check_ticks
        seated_now = ((force[0] - s.rest_force[0]) > self.wiggle_n) & (s.descend_load < self.block_n)
        found = jnp.where(is_c & half, seated_now, s.found)
        check_done = s.k + 1 >= 2 * self.check_ticks
        after_check = jnp.where(found, DONE, jnp.where(exhausted, GAVE_UP, SEARCH))
        new_mode = jnp.select([is_s, is_d, is_c], [search_mode, jnp.where(desc_done, CHECK, DESCEND),
                                                   jnp.where(check_done, after_check, CHECK)], mode).astype(jnp.int32)
        new_k = jnp.select([is_s, is_d, is_c], [jnp.where(dropped | exhausted, 0, s.k + 1),
                                                jnp.where(desc_done, 0, s.k + 1), jnp.where(check_done, 0, s.k + 1)],
                           s.k).astype(jnp.int32)
        new_target = jnp.select([is_s, is_d, is_c],
                                [search_target, s.hold, jnp.where(s.k < self.check_ticks, wiggle, s.hold)], target)
        active = is_s | is_d | is_c
        ctrl = data.ctrl.at[jnp.asarray(self.slide_act)].set(jnp.where(active, new_target, target))
        resumed = is_c & check_done & (after_check == SEARCH)
        state = s.replace(
            descend_load=jnp.where(is_d & desc_done, load, jnp.where(is_s & dropped, jnp.inf, s.descend_load)),
            mode=new_mode, k=new_k, z_top=jnp.where(resumed, q[2], z_top),
            hold=jnp.where(is_s & dropped, seat_here, s.hold), found=found, checked=s.checked | (is_c & half),
            points=s.points + (is_s & ~dropped & ~exhausted).astype(jnp.int32),
            check_force=jnp.where(is_c & half, force - s.rest_force, s.check_force),
            check_torque=jnp.where(is_c & half, self.force(data, self.torque_adr) - s.rest_torque, s.check_torque))
        return ctrl, state


__all__ = ["CHECK", "DESCEND", "DONE", "GAVE_UP", "IDLE", "MODE_NAMES", "SEARCH", "SearchConfig", "SearchState",
           "SpiralSearch", "spiral_offsets"]
