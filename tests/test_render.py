"""JAX ray-cast renderer vs mujoco.Renderer, segmentation ids, a known box depth, batch == loop, intrinsics."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

from atgjax import sim  # noqa: E402
from atgjax.geometry import Camera  # noqa: E402

W, H = 40, 32
DEPTH_MEDIAN_TOL_M = 0.002  # issue #6: median |Δdepth| on object pixels

# One jitted single-view renderer for the module (mjx_model is an argument, not a closure constant): the box
# tests share its compiled program.
render_one = jax.jit(sim.render, static_argnames=("camera", "width", "height", "pixels_per_chunk"))
forward_cameras = jax.jit(lambda m, d: mjx.camlight(m, mjx.kinematics(m, d)))  # kinematics + camera poses


def _egl_available():
    try:
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
        mujoco.Renderer(m, 8, 8).close()
        return True
    except Exception:  # noqa: BLE001 - no OpenGL context on this machine
        return False


BOX_XML = """
<mujoco>
  <!-- a free box (MJX needs at least one DoF) over a floor slab, seen from 1 m above -->
  <asset><material name="m" rgba="0.2 0.6 0.9 1"/></asset>
  <worldbody>
    <light directional="true" dir="0 0 -1"/>
    <camera name="cam" pos="0 0 1" xyaxes="1 0 0 0 1 0" fovy="60"/>
    <body name="boxbody" pos="0 0 0.2"><freejoint/><geom name="box" type="box" size="0.1 0.1 0.05" material="m"/></body>
    <geom name="floor" type="box" pos="0 0 -0.01" size="2 2 0.01" rgba="0.5 0.5 0.5 1"/>
  </worldbody>
