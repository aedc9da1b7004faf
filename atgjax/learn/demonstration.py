"""Keyframed demonstrations: the data model and its versioned, atomic file format (000 §III-B1).

A demonstration is a sequence of keyframes (the intermediate steps the demonstrator marks). Keyframe t holds
an `Observation`; the step between keyframes t and t + 1 holds the demonstration type the user gave (`Step`):
a_RV, a_RP (with its reference frame and optional structural search) or a_VV.

Frames and units: every position is in the **world frame** (z up), metres; rotations are world-frame
rotation matrices (columns = the frame's axes); force is in the robot body frame, newtons.

File format (a folder, no pickle anywhere):
  `<dir>/keyframes.npz`   every `Observation` field stacked over keyframes, key = field name;
  `<dir>/demo.json`       {"format": "atgjax.demonstration", "version": 1, task, frame_names, steps, camera, meta,
                           "arrays_sha256", "shapes"}, written last (its presence commits the demonstration).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.geometry.camera import Camera
from atgjax.perception.observation import Observation
from atgjax.utils import atomic_savez, atomic_write_json, check_array, sha256_file

FORMAT = "atgjax.demonstration"
VERSION = 1
STEP_KINDS = ("RV", "RP", "VV")
RP_REFERENCES = ("end_effector", "body")

_REQUIRED = (
    "feature_ids", "feature_level", "feature_response", "feature_xyz", "feature_uv", "feature_valid",
    "cluster_valid", "frame_pos", "frame_rot", "holding", "force", "force_valid", "cam_pos", "cam_rot",
)
_OPTIONAL = ("rgb", "depth", "cluster_labels")


def make_observation(
    feature_ids, feature_level, feature_response, feature_xyz, feature_valid, frame_pos, *,
    feature_uv=None, cluster_valid=None, frame_rot=None, holding=None, force=None, force_valid=None,
    cam_pos=None, cam_rot=None, rgb=None, depth=None, cluster_labels=None,
) -> Observation:
    """Build and check an `Observation` from host arrays; optional fields get neutral defaults.

    Shapes as in `Observation` (one keyframe). Defaults: uv zeros; cluster_valid = any valid feature;
    frame_rot identity; holding False; force zeros with force_valid False; camera at the origin.

    Raises:
      ValueError / TypeError: a field has the wrong shape or dtype (the message names it).
    """
    ids = np.asarray(feature_ids)
    c, k = ids.shape[:2] if ids.ndim == 3 else (None, None)
    r = np.asarray(frame_pos).shape[0]
    fv = np.asarray(feature_valid, bool)
    obs = Observation(
        feature_ids=ids.astype(np.int32),
        feature_level=np.asarray(feature_level, np.int32),
        feature_response=np.asarray(feature_response, np.float32),
        feature_xyz=np.asarray(feature_xyz, np.float32),
        feature_uv=np.zeros((c, k, 2), np.float32) if feature_uv is None else np.asarray(feature_uv, np.float32),
        feature_valid=fv,
        cluster_valid=fv.any(axis=-1) if cluster_valid is None else np.asarray(cluster_valid, bool),
        frame_pos=np.asarray(frame_pos, np.float32),
        frame_rot=np.tile(np.eye(3, dtype=np.float32), (r, 1, 1)) if frame_rot is None else np.asarray(frame_rot, np.float32),
        holding=np.zeros((r,), bool) if holding is None else np.asarray(holding, bool),
        force=np.zeros((3,), np.float32) if force is None else np.asarray(force, np.float32),
        force_valid=np.asarray(force is not None if force_valid is None else force_valid, bool),
        cam_pos=np.zeros((3,), np.float32) if cam_pos is None else np.asarray(cam_pos, np.float32),
        cam_rot=np.eye(3, dtype=np.float32) if cam_rot is None else np.asarray(cam_rot, np.float32),
        rgb=None if rgb is None else np.asarray(rgb, np.float32),
        depth=None if depth is None else np.asarray(depth, np.float32),
        cluster_labels=None if cluster_labels is None else np.asarray(cluster_labels, np.int32),
    )
    check_observation(obs, "observation")
    return obs


def check_observation(obs: Observation, name: str = "observation", lead: tuple[int, ...] | None = None) -> None:
    """Check the shapes of an `Observation` (with `len(lead)` leading axes when given).

    Raises:
      TypeError: not an `Observation`, or a field of the wrong dtype kind.
      ValueError: shapes that do not agree (the message names the field).
    """
    if not isinstance(obs, Observation):
        raise TypeError(f"{name}: expected an atgjax.learn.Observation, got {type(obs).__name__}")
    nl = 0 if lead is None else len(lead)
    ids = obs.feature_ids
    check_array(f"{name}.feature_ids", ids, ndim=nl + 3, dtype_kind="iu")
    lead_shape = tuple(ids.shape[:nl]) if lead is None else tuple(lead)
    if tuple(ids.shape[:nl]) != lead_shape or ids.shape[-1] != 3:
        raise ValueError(f"{name}.feature_ids: expected shape {lead_shape + ('C', 'K', 3)}, got {tuple(ids.shape)}")
    c, k = ids.shape[nl], ids.shape[nl + 1]
    r = obs.frame_pos.shape[-2] if np.ndim(obs.frame_pos) >= 2 else None
    L = lead_shape
    check_array(f"{name}.feature_level", obs.feature_level, shape=L + (c, k), dtype_kind="iu")
    check_array(f"{name}.feature_response", obs.feature_response, shape=L + (c, k), dtype_kind="f")
    check_array(f"{name}.feature_xyz", obs.feature_xyz, shape=L + (c, k, 3), dtype_kind="f")
    check_array(f"{name}.feature_uv", obs.feature_uv, shape=L + (c, k, 2), dtype_kind="f")
    check_array(f"{name}.feature_valid", obs.feature_valid, shape=L + (c, k), dtype_kind="b")
    check_array(f"{name}.cluster_valid", obs.cluster_valid, shape=L + (c,), dtype_kind="b")
    check_array(f"{name}.frame_pos", obs.frame_pos, shape=L + (r, 3), dtype_kind="f")
    check_array(f"{name}.frame_rot", obs.frame_rot, shape=L + (r, 3, 3), dtype_kind="f")
    check_array(f"{name}.holding", obs.holding, shape=L + (r,), dtype_kind="b")
    check_array(f"{name}.force", obs.force, shape=L + (3,), dtype_kind="f")
    check_array(f"{name}.force_valid", obs.force_valid, shape=L, dtype_kind="b")
    check_array(f"{name}.cam_pos", obs.cam_pos, shape=L + (3,), dtype_kind="f")
    check_array(f"{name}.cam_rot", obs.cam_rot, shape=L + (3, 3), dtype_kind="f")
    if obs.rgb is not None:
        check_array(f"{name}.rgb", obs.rgb, shape=L + (None, None, 3), dtype_kind="f")
    if obs.depth is not None:
        check_array(f"{name}.depth", obs.depth, ndim=nl + 2, dtype_kind="f")
    if obs.cluster_labels is not None:
        check_array(f"{name}.cluster_labels", obs.cluster_labels, ndim=nl + 2, dtype_kind="iu")


def stack_observations(observations: list[Observation]) -> Observation:
    """Stack per-keyframe observations along a new leading axis (T, ...), on the host (NumPy)."""
    if not observations:
        raise ValueError("observations: expected at least one keyframe, got none")
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *observations)


@dataclasses.dataclass(frozen=True)
class Step:
    """The demonstration type of the step from keyframe t to t + 1 (000 §III-B1).

    Attributes:
      kind: "RV" (robot-visual), "RP" (robot-proprioceptive) or "VV" (visual-visual).
      hand: name of the active end effector's palm frame (one of `Demonstration.frame_names`).
      reference: a_RP only: "end_effector" (offsets from the current hand frame) or "body" (from the body frame).
      structural_search: a_RP only: add zero-mean structural search noise N(0, diag(search_sigma_m²)).
      search_sigma_m: standard deviation of that noise per axis, metres.
      label: free text (e.g. "pregrasp", "place socket on bolt").
    """

    kind: str
    hand: str = "right_palm"
    reference: str = "end_effector"
    structural_search: bool = False
    search_sigma_m: float = 0.0
    label: str = ""

    def __post_init__(self):
        if self.kind not in STEP_KINDS:
            raise ValueError(f"kind: expected one of {STEP_KINDS}, got {self.kind!r}")
        if self.reference not in RP_REFERENCES:
            raise ValueError(f"reference: expected one of {RP_REFERENCES}, got {self.reference!r}")
        if self.search_sigma_m < 0:
            raise ValueError(f"search_sigma_m: expected >= 0 metres, got {self.search_sigma_m!r}")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Demonstration:
    """One keyframed demonstration of a task.

    Attributes:
      task: task name; demonstrations of one task must have the same step sequence.
      frame_names: (R,) names of the robot frames, in the order of `Observation.frame_pos`.
      keyframes: `Observation` stacked over the T keyframes (leading axis T), host NumPy arrays.
      steps: T - 1 `Step`s; steps[t] leads from keyframe t to keyframe t + 1.
      camera: intrinsics of the keyframe images (for drawings), or None.
      meta: JSON-able extras (seed, scripted perturbation, ground truth for evaluation; learners never read it).
    """

    task: str
    frame_names: tuple[str, ...]
    keyframes: Observation
    steps: tuple[Step, ...]
    camera: Camera | None = None
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"task: expected a non-empty name, got {self.task!r}")
        object.__setattr__(self, "frame_names", tuple(self.frame_names))
        object.__setattr__(self, "steps", tuple(self.steps))
        object.__setattr__(self, "keyframes", jax.tree_util.tree_map(np.asarray, self.keyframes))
        check_observation(self.keyframes, "keyframes", lead=(np.shape(self.keyframes.feature_ids)[0],))
        n_t = self.num_keyframes
        if n_t < 2:
            raise ValueError(f"keyframes: a demonstration needs at least 2 keyframes, got {n_t}")
        if len(self.steps) != n_t - 1:
            raise ValueError(f"steps: expected {n_t - 1} steps for {n_t} keyframes, got {len(self.steps)}")
        if self.keyframes.frame_pos.shape[1] != len(self.frame_names):
            raise ValueError(
                f"frame_names: {len(self.frame_names)} names for {self.keyframes.frame_pos.shape[1]} robot frames")
        for i, step in enumerate(self.steps):
            if not isinstance(step, Step):
                raise TypeError(f"steps[{i}]: expected a Step, got {type(step).__name__}")
            if step.hand not in self.frame_names:
                raise ValueError(f"steps[{i}].hand: {step.hand!r} is not one of frame_names {self.frame_names}")
        for t in range(n_t):
            if not self.keyframes.cluster_valid[t].any():
                raise ValueError(f"keyframes[{t}]: no feature clusters observed (cluster_valid all False)")

    @property
    def num_keyframes(self) -> int:
        return int(self.keyframes.feature_ids.shape[0])

    def keyframe(self, t: int) -> Observation:
        """The observation of keyframe `t` (unstacked)."""
        if not -self.num_keyframes <= t < self.num_keyframes:
            raise IndexError(f"t: keyframe {t} out of range for {self.num_keyframes} keyframes")
        return jax.tree_util.tree_map(lambda x: x[t], self.keyframes)

    def frame_index(self, name: str) -> int:
        """Index of robot frame `name` in `frame_names`."""
        try:
            return self.frame_names.index(name)
        except ValueError:
            raise ValueError(f"frame name {name!r} is not one of {self.frame_names}") from None

    @property
    def step_kinds(self) -> tuple[str, ...]:
        return tuple(s.kind for s in self.steps)


def save_demonstration(demo: Demonstration, path: str | os.PathLike) -> Path:
    """Save `demo` to the folder `path` (created), atomically: arrays first, then the JSON that names their hash.

    Returns:
      The folder.
    """
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in _fields(demo.keyframes).items() if v is not None}
    npz_path = atomic_savez(folder / "keyframes.npz", arrays)
    cam = None
    if demo.camera is not None:
        cam = {"fx": float(demo.camera.fx), "fy": float(demo.camera.fy), "cx": float(demo.camera.cx),
               "cy": float(demo.camera.cy), "width": demo.camera.width, "height": demo.camera.height}
    header = {
        "format": FORMAT, "version": VERSION, "task": demo.task, "frame_names": list(demo.frame_names),
        "steps": [s.to_json() for s in demo.steps], "camera": cam, "meta": demo.meta,
        "arrays_sha256": sha256_file(npz_path),
        "shapes": {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()},
    }
    atomic_write_json(folder / "demo.json", header)
    return folder


def load_demonstration(path: str | os.PathLike) -> Demonstration:
    """Load a demonstration saved by `save_demonstration`, validating format, version, checksum and shapes.

    Raises:
      FileNotFoundError: the folder or one of its files is missing.
      ValueError: wrong format/version, checksum mismatch (truncated or tampered), missing or mis-shaped arrays.
    """
    folder = Path(path)
    head_path, npz_path = folder / "demo.json", folder / "keyframes.npz"
    for p in (head_path, npz_path):
        if not p.is_file():
            raise FileNotFoundError(f"path: no demonstration file {str(p)!r}")
    try:
        header = json.loads(head_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"path: {str(head_path)!r} is not valid JSON ({e})") from None
    if header.get("format") != FORMAT:
        raise ValueError(f"path: {str(head_path)!r} is not an atgjax demonstration (format {header.get('format')!r})")
    if header.get("version") != VERSION:
        raise ValueError(f"path: demonstration version {header.get('version')!r} is not supported (expected {VERSION})")
    if sha256_file(npz_path) != header.get("arrays_sha256"):
        raise ValueError(f"path: {str(npz_path)!r} does not match its recorded sha256 (truncated or modified)")
    with np.load(npz_path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for key in _REQUIRED:
        if key not in arrays:
            raise ValueError(f"path: keyframes.npz lacks the array {key!r}")
    for key, (shape, dtype) in header.get("shapes", {}).items():
        if key not in arrays or list(arrays[key].shape) != shape or str(arrays[key].dtype) != dtype:
            raise ValueError(f"path: array {key!r} does not have the recorded shape {shape} / dtype {dtype}")
    keyframes = Observation(**{k: arrays.get(k) for k in _REQUIRED + _OPTIONAL})
    cam = header.get("camera")
    camera = None
    if cam is not None:
        camera = Camera(fx=jnp.float32(cam["fx"]), fy=jnp.float32(cam["fy"]), cx=jnp.float32(cam["cx"]),
                        cy=jnp.float32(cam["cy"]), width=int(cam["width"]), height=int(cam["height"]))
    return Demonstration(
        task=header["task"], frame_names=tuple(header["frame_names"]), keyframes=keyframes,
        steps=tuple(Step(**s) for s in header["steps"]), camera=camera, meta=header.get("meta", {}),
    )


def _fields(obs: Observation) -> dict[str, Any]:
    return {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs)}
