"""A synthetic turntable set written in the Washington RGB-D layout, rendered with MuJoCo.

Each object is built from primitives (boxes, cylinders, ellipsoids, capsules) with colours and patterns,
placed on a turntable and rendered by `mujoco.Renderer` (set `MUJOCO_GL=egl` when headless) from three
camera elevations (videos 1, 2, 4 = 30°, 45°, 60°) around a full turn. Every `label_every`-th frame gets
a `_pose.txt` with the turntable angle in degrees, as in the real dataset; each video starts at its own
random phase so test angles fall between training angles. Depth is written as uint16 millimetres with
Kinect-like noise and holes (silhouette dropouts and blobs), so the loader's hole filling is exercised.

The root also gets `turntable.json` (the camera intrinsics, the objects and the spec); the Washington
loader ignores it, the pose study reads the intrinsics from it.

Categories: "box" (cereal-box-like, labels on two faces), "mug" (cylinder + handle), "can" (cylinder with a
partial label: near-symmetric), "ball" (ellipsoid with a small spot: near-symmetric, the paper's hard case),
"bottle" (cylinder + neck + label), "lshape" (two boxes, an L in plan view).
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
from pathlib import Path

import numpy as np

# Headless rendering needs EGL, and MuJoCo reads MUJOCO_GL when it is first imported: set it early (a user's
# own setting wins).
if "mujoco" not in __import__("sys").modules and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from atgjax.utils import atomic_write_bytes, atomic_write_json, atomic_write_text, progress

CATEGORIES = ("box", "mug", "can", "ball", "bottle", "lshape")
VIDEOS = {1: 30.0, 2: 45.0, 4: 60.0}  # video number -> elevation, degrees
_NEAR_SYMMETRIC = {"can", "ball"}


@dataclasses.dataclass(frozen=True)
class TurntableSpec:
    """Everything that decides a generated set (same spec, same files).

    Attributes:
      categories: object categories (subset of `CATEGORIES`).
      instances_per_category: instances of each category (different sizes, colours, patterns).
      frames_per_turn: frames per video over 360° (the real set has about 250).
      label_every: every n-th frame gets a `_pose.txt` (5 in the real set).
      width, height: full frame in pixels; crops are cut around the object.
      fovy_deg: vertical field of view of the camera.
      distance_m: camera distance from the object centre, metres.
      crop_margin_px: margin around the object's bounding box in the crop.
      depth_noise_m: depth noise std at 1 m (grows with depth squared), metres.
      hole_fraction: fraction of silhouette-border pixels dropped from the depth (Kinect-like holes).
      write_unlabelled: also render and write the frames without a label (the real layout has them).
      seed: the seed of objects, phases, noise.
    """

    categories: tuple = ("box", "mug", "can", "ball")
    instances_per_category: int = 2
    frames_per_turn: int = 120
    label_every: int = 5
    width: int = 320
    height: int = 240
    fovy_deg: float = 45.6  # the Kinect's (2 atan(240 / 570.3))
    distance_m: float = 0.6
    crop_margin_px: int = 6
    depth_noise_m: float = 0.0015
    hole_fraction: float = 0.3
    write_unlabelled: bool = False
    seed: int = 0

    def __post_init__(self):
        bad = [c for c in self.categories if c not in CATEGORIES]
        if bad or not self.categories:
            raise ValueError(f"categories: expected a non-empty subset of {CATEGORIES}, got {self.categories!r}")
        for name in ("instances_per_category", "frames_per_turn", "label_every", "width", "height"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)!r}")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2.0)


# Named set sizes: "small" generates in a few minutes on a 2-core CPU, "large" is meant for a GPU run.
SIZES = {
    "tiny": TurntableSpec(categories=("box", "mug"), instances_per_category=1, frames_per_turn=60, width=160,
                          height=120, crop_margin_px=3),
    "small": TurntableSpec(),
    "large": TurntableSpec(categories=CATEGORIES, instances_per_category=4, frames_per_turn=250, width=640,
                           height=480, crop_margin_px=10, write_unlabelled=True),
}


def _rgb(rng) -> np.ndarray:
    """A saturated random colour (HSV with high S, V), (3,) in [0, 1]."""
    import colorsys

    return np.asarray(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.55, 1.0), rng.uniform(0.55, 1.0)))


def _fmt(v) -> str:
    return " ".join(f"{float(x):.4f}" for x in np.atleast_1d(v))


def _geom(kind, size, pos, rgb, euler=(0, 0, 0)) -> str:
    return (f'<geom type="{kind}" size="{_fmt(size)}" pos="{_fmt(pos)}" euler="{_fmt(euler)}" '
            f'rgba="{_fmt(rgb)} 1"/>')


def object_geoms(category: str, rng) -> tuple[list[str], float]:
    """MJCF geoms of one instance of `category`, in the object frame (z up, resting on z = 0).

    Returns:
      (geom strings, object height in metres).
    """
    c1, c2, c3 = _rgb(rng), _rgb(rng), _rgb(rng)
    g = []
    if category == "box":
        sx, sy, sz = rng.uniform(0.05, 0.09), rng.uniform(0.025, 0.045), rng.uniform(0.09, 0.14)
        g.append(_geom("box", (sx, sy, sz), (0, 0, sz), c1))
        # front label and a side stripe, so that front/back and left/right differ.
        g.append(_geom("box", (0.6 * sx, 0.002, 0.35 * sz), (rng.uniform(-0.2, 0.2) * sx, -sy - 0.001, 1.1 * sz), c2))
        g.append(_geom("box", (0.002, 0.7 * sy, 0.15 * sz), (sx + 0.001, 0, 0.6 * sz), c3))
        g.append(_geom("box", (0.3 * sx, 0.002, 0.1 * sz), (-0.4 * sx, sy + 0.001, 1.6 * sz), c3))
        return g, 2 * sz
    if category == "mug":
        r, h = rng.uniform(0.035, 0.05), rng.uniform(0.045, 0.06)
        g.append(_geom("cylinder", (r, h), (0, 0, h), c1))
        g.append(_geom("cylinder", (0.8 * r, 0.004), (0, 0, 2 * h + 0.001), 0.3 * c1))  # the dark inside
        hx = r + 0.015
        g.append(_geom("capsule", (0.007, 0.6 * h), (hx, 0, h), c2))
        g.append(_geom("capsule", (0.006, 0.008), (r + 0.006, 0, 1.6 * h), c2, (0, 90, 0)))
        g.append(_geom("capsule", (0.006, 0.008), (r + 0.006, 0, 0.4 * h), c2, (0, 90, 0)))
        ang = rng.uniform(0, 2 * np.pi)
        g.append(_geom("box", (0.012, 0.002, 0.3 * h), (r * math.cos(ang), r * math.sin(ang), h), c3,
                       (0, 0, math.degrees(ang) + 90)))
        return g, 2 * h
    if category == "can":
        r, h = rng.uniform(0.03, 0.04), rng.uniform(0.05, 0.07)
        g.append(_geom("cylinder", (r, h), (0, 0, h), c1))
        # a small label patch on one side: the can is near-symmetric, only the patch tells the angle.
        ang = rng.uniform(0, 2 * np.pi)
        g.append(_geom("box", (0.5 * r, 0.002, 0.4 * h), (r * math.cos(ang), r * math.sin(ang), h), c2,
                       (0, 0, math.degrees(ang) + 90)))
        return g, 2 * h
    if category == "ball":
        r = rng.uniform(0.035, 0.05)
        g.append(_geom("ellipsoid", (r, 0.95 * r, 0.9 * r), (0, 0, 0.9 * r), c1))
        g.append(_geom("capsule", (0.003, 0.006), (0, 0, 1.8 * r + 0.004), (0.3, 0.2, 0.1)))  # the stem
        ang = rng.uniform(0, 2 * np.pi)
        g.append(_geom("sphere", (0.25 * r,), (0.8 * r * math.cos(ang), 0.8 * r * math.sin(ang), 1.0 * r), c2))
        return g, 1.8 * r
    if category == "bottle":
        r, h = rng.uniform(0.025, 0.035), rng.uniform(0.07, 0.09)
        g.append(_geom("cylinder", (r, h), (0, 0, h), c1))
        g.append(_geom("cylinder", (0.4 * r, 0.02), (0, 0, 2 * h + 0.02), c1))
        g.append(_geom("cylinder", (0.45 * r, 0.006), (0, 0, 2 * h + 0.045), c3))  # the cap
        ang = rng.uniform(0, 2 * np.pi)
        g.append(_geom("box", (0.8 * r, 0.002, 0.5 * h), (r * math.cos(ang), r * math.sin(ang), 0.9 * h), c2,
                       (0, 0, math.degrees(ang) + 90)))
        return g, 2 * h + 0.05
    if category == "lshape":
        a, b, h = rng.uniform(0.06, 0.09), rng.uniform(0.02, 0.03), rng.uniform(0.03, 0.06)
        g.append(_geom("box", (a, b, h), (0, -a + b, h), c1, (0, 0, 90)))
        g.append(_geom("box", (a, b, h), (a - b, 0, h), c2))
        g.append(_geom("box", (0.3 * a, 0.002, 0.5 * h), (0.2 * a, -b - 0.001, h), c3))
        return g, 2 * h
    raise ValueError(f"category: expected one of {CATEGORIES}, got {category!r}")


def scene_xml(geoms: list[str], spec: TurntableSpec) -> str:
    """MJCF of the turntable scene: a textured floor, a grey turntable disc, the object on a hinge."""
    return f"""<mujoco model="turntable">
  <visual><global fovy="{spec.fovy_deg}" offwidth="{max(640, spec.width)}" offheight="{max(480, spec.height)}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/><map znear="0.1" zfar="4"/></visual>
  <statistic extent="1" center="0 0 0.1"/>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.45 0.42 0.40" rgb2="0.55 0.52 0.50" width="64" height="64"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0.5 -0.5 1.5" dir="-0.3 0.3 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.02" material="floor"/>
    <body name="turntable">
      <joint name="turn" type="hinge" axis="0 0 1"/>
      <geom name="disc" type="cylinder" size="0.2 0.01" pos="0 0 -0.01" rgba="0.25 0.25 0.27 1"/>
      <body name="object">
        {chr(10).join('        ' + x for x in geoms).strip()}
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _png_bytes(arr: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


def _depth_holes(mask: np.ndarray, rng, hole_fraction: float) -> np.ndarray:
    """(H, W) bool: pixels whose depth the simulated sensor loses (silhouette border + a few blobs)."""
    from scipy import ndimage

    border = ndimage.binary_dilation(mask, iterations=1) & ~ndimage.binary_erosion(mask, iterations=1)
    holes = border & (rng.uniform(size=mask.shape) < hole_fraction)
    ys, xs = np.nonzero(mask)
    for _ in range(rng.integers(0, 3)):  # small blobs inside the object (specular/dark patches)
        if len(ys) == 0:
            break
        k = rng.integers(len(ys))
        rad = rng.uniform(1.0, 3.0)
        yy, xx = np.ogrid[: mask.shape[0], : mask.shape[1]]
        holes |= (yy - ys[k]) ** 2 + (xx - xs[k]) ** 2 <= rad**2
    return holes


def generate_turntable(out_dir: str | os.PathLike, spec: TurntableSpec | str = "small", *,
                       show_progress: bool = False) -> dict:
    """Render a turntable set into `out_dir` in the Washington layout (see `atgjax.data.washington`).

    Args:
      out_dir: dataset root to write (category folders are created inside).
      spec: a `TurntableSpec` or a name in `SIZES` ("tiny", "small", "large").
      show_progress: show a progress bar.

    Returns:
      The manifest written to `out_dir/turntable.json`: {"spec", "camera": {"focal_px", "width", "height"},
      "objects": [{"object_id", "category", "instance", "near_symmetric", "phase_deg": {video: deg}}],
      "frames_written", "labelled_written"}.
    """
    import mujoco

    if isinstance(spec, str):
        if spec not in SIZES:
            raise ValueError(f"spec: expected a TurntableSpec or one of {sorted(SIZES)}, got {spec!r}")
        spec = SIZES[spec]
    out = Path(out_dir)
    rng = np.random.default_rng(spec.seed)
    objects = []
    for category in spec.categories:
        for instance in range(1, spec.instances_per_category + 1):
            geoms, height = object_geoms(category, rng)
            phases = {v: float(rng.uniform(0.0, 360.0)) for v in VIDEOS}
            objects.append({"object_id": f"{category}_{instance}", "category": category, "instance": instance,
                            "near_symmetric": category in _NEAR_SYMMETRIC, "height_m": float(height),
                            "phase_deg": phases, "_geoms": geoms, "_seed": int(rng.integers(2**31))})
    frames_written = labelled_written = 0
    total = len(objects) * len(VIDEOS) * (spec.frames_per_turn if spec.write_unlabelled
                                          else -(-spec.frames_per_turn // spec.label_every))
    bar = progress(total=total, desc="turntable", disable=not show_progress)
    for obj in objects:
        model = mujoco.MjModel.from_xml_string(scene_xml(obj["_geoms"], spec))
        data = mujoco.MjData(model)
        obj_geoms = {i for i in range(model.ngeom) if model.geom_bodyid[i] == model.body("object").id}
        noise_rng = np.random.default_rng(obj["_seed"])
        folder = out / obj["category"] / obj["object_id"]
        try:
            renderer = mujoco.Renderer(model, spec.height, spec.width)
        except Exception as err:  # no GL context: the usual cause is a missing MUJOCO_GL=egl on a headless box
            raise RuntimeError(f"generate_turntable: cannot create a mujoco.Renderer ({err}); on a machine without "
                               "a display set MUJOCO_GL=egl before MuJoCo is first imported") from err
        with renderer:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = (0.0, 0.0, 0.5 * obj["height_m"])
            cam.distance = spec.distance_m
            cam.azimuth = -90.0  # camera on the -y side looking along +y
            for video, elevation in VIDEOS.items():
                cam.elevation = -elevation
                for k in range(spec.frames_per_turn):
                    labelled = k % spec.label_every == 0
                    if not (labelled or spec.write_unlabelled):
                        continue
                    angle = (obj["phase_deg"][video] + 360.0 * k / spec.frames_per_turn) % 360.0
                    data.qpos[0] = math.radians(angle)
                    mujoco.mj_kinematics(model, data)
                    renderer.update_scene(data, cam)
                    rgb = renderer.render().copy()
                    renderer.enable_depth_rendering()
                    renderer.update_scene(data, cam)
                    depth = renderer.render().copy()
                    renderer.disable_depth_rendering()
                    renderer.enable_segmentation_rendering()
                    renderer.update_scene(data, cam)
                    seg = renderer.render().copy()
                    renderer.disable_segmentation_rendering()
                    mask = np.isin(seg[..., 0], list(obj_geoms)) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
                    _write_frame(folder, f"{obj['object_id']}_{video}_{k + 1}", rgb, depth, mask,
                                 angle if labelled else None, spec, noise_rng)
                    frames_written += 1
                    labelled_written += int(labelled)
                    bar.update(1)
    bar.close()
    manifest = {
        "spec": dataclasses.asdict(spec),
        "camera": {"focal_px": spec.focal_px, "width": spec.width, "height": spec.height},
        "objects": [{k: v for k, v in o.items() if not k.startswith("_")} for o in objects],
        "frames_written": frames_written,
        "labelled_written": labelled_written,
    }
    atomic_write_json(out / "turntable.json", manifest)
    return manifest


def _write_frame(folder: Path, stem: str, rgb, depth, mask, angle, spec: TurntableSpec, rng) -> None:
    """Crop around the object, add sensor noise and holes, write the five files of one frame."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        raise RuntimeError(f"turntable frame {stem}: the object is not in view (check distance_m / fovy_deg)")
    m = spec.crop_margin_px
    y0, y1 = max(0, ys.min() - m), min(spec.height, ys.max() + 1 + m)
    x0, x1 = max(0, xs.min() - m), min(spec.width, xs.max() + 1 + m)
    rgb_c, depth_c, mask_c = rgb[y0:y1, x0:x1], depth[y0:y1, x0:x1].astype(np.float64), mask[y0:y1, x0:x1]
    depth_c = depth_c + rng.normal(size=depth_c.shape) * spec.depth_noise_m * depth_c**2
    holes = _depth_holes(mask_c, rng, spec.hole_fraction) | ~np.isfinite(depth_c) | (depth_c > 10.0)
    depth_mm = np.where(holes, 0, np.clip(np.round(depth_c * 1000.0), 0, 65535)).astype(np.uint16)
    atomic_write_bytes(folder / f"{stem}_crop.png", _png_bytes(rgb_c.astype(np.uint8)))
    atomic_write_bytes(folder / f"{stem}_depthcrop.png", _png_bytes(depth_mm))
    atomic_write_bytes(folder / f"{stem}_maskcrop.png", _png_bytes((mask_c * 255).astype(np.uint8)))
    atomic_write_text(folder / f"{stem}_loc.txt", f"{x0},{y0}\n")
    if angle is not None:
        atomic_write_text(folder / f"{stem}_pose.txt", f"{angle:.4f}\n")