</mujoco>"""


@pytest.fixture(scope="module")
def box():
    model = mujoco.MjModel.from_xml_string(BOX_XML)
    return model, mjx.put_model(model)


def test_known_box_depth_ids_and_intrinsics(box):
    model, mjx_model = box
    data = forward_cameras(mjx_model, mjx.make_data(model))
    out = render_one(mjx_model, data, "cam", W, H)
    # camera at z = 1 looking down; box top at z = 0.2 + 0.05 = 0.25 -> depth 0.75 m at the image centre;
    # the floor top at z = 0 -> depth 1.0 m at the corners.
    cy, cx = H // 2, W // 2
    assert abs(float(out.depth[cy, cx]) - 0.75) < 1e-5
    assert abs(float(out.depth[0, 0]) - 1.0) < 1e-5
    assert int(out.geom_id[cy, cx]) == model.geom("box").id
    assert int(out.body_id[cy, cx]) == model.body("boxbody").id
    assert int(out.geom_id[0, 0]) == model.geom("floor").id and int(out.body_id[0, 0]) == 0
    # intrinsics = Camera.from_mujoco; the box's pixel footprint follows them: |x| <= 0.1 at depth 0.75
    ref = Camera.from_mujoco(model, "cam", W, H)
    got = sim.camera_intrinsics(mjx_model, "cam", W, H)
    assert np.isclose(float(got.fx), float(ref.fx)) and np.isclose(float(got.cx), float(ref.cx))
    u = np.arange(W) + 0.5
    inside = np.abs((u - float(ref.cx)) / float(ref.fx) * 0.75) < 0.1 - 1e-3
    outside = np.abs((u - float(ref.cx)) / float(ref.fx) * 0.75) > 0.1 + 1e-3
    row = np.asarray(out.geom_id[cy])
    assert np.all(row[inside] == model.geom("box").id) and np.all(row[outside] == model.geom("floor").id)
    # flat colour of the material, lit from straight above the box top (n·l = 1): ambient + diffuse
    rgb = np.asarray(out.rgb[cy, cx])
    lit = model.light_ambient[0] + model.light_diffuse[0]
    assert np.allclose(rgb, np.clip(np.array([0.2, 0.6, 0.9]) * lit, 0, 1), atol=1e-5)


def test_batch_equals_loop(box):
    model, mjx_model = box
    base = mjx.make_data(model)
    datas = [base.replace(qpos=base.qpos.at[0:3].set(jax.numpy.array([dx, 0.0, 0.2]))) for dx in (0.0, 0.15)]
    datas = [forward_cameras(mjx_model, d) for d in datas]
    batch = jax.tree_util.tree_map(lambda *x: jax.numpy.stack(x), *datas)
    out = sim.render_batch(mjx_model, batch, "cam", W, H, None, 256)  # chunked path
    for i, d in enumerate(datas):
        one = render_one(mjx_model, d, "cam", W, H)
        np.testing.assert_allclose(np.asarray(out.depth[i]), np.asarray(one.depth), atol=1e-6)
        np.testing.assert_array_equal(np.asarray(out.geom_id[i]), np.asarray(one.geom_id))
        np.testing.assert_allclose(np.asarray(out.rgb[i]), np.asarray(one.rgb), atol=1e-6)
    assert not np.array_equal(np.asarray(out.geom_id[0]), np.asarray(out.geom_id[1]))


@pytest.mark.parametrize("name", sim.SCENES)
def test_depth_and_segmentation_match_mujoco_renderer(name):
    # At the study's observation size (99 x 99, PerceptionConfig), per geom. Measured 2026-12-19 (CPU, EGL):
    # every geom of >= 20 pixels has IoU >= 0.996 with mujoco.Renderer's segmentation (1 pixel of 282 on the drill
    # body, 1 of 374 on the forearm capsule); smaller geoms (1-10 px: fingers, bolt, socket, drill chuck and tip)
    # differ by at most 1 pixel; 99.97% of all pixels agree; per-geom median |Δdepth| <= 2.0e-4 m (the forearm
    # capsule, which OpenGL draws tessellated), <= 1.8e-7 m on the flat boxes (table, plate, ratchet head). The
    # bounds keep a margin above those.
    # mujoco.Renderer must work: MUJOCO_GL=egl runs here and in CI, so a missing context is a failure, not a skip.
    assert _egl_available(), f"mujoco.Renderer: no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r})"
    width = height = 99
    model = sim.build_model(name)
    mjx_model = mjx.put_model(model)
    worlds = sim.make_worlds(model, n_worlds=1, mjx_model=mjx_model)
    out = sim.render_batch(mjx_model, worlds.data, sim.HEAD_CAMERA, width, height, sim.shading_from_model(model))
    m, d = sim.to_mujoco_data(model, worlds, 0)
    ref = sim.render_reference(m, d, sim.HEAD_CAMERA, width, height)
    depth, gid = np.asarray(out.depth[0]), np.asarray(out.geom_id[0])
    ref_gid = ref["geom_id"]
    assert gid.shape == ref_gid.shape == (height, width)
    assert np.mean(gid == ref_gid) >= 0.999
    geoms = sorted((set(np.unique(ref_gid).tolist()) | set(np.unique(gid).tolist())) - {-1})
    table = model.geom("table").id
    assert len(geoms) >= 8 and table in geoms  # hand, tool, target and table in view

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    for g in geoms:
        ours, theirs = gid == g, ref_gid == g
        label = (name, model.geom(g).name)
        assert ours.any() and theirs.any(), label  # every geom seen by one renderer is seen by the other
        if theirs.sum() >= 20:
            assert iou(ours, theirs) >= 0.98, (label, iou(ours, theirs))
        else:
            assert abs(int(ours.sum()) - int(theirs.sum())) <= 1 and (ours & theirs).any(), label
        both = ours & theirs
        assert np.median(np.abs(depth[both] - ref["depth"][both])) <= 1e-3, label
    objects = (ref_gid >= 0) & (ref_gid != table) & (gid >= 0)
    assert np.median(np.abs(depth[objects] - ref["depth"][objects])) <= DEPTH_MEDIAN_TOL_M
    # The check can fail: the largest object's segment moved by one pixel falls below the IoU bound.
    big = max((g for g in geoms if g != table), key=lambda g: (ref_gid == g).sum())
    assert iou(np.roll(gid == big, 1, axis=1), ref_gid == big) < 0.98
    assert np.all(np.asarray(out.rgb) >= 0) and np.all(np.asarray(out.rgb) <= 1)
