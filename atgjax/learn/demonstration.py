"""Keyframed demonstrations: the data model and its versioned, atomic file format (000 §III-B1).

A demonstration is a sequence of keyframes (the intermediate steps the demonstrator marks). Keyframe t holds
an `Observation`; the step between keyframes t and t + 1 holds the demonstration type the user gave (`Step`):
a_RV, a_RP (with its reference frame and optional structural search) or a_VV.

Frames and units: every position is in the **world frame** (z up), metres; rotations are world-frame
rotation matrices (columns = the frame's axes); force is in the robot body frame, newtons.

File format (a folder, no pickle anywhere):
  `<dir>/keyframes.npz`   every `Observation` field stacked over keyframes, key = field name (`keyframes.b.npz`
                          instead after an overwrite: the two slots alternate, see `save_demonstration`);
  `<dir>/demo.json`       {"format": "atgjax.demonstration", "version": 1, task, frame_names, steps, camera, meta,
                           "arrays_sha256", "shapes", "arrays_file", "header_sha256"}, written last (its rename
                           commits the demonstration); "arrays_file" names the slot holding the arrays,
                           "header_sha256" is the digest of the rest (files without either still load).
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

from atgjax.geometry.camera import Camera
from atgjax.perception.observation import Observation
from atgjax.utils import atomic_savez, atomic_write_json, check_array, sha256_bytes, sha256_file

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


ARRAY_FILES = ("keyframes.npz", "keyframes.b.npz")  # the two slots a demonstration's arrays alternate between


def save_demonstration(demo: Demonstration, path: str | os.PathLike) -> Path:
    """Save `demo` to the folder `path` (created), atomically: arrays first, then the JSON that names their file
    and hash (its rename commits the demonstration).

    Overwriting a saved demonstration writes the new arrays to the slot file the current demo.json does not name
    (`ARRAY_FILES`), so a crash or kill at any moment leaves the previous demonstration loadable; the stale slot
    is removed after the commit.

    Returns:
      The folder.
    """
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    current = None
    try:  # the slot the committed demonstration uses (never overwritten before the new demo.json is in place)
        current = json.loads((folder / "demo.json").read_bytes().decode("utf-8")).get("arrays_file", ARRAY_FILES[0])
    except (OSError, ValueError, AttributeError):
        pass
    name = ARRAY_FILES[1] if current == ARRAY_FILES[0] else ARRAY_FILES[0]
    arrays = {k: np.asarray(v) for k, v in _fields(demo.keyframes).items() if v is not None}
    npz_path = atomic_savez(folder / name, arrays)
    cam = None
    if demo.camera is not None:
        cam = {"fx": float(demo.camera.fx), "fy": float(demo.camera.fy), "cx": float(demo.camera.cx),
               "cy": float(demo.camera.cy), "width": demo.camera.width, "height": demo.camera.height}
    header = {
        "format": FORMAT, "version": VERSION, "task": demo.task, "frame_names": list(demo.frame_names),
        "steps": [s.to_json() for s in demo.steps], "camera": cam, "meta": demo.meta,
        "arrays_sha256": sha256_file(npz_path),
        "shapes": {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()},
        "arrays_file": name,
    }
    header["header_sha256"] = _header_digest(header)
    atomic_write_json(folder / "demo.json", header)
    (folder / ARRAY_FILES[1 - ARRAY_FILES.index(name)]).unlink(missing_ok=True)
    return folder


def _header_digest(header: dict) -> str:
    """SHA-256 of the header's canonical JSON without its own "header_sha256" (so an edit of demo.json that
    leaves valid JSON, a flipped digit of a step's search_sigma_m say, is still refused)."""
    body = {k: v for k, v in header.items() if k != "header_sha256"}
    return sha256_bytes(json.dumps(body, sort_keys=True, separators=(",", ":")).encode("utf-8"))


class DemonstrationError(ValueError):
    """A demonstration folder cannot be loaded (missing or unreadable files, wrong format or version, checksum
    mismatch, missing / extra / mis-shaped arrays, NaN where a value must be finite, senseless header fields);
    the message names the file and what is wrong, on one line."""


class DemonstrationNotFoundError(DemonstrationError, FileNotFoundError):
    """The demonstration folder or one of its files is missing (or is not what it should be: a file where the
    folder should be, a folder where a file should be); also a FileNotFoundError."""


_HEADER_KEYS = {"format", "version", "task", "frame_names", "steps", "camera", "meta", "arrays_sha256", "shapes"}
_STEP_FIELDS = {"kind": str, "hand": str, "reference": str, "structural_search": bool, "search_sigma_m": float,
                "label": str}
