"""Loader for the Washington RGB-D Objects dataset (Lai et al., ICRA'11) in its distributed layout.

Layout (the cropped "rgbd-dataset" release, plus the per-frame turntable angles)::

    ROOT/<category>/<category>_<instance>/<category>_<instance>_<video>_<frame>_crop.png       RGB, 8-bit
                                          ..._depthcrop.png  depth, uint16 millimetres, 0 = missing
                                          ..._maskcrop.png   object mask, 8-bit (non-zero = object)
                                          ..._loc.txt        "x,y": top-left pixel of the crop in the 640x480 frame
                                          ..._pose.txt       turntable angle in degrees (every 5th frame only)

Videos 1, 2 and 4 are the 30°, 45° and 60° camera elevations. Category names may contain underscores
("food_bag"); the instance, video and frame numbers are the last three numeric fields.

Nothing here unpickles anything: images are read with Pillow, text files are parsed as numbers.
Paper 001 §IV-A: "We preprocessed the depth images to fill in empty values with the values of the closest
pixels" -- `fill_missing_depth`.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np

# Washington videos -> camera elevation above the turntable plane, degrees.
VIDEO_ELEVATION_DEG = {1: 30.0, 2: 45.0, 4: 60.0}
# Kinect intrinsics the dataset's own tools use (640x480 frame, focal length 570.3 px).
KINECT_FOCAL_PX = 570.3
KINECT_SIZE = (640, 480)

_KINDS = ("crop", "depthcrop", "maskcrop", "loc", "pose")
_NAME_RE = re.compile(
    r"^(?P<category>[A-Za-z0-9_\-]+?)_(?P<instance>\d+)_(?P<video>\d+)_(?P<frame>\d+)_"
    r"(?P<kind>crop|depthcrop|maskcrop|loc|pose)\.(?P<ext>png|txt)$"
)
_EXT = {"crop": "png", "depthcrop": "png", "maskcrop": "png", "loc": "txt", "pose": "txt"}


class WashingtonFormatError(ValueError):
    """A file of the dataset is missing, misnamed or unreadable; the message names the file, on one line."""


class WashingtonNotFoundError(WashingtonFormatError, FileNotFoundError):
    """The dataset root is not a folder, or holds no frames at all; also a FileNotFoundError."""


# Crops are cut from a 640x480 Kinect frame; anything far larger is not a crop (and a PNG header can claim
# gigapixels: Pillow would try to allocate them). The text files hold one or two numbers.
MAX_IMAGE_SIDE_PX = 8192
MAX_TEXT_BYTES = 4096


@dataclasses.dataclass(frozen=True)
class FrameRecord:
    """Where one frame's files are (host-side index entry; nothing is read yet).

    Attributes:
      category, instance, video, frame: the name fields; `object_id` = "<category>_<instance>".
      elevation_deg: camera elevation of the video (30, 45, 60), NaN for other videos.
      paths: kind ("crop", "depthcrop", "maskcrop", "loc", "pose") -> file path; "pose" absent when unlabelled.
    """

    category: str
    instance: int
    video: int
    frame: int
    elevation_deg: float
    paths: dict

    @property
    def object_id(self) -> str:
        return f"{self.category}_{self.instance}"

    @property
    def labelled(self) -> bool:
        return "pose" in self.paths

    @property
    def name(self) -> str:
        return f"{self.category}_{self.instance}_{self.video}_{self.frame}"


@dataclasses.dataclass(frozen=True)
class WashingtonFrame:
    """One loaded frame.

    Attributes:
      record: its `FrameRecord`.
      rgb: (H, W, 3) float32 in [0, 1].
      depth: (H, W) float32 metres along the optical axis; holes filled from the nearest valid pixel
        when loaded with `fill_depth=True` (else 0 where missing).
      depth_valid: (H, W) bool, True where the sensor gave a depth (before filling).
      mask: (H, W) bool object mask (all True when the file is absent and `require_mask=False`).
      loc: (2,) int (x, y) of the crop's top-left pixel in the full 640x480 frame.
      angle_deg: turntable angle in degrees, None when the frame is unlabelled.
    """

    record: FrameRecord
    rgb: np.ndarray
    depth: np.ndarray
    depth_valid: np.ndarray
    mask: np.ndarray
    loc: np.ndarray
    angle_deg: float | None


@dataclasses.dataclass(frozen=True)
class WashingtonIndex:
    """The scan of a dataset root.

    Attributes:
      root: the folder scanned.
      records: frames found, sorted by (category, instance, video, frame).
      skipped: human-readable notes about what was left out (unlabelled frames when labelled_only,
        incomplete frames when not strict).
    """

    root: Path
    records: tuple
    skipped: tuple

    def objects(self) -> list[str]:
        return sorted({r.object_id for r in self.records})


def parse_name(filename: str) -> dict:
    """Split a dataset file name into its fields.

    Returns:
      {"category", "instance", "video", "frame", "kind"}.

    Raises:
      WashingtonFormatError: the name does not follow `<category>_<instance>_<video>_<frame>_<kind>.<ext>`.
    """
    m = _NAME_RE.match(filename)
    if m is None or _EXT[m.group("kind")] != m.group("ext"):
        raise WashingtonFormatError(
            f"file name {filename!r}: expected '<category>_<instance>_<video>_<frame>_<kind>.<ext>' with kind in "
            f"{', '.join(k + '.' + _EXT[k] for k in _KINDS)}"
        )
    return {
        "category": m.group("category"),
        "instance": int(m.group("instance")),
        "video": int(m.group("video")),
        "frame": int(m.group("frame")),
        "kind": m.group("kind"),
    }


def scan_dataset(
    root: str | os.PathLike,
    *,
    categories=None,
    objects=None,
    videos=(1, 2, 4),
    labelled_only: bool = True,
    strict: bool = True,
) -> WashingtonIndex:
    """Index the frames under `root` without reading any image.

    Args:
      root: the dataset folder (the one holding the category folders).
      categories: category names to keep (None = all).
      objects: object ids "<category>_<instance>" to keep (None = all).
      videos: video numbers to keep (1, 2, 4 = 30°, 45°, 60°).
      labelled_only: keep only frames with a `_pose.txt` (the protocol's frames); others go to `skipped`.
      strict: raise on malformed names and incomplete frames; with False they are noted in `skipped`.

    Raises:
      WashingtonNotFoundError (a WashingtonFormatError and a FileNotFoundError): `root` is not a folder, or
        holds no frames at all.
      WashingtonFormatError: (strict) a file name does not parse, a file sits in the wrong object folder,
        or a frame lacks its crop, depthcrop or loc file.
    """
    root = Path(root)
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "no such folder"
        raise WashingtonNotFoundError(f"root: {str(root)!r} {what} (expected ROOT/<category>/<category>_<instance>/)")
    keep_videos = {int(v) for v in videos}
    skipped: list[str] = []
    groups: dict[tuple, dict] = {}
    for cat_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        if categories is not None and cat_dir.name not in categories:
            continue
        for obj_dir in sorted(p for p in cat_dir.iterdir() if p.is_dir()):
            if objects is not None and obj_dir.name not in objects:
                continue
            for path in sorted(obj_dir.iterdir()):
                if not path.is_file() or path.name.startswith("."):
                    continue
                try:
                    fields = parse_name(path.name)
                    if f"{fields['category']}_{fields['instance']}" != obj_dir.name or fields["category"] != cat_dir.name:
                        raise WashingtonFormatError(
                            f"{path}: name says object {fields['category']}_{fields['instance']}, "
                            f"but it sits in {cat_dir.name}/{obj_dir.name}/"
                        )
                except WashingtonFormatError as err:
                    if strict:
                        raise WashingtonFormatError(f"{path}: {err}") from None
                    skipped.append(str(err))
                    continue
                if fields["video"] not in keep_videos:
                    continue
                key = (fields["category"], fields["instance"], fields["video"], fields["frame"])
                groups.setdefault(key, {})[fields["kind"]] = path
    records = []
    for key in sorted(groups):
        paths = groups[key]
        category, instance, video, frame = key
        name = f"{category}_{instance}_{video}_{frame}"
        missing = [k for k in ("crop", "depthcrop", "loc") if k not in paths]
        if missing:
            if labelled_only and "pose" not in paths:
                skipped.append(f"{name}: unlabelled (no _pose.txt)")
                continue
            folder = paths[next(iter(paths))].parent
            msg = f"frame {name}: missing " + ", ".join(str(folder / f"{name}_{k}.{_EXT[k]}") for k in missing)
            if strict:
                raise WashingtonFormatError(msg)
            skipped.append(msg)
            continue
        if labelled_only and "pose" not in paths:
            skipped.append(f"{name}: unlabelled (no _pose.txt)")
            continue
        records.append(
            FrameRecord(category, instance, video, frame, VIDEO_ELEVATION_DEG.get(video, float("nan")), dict(paths))
        )
    if not records and not skipped:
        raise WashingtonNotFoundError(f"root: no Washington RGB-D frames found under {str(root)!r}")
    return WashingtonIndex(root=root, records=tuple(records), skipped=tuple(skipped))


def _read_png(path: Path, what: str) -> np.ndarray:
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size check below refuses them
            with Image.open(path) as im:
                if max(im.size) > MAX_IMAGE_SIDE_PX or min(im.size) < 1:
                    raise WashingtonFormatError(f"{path}: the {what} image claims {im.size[0]}x{im.size[1]} pixels "
                                                f"(a crop is at most {MAX_IMAGE_SIDE_PX} px a side)")
                im.load()
                if what == "depth":
                    if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                        raise WashingtonFormatError(f"{path}: depth image must be 16-bit (millimetres), got mode "
                                                    f"{im.mode!r}")
                    arr = np.asarray(im).astype(np.int64)
                elif what == "rgb":
                    arr = np.asarray(im.convert("RGB"))
                else:
                    arr = np.asarray(im.convert("L"))
    except WashingtonFormatError:
        raise
    except FileNotFoundError:
        raise WashingtonFormatError(f"{path}: file is missing") from None
    except Exception as err:  # UnidentifiedImageError, OSError (truncated), SyntaxError (bad chunk), ValueError,
        # DecompressionBombError, MemoryError, struct / zlib errors from damaged streams
        text = " ".join(str(err).split())[:200]
        raise WashingtonFormatError(f"{path}: cannot read the {what} image ({type(err).__name__}: {text})") from None
    return arr


def _read_numbers(path: Path, count: int, what: str, bound: float) -> list[float]:
    try:
        if path.stat().st_size > MAX_TEXT_BYTES:
            raise WashingtonFormatError(f"{path}: {path.stat().st_size} bytes is not a {what} file")
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise WashingtonFormatError(f"{path}: file is missing") from None
    except (OSError, UnicodeDecodeError) as err:
        raise WashingtonFormatError(f"{path}: cannot read the {what} file ({type(err).__name__}: {err})") from None
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count or not all(np.isfinite(values)) or not all(abs(v) <= bound for v in values):
        shown = " ".join(text.strip().split())[:60]
        raise WashingtonFormatError(f"{path}: expected {count} finite number(s) within +-{bound:g} for the {what}, "
                                    f"got {shown!r}")
    return values


def fill_missing_depth(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid depth pixels with the depth of the nearest valid pixel (Euclidean, in pixels).

    Args:
      depth: (H, W) depth, any unit.
      valid: (H, W) bool, True where `depth` is measured.

    Returns:
      (H, W) float32 copy of `depth` with every invalid pixel replaced; all zeros if nothing is valid.
    """
    from scipy import ndimage

    depth = np.asarray(depth, np.float32)
    valid = np.asarray(valid, bool)
    if depth.ndim != 2 or valid.shape != depth.shape:
        raise ValueError(f"depth/valid: expected matching (H, W) arrays, got {depth.shape} and {valid.shape}")
    if valid.all():
        return depth.copy()
    if not valid.any():
        return np.zeros_like(depth)
    # distance_transform_edt returns, for every pixel, the index of the nearest zero of its input; feeding
    # ~valid makes the valid pixels the zeros, so each hole gets the index of its nearest measured pixel.
    _, (ii, jj) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return depth[ii, jj]


def load_frame(record: FrameRecord, *, fill_depth: bool = True, require_mask: bool = True) -> WashingtonFrame:
    """Read one frame's images and text files.

    Args:
      record: from `scan_dataset`.
      fill_depth: fill depth holes from the nearest valid pixel (the paper's preprocessing).
      require_mask: raise when `_maskcrop.png` is absent (else the whole crop counts as object).

    Raises:
      WashingtonFormatError: a file is missing, a folder, unreadable, not the expected kind of image (depth not
        16-bit), larger than MAX_IMAGE_SIDE_PX, or its size disagrees with the RGB crop; a loc / pose file that
        is not 2 / 1 finite numbers in range (loc in whole pixels). The message names the file.
    """
    rgb8 = _read_png(record.paths["crop"], "rgb")
    depth_mm = _read_png(record.paths["depthcrop"], "depth")
    if depth_mm.shape != rgb8.shape[:2]:
        raise WashingtonFormatError(
            f"{record.paths['depthcrop']}: depth is {depth_mm.shape[1]}x{depth_mm.shape[0]} but the RGB crop "
            f"{record.paths['crop']} is {rgb8.shape[1]}x{rgb8.shape[0]}"
        )
    if "maskcrop" in record.paths:
        mask = _read_png(record.paths["maskcrop"], "mask") > 0
        if mask.shape != rgb8.shape[:2]:
            raise WashingtonFormatError(
                f"{record.paths['maskcrop']}: mask is {mask.shape[1]}x{mask.shape[0]} but the RGB crop "
                f"{record.paths['crop']} is {rgb8.shape[1]}x{rgb8.shape[0]}"
            )
    elif require_mask:
        missing = record.paths["crop"].with_name(f"{record.name}_maskcrop.png")
        what = "is not a file" if missing.exists() else "is missing"
        raise WashingtonFormatError(f"frame {record.name}: {missing} {what} (require_mask=True)")
    else:
        mask = np.ones(rgb8.shape[:2], bool)
    loc_xy = _read_numbers(record.paths["loc"], 2, "crop location 'x,y'", bound=1e5)
    if any(v != int(v) for v in loc_xy):
        raise WashingtonFormatError(f"{record.paths['loc']}: the crop location {loc_xy} is not in whole pixels")
    loc = np.asarray(loc_xy, np.float64).astype(np.int64)
    angle = None
    if "pose" in record.paths:
        angle = float(_read_numbers(record.paths["pose"], 1, "turntable angle (degrees)", bound=3600.0)[0])
    valid = depth_mm > 0
    depth_m = depth_mm.astype(np.float32) * np.float32(1e-3)
    if fill_depth:
        depth_m = fill_missing_depth(depth_m, valid)
    return WashingtonFrame(
        record=record,
        rgb=rgb8.astype(np.float32) / np.float32(255.0),
        depth=depth_m,
        depth_valid=valid,
        mask=mask,
        loc=loc,
        angle_deg=angle,
    )


def crop_intrinsics(loc, crop_width: int, crop_height: int, *, focal_px: float = KINECT_FOCAL_PX,
                    full_size=KINECT_SIZE):
    """Pinhole intrinsics of a crop whose top-left pixel sits at `loc` = (x, y) in the full frame.

    Returns:
      (fx, fy, cx, cy) in crop pixels (principal point shifted by the crop offset).
    """
    x0, y0 = float(loc[0]), float(loc[1])
    return focal_px, focal_px, full_size[0] / 2.0 - x0, full_size[1] / 2.0 - y0
