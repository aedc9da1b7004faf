"""Render the boxes-on-a-table test scene (tests/data/boxes_scene.xml) with `mujoco.Renderer` (MUJOCO_GL=egl).

Shared by the geometry and hierarchical-feature tests; no files are written.
"""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco
import numpy as np

SCENE = Path(__file__).parent / "data" / "boxes_scene.xml"
BOX_NAMES = ("box_red", "box_green", "box_blue")


@functools.lru_cache(maxsize=16)
def render_boxes(size: int = 99, shift_x: float = 0.0, scene: Path = SCENE):
    """rgb (size, size, 3) float32 [0, 1], depth (size, size) metres, geom id (size, size), model.

    `shift_x` moves every box along world x (metres) before rendering. Cached; the arrays are read-only.
    """
    model = mujoco.MjModel.from_xml_path(str(scene))
    data = mujoco.MjData(model)
    for name in BOX_NAMES:
        model.body_pos[model.body(name).id, 0] += shift_x
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, size, size) as renderer:
        renderer.update_scene(data, camera="cam")
        rgb = renderer.render().astype(np.float32) / 255.0
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera="cam")
        depth = renderer.render().astype(np.float32)
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera="cam")
        seg = renderer.render()[..., 0].astype(np.int32)  # geom id, -1 for background
    for a in (rgb, depth, seg):
        a.setflags(write=False)
    return rgb, depth, seg, model