# fields that must be finite: where the named mask is True (None: everywhere). depth may be NaN (missing).
_FINITE = {"feature_response": "feature_valid", "feature_xyz": "feature_valid", "feature_uv": "feature_valid",
           "frame_pos": None, "frame_rot": None, "force": "force_valid", "cam_pos": None, "cam_rot": None,
           "rgb": None}


def _one_line(err: BaseException, limit: int = 200) -> str:
    text = " ".join(str(err).split())
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and bool(np.isfinite(x))


def _check_header(header, where: str) -> None:
    if not isinstance(header, dict):
        raise DemonstrationError(f"{where}: expected a JSON object, got {type(header).__name__}")
    if header.get("format") != FORMAT:
        raise DemonstrationError(f"{where}: not an atgjax demonstration (format {header.get('format')!r})")
    version = header.get("version")
    if not (isinstance(version, int) and not isinstance(version, bool) and version == VERSION):
        raise DemonstrationError(f"{where}: demonstration version {version!r} is not supported (expected {VERSION})")
    keys = set(header) - {"header_sha256", "arrays_file"}  # files written before these have neither
    if keys != _HEADER_KEYS:
        raise DemonstrationError(f"{where}: header keys missing {sorted(_HEADER_KEYS - keys)}, unexpected "
                                 f"{sorted(keys - _HEADER_KEYS)}")
    if "header_sha256" in header and header["header_sha256"] != _header_digest(header):
        raise DemonstrationError(f"{where}: header checksum mismatch (demo.json edited or corrupt)")
    if not isinstance(header["task"], str) or not header["task"]:
        raise DemonstrationError(f"{where}: task {header['task']!r} is not a non-empty name")
    names = header["frame_names"]
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise DemonstrationError(f"{where}: frame_names {names!r} is not a list of names")
    if not isinstance(header["steps"], list):
        raise DemonstrationError(f"{where}: steps is a {type(header['steps']).__name__}, expected a list")
    for i, step in enumerate(header["steps"]):
        if not isinstance(step, dict) or not set(step) <= set(_STEP_FIELDS) or "kind" not in step:
            raise DemonstrationError(f"{where}: steps[{i}] is {step!r}, expected an object with 'kind' and some of "
                                     f"{sorted(_STEP_FIELDS)}")
        for key, typ in _STEP_FIELDS.items():
            if key in step and not (_number(step[key]) if typ is float else
                                    (isinstance(step[key], typ) and not (typ is not bool and isinstance(step[key], bool)))):
                raise DemonstrationError(f"{where}: steps[{i}].{key} is {step[key]!r}, expected "
                                         f"{'a finite number' if typ is float else typ.__name__}")
    cam = header["camera"]
    if cam is not None:
        keys = {"fx", "fy", "cx", "cy", "width", "height"}
        if not (isinstance(cam, dict) and set(cam) == keys and all(_number(cam[k]) for k in ("fx", "fy", "cx", "cy"))
                and cam["fx"] > 0 and cam["fy"] > 0
                and all(isinstance(cam[k], int) and not isinstance(cam[k], bool) and 0 < cam[k] <= 1 << 16
                        for k in ("width", "height"))):
            raise DemonstrationError(f"{where}: camera {cam!r} is not {{fx, fy > 0, cx, cy finite; width, height "
                                     f"positive integers}}")
    if not isinstance(header["meta"], dict):
        raise DemonstrationError(f"{where}: meta is a {type(header['meta']).__name__}, expected a JSON object")
    if header.get("arrays_file", ARRAY_FILES[0]) not in ARRAY_FILES:
        raise DemonstrationError(f"{where}: arrays_file {header.get('arrays_file')!r} is not one of {ARRAY_FILES}")
    if not isinstance(header["arrays_sha256"], str):
        raise DemonstrationError(f"{where}: arrays_sha256 is {header['arrays_sha256']!r}, expected a hex SHA-256")
    shapes = header["shapes"]
    if not (isinstance(shapes, dict) and all(
            isinstance(v, list) and len(v) == 2 and isinstance(v[0], list) and isinstance(v[1], str)
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in v[0]) for v in shapes.values())):
        raise DemonstrationError(f"{where}: shapes is not {{array name: [[sizes...], dtype]}}")


