"""Regenerate the pictures of docs/features.md (run from the repository root, MUJOCO_GL=egl):

    MUJOCO_GL=egl .venv/bin/python docs/features_pictures.py

Renders tests/data/boxes_scene.xml at 227², segments it (RANSAC plane, Euclidean clusters, dilated masks),
traces hierarchical features of the largest cluster with the seeded (untrained) CaffeNet weights, or trained
weights from $ATGJAX_WEIGHTS if set, and writes docs/img/features_*.png.
"""

import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _boxes_scene import render_boxes  # noqa: E402

from atgjax.geometry import Camera, segment_objects  # noqa: E402
from atgjax.vision import guided_map, hierarchical_features, resolve_weights  # noqa: E402
from atgjax.vision.draw import draw_features, draw_guided_map, draw_points_3d  # noqa: E402

SIZE = 227
out = ROOT / "docs" / "img"
rgb, depth, seg, model = render_boxes(SIZE)
camera = Camera.from_mujoco(model, "cam", SIZE, SIZE)
params, identity = resolve_weights(os.environ.get("ATGJAX_WEIGHTS"), arch="caffenet", include_fc=False)
s = segment_objects(jnp.asarray(depth), camera, jax.random.key(0), max_clusters=3, min_size=20, dilate_px=6)
cluster = 0
point_mask = (s.labels == cluster).astype(jnp.float32)
hf = jax.jit(lambda m, pm: hierarchical_features(params, rgb, depth, m, camera, point_mask=pm))(
    s.masks[cluster], point_mask)
weights = "trained" if identity.get("trained") else "untrained seeded"
draw_features(rgb, hf, out / "features_on_image.png",
              title=f"hierarchical features of cluster {cluster} (CaffeNet, {weights} weights)")
slot = int(np.argmax(np.where(np.asarray(hf.level) == 3, np.asarray(hf.response), -1)))
gmap = guided_map(params, rgb, s.masks[cluster], slot)
draw_guided_map(rgb, gmap, out / "features_guided_map.png", feature_ids=np.asarray(hf.ids[slot]))
draw_points_3d(s.points, s.point_valid, hf, out / "features_points_3d.png", rgb=rgb)
print("valid features:", int(np.asarray(hf.valid).sum()), "of", hf.ids.shape[0], "; wrote", out)