def load_demonstration(path: str | os.PathLike) -> Demonstration:
    """Load a demonstration saved by `save_demonstration`, validating format, version, checksum and shapes.

    Raises:
      DemonstrationNotFoundError (a DemonstrationError and a FileNotFoundError): the folder or one of its files
        is missing (or a file stands where the folder should be, a folder where a file should be).
      DemonstrationError (a ValueError): unreadable or non-UTF-8 JSON; wrong format/version; header fields
        missing, unexpected or of the wrong type; checksum mismatch (truncated or tampered); arrays missing,
        unexpected, mis-shaped, of the wrong dtype or with NaN/inf where values must be finite. The message names
        the file.
    """
    folder = Path(path)
    head_path = folder / "demo.json"
    if not folder.is_dir():
        what = "is a file, expected a demonstration folder" if folder.exists() else "no such demonstration folder"
        raise DemonstrationNotFoundError(f"{folder}: {what}")

    def need_file(p: Path) -> None:
        if not p.is_file():
            raise DemonstrationNotFoundError(f"{p}: {'is a folder, expected a file' if p.is_dir() else 'missing'} "
                                             f"(no demonstration file)")

    need_file(head_path)
    try:
        header = json.loads(head_path.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise DemonstrationError(f"{head_path}: is not valid UTF-8 JSON ({_one_line(e)})") from None
    _check_header(header, str(head_path))
    npz_path = folder / header.get("arrays_file", ARRAY_FILES[0])
    need_file(npz_path)
    if sha256_file(npz_path) != header["arrays_sha256"]:
        raise DemonstrationError(f"{npz_path}: does not match its recorded sha256 (truncated or modified)")
    try:
        f = np.load(npz_path, allow_pickle=False)
    except Exception as e:  # BadZipFile, pickled data refused, ...
        raise DemonstrationError(f"{npz_path}: not a readable .npz ({_one_line(e)})") from None
    if not isinstance(f, np.lib.npyio.NpzFile):
        raise DemonstrationError(f"{npz_path}: a single .npy array, not an .npz of keyframe arrays")
    try:
        with f:
            arrays = {k: f[k] for k in f.files}
    except Exception as e:  # CRC / zlib errors, MemoryError for a header claiming a huge shape, ...
        raise DemonstrationError(f"{npz_path}: not a readable .npz ({_one_line(e)})") from None
    missing = [k for k in _REQUIRED if k not in arrays]
    unknown = sorted(set(arrays) - set(_REQUIRED) - set(_OPTIONAL))
    if missing or unknown:
        raise DemonstrationError(f"{npz_path}: arrays missing {missing}, unexpected {unknown}")
    shapes = header["shapes"]
    if set(shapes) != set(arrays):
        raise DemonstrationError(f"{head_path}: shapes lists {sorted(shapes)}, but the file holds {sorted(arrays)}")
    for key, (shape, dtype) in shapes.items():
        if list(arrays[key].shape) != shape or str(arrays[key].dtype) != dtype:
            raise DemonstrationError(f"{npz_path}: array {key!r} is {arrays[key].dtype}{list(arrays[key].shape)}, "
                                     f"not the recorded shape {shape} / dtype {dtype}")
    keyframes = Observation(**{k: arrays.get(k) for k in _REQUIRED + _OPTIONAL})
    try:
        check_observation(keyframes, "keyframes", lead=(np.shape(keyframes.feature_ids)[0],)
                          if np.ndim(keyframes.feature_ids) else None)
        for key, mask in _FINITE.items():
            v = arrays.get(key)
            if v is None or v.dtype.kind != "f":
                continue
            m = np.ones(v.shape, bool) if mask is None else np.broadcast_to(
                arrays[mask].reshape(arrays[mask].shape + (1,) * (v.ndim - arrays[mask].ndim)), v.shape)
            if not np.all(np.isfinite(v[m])):
                raise ValueError(f"keyframes.{key}: NaN or inf values" + (f" where {mask} is True" if mask else ""))
        if "depth" in arrays and np.isinf(arrays["depth"]).any():
            raise ValueError("keyframes.depth: inf values (missing depth is 0 or NaN)")
        cam = header["camera"]
        camera = None
        if cam is not None:
            camera = Camera(fx=jnp.float32(cam["fx"]), fy=jnp.float32(cam["fy"]), cx=jnp.float32(cam["cx"]),
                            cy=jnp.float32(cam["cy"]), width=int(cam["width"]), height=int(cam["height"]))
        return Demonstration(
            task=header["task"], frame_names=tuple(header["frame_names"]), keyframes=keyframes,
            steps=tuple(Step(**s) for s in header["steps"]), camera=camera, meta=header["meta"],
        )
    except (ValueError, TypeError) as e:  # the data model's own checks (shapes, dtypes, steps, frame names)
        raise DemonstrationError(f"{folder}: {' '.join(str(e).split())}") from None


def _fields(obs: Observation) -> dict[str, Any]:
    return {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs)}
