"""The whole-image caster (render method "scan", atgjax.sim.raycast) against the mjx.ray path."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.sim.render import visible_geoms

W, H = 40, 32
DEPTH_MAX_M = 1e-4  # float32 rounding at grazing capsule edges (quadratic cancellation)
DEPTH_MEDIAN_M = 1e-6
RGB_TOL = 1e-4  # except pixels on a checker-cell boundary (floor of a rounded coordinate)
MAX_CHECKER_FLIPS = 0.01

render_one = jax.jit(sim.render, static_argnames=("camera", "width", "height", "pixels_per_chunk", "method", "geoms",
                                                  "rgb"))
forward_cameras = jax.jit(lambda m, d: mjx.camlight(m, mjx.kinematics(m, d)))

SHAPES_XML = """
<mujoco>
  <!-- every primitive the caster handles, with a checker material, seen from above at an angle -->
  <asset>
    <texture name="t" type="2d" builtin="checker" rgb1="0.1 0.2 0.8" rgb2="0.9 0.9 0.9" width="8" height="8"/>
    <material name="c" texture="t" texrepeat="20 20" texuniform="true"/>
  </asset>
  <worldbody>
    <light directional="true" dir="0.3 0.2 -1"/>
    <camera name="cam" pos="0.05 -0.6 0.7" xyaxes="1 0 0 0 0.75 0.66" fovy="60"/>
    <geom name="floor" type="plane" size="1 1 0.1" material="c"/>
    <body pos="0 0 0.1"><freejoint/>
      <geom name="box" type="box" size="0.06 0.05 0.04" pos="-0.15 0 0" euler="0.2 0.3 0.4" material="c"/>
      <geom name="sphere" type="sphere" size="0.05" pos="0 0.1 0" rgba="0.8 0.2 0.2 1"/>
      <geom name="capsule" type="capsule" size="0.03 0.06" pos="0.15 0 0" euler="1.2 0 0.5" rgba="0.2 0.8 0.2 1"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.06 0.03 0.04" pos="0 -0.1 0.02" rgba="0.9 0.7 0.1 1"/>
      <geom name="hidden" type="sphere" size="0.02" pos="0 0 0.2" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>"""


def _compare(ref, got):
    dd = np.abs(np.asarray(ref.depth) - np.asarray(got.depth))
    assert dd.max() <= DEPTH_MAX_M and np.median(dd) <= DEPTH_MEDIAN_M
    np.testing.assert_array_equal(np.asarray(got.geom_id), np.asarray(ref.geom_id))
    np.testing.assert_array_equal(np.asarray(got.body_id), np.asarray(ref.body_id))
    off = np.abs(np.asarray(ref.rgb) - np.asarray(got.rgb)).max(-1) > RGB_TOL
    assert off.mean() <= MAX_CHECKER_FLIPS


def test_every_primitive_matches_mjx_ray():
    method = "scan"
    model = mujoco.MjModel.from_xml_string(SHAPES_XML)
    mjx_model = mjx.put_model(model)
    data = forward_cameras(mjx_model, mjx.make_data(model))
    shading = sim.shading_from_model(model)
    ref = render_one(mjx_model, data, "cam", W, H, shading, None, "mjx")
    got = render_one(mjx_model, data, "cam", W, H, shading, None, method)
    ids = set(np.unique(np.asarray(ref.geom_id)).tolist())
    assert {model.geom(n).id for n in ("floor", "box", "sphere", "capsule", "ellipsoid")} <= ids
    assert model.geom("hidden").id not in ids  # alpha 0: not rendered
    _compare(ref, got)
    flat = render_one(mjx_model, data, "cam", W, H, None, None, method, None, False)  # depth + segmentation only
    assert flat.rgb is None
    np.testing.assert_array_equal(np.asarray(flat.geom_id), np.asarray(got.geom_id))
    np.testing.assert_allclose(np.asarray(flat.depth), np.asarray(got.depth), atol=0)


@pytest.mark.parametrize("camera", [sim.HEAD_CAMERA, sim.OVERHEAD_CAMERA])
def test_socket_scene_batch_matches_mjx_ray_with_and_without_culling(camera):
    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, -0.02]], [0.2, -0.1], [[0.03, 0.0], [0.0, -0.03]])
    worlds = sim.make_worlds(model, pert, mjx_model=mjx_model)
    shading = sim.shading_from_model(model)
    ref = sim.render_batch(mjx_model, worlds.data, camera, W, H, shading, None, "mjx")
    got = sim.render_batch(mjx_model, worlds.data, camera, W, H, shading)  # default: "scan"
    _compare(ref, got)
    keep = visible_geoms(model, camera, W, H)
    culled = sim.render_batch(mjx_model, worlds.data, camera, W, H, shading, None, "scan", keep)
    _compare(ref, culled)
    dropped = {model.geom(g).name for g in range(model.ngeom)} - {model.geom(g).name for g in keep}
    assert {"socket_ring0", "socket_cap", "plate_plane"} <= dropped  # collision-only geoms (group 3)
    if camera == sim.OVERHEAD_CAMERA:
        assert {"torso", "head"} <= dropped  # static and outside the top-down view
    assert not dropped & {"table", "ratchet_socket", "bolt", "left_palm"}  # table in view; moving bodies kept


def test_method_and_geoms_are_checked():
    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    data = mjx.make_data(model)
    with pytest.raises(ValueError, match="method"):
        sim.render(mjx_model, data, sim.HEAD_CAMERA, 8, 8, method="raster")
    with pytest.raises(ValueError, match="method"):
        sim.render(mjx_model, data, sim.HEAD_CAMERA, 8, 8, method="unrolled")  # removed: never the fastest
    with pytest.raises(ValueError, match="geoms"):
        sim.render(mjx_model, data, sim.HEAD_CAMERA, 8, 8, method="mjx", geoms=(0,))
    with pytest.raises(ValueError, match="geoms"):
        sim.render(mjx_model, data, sim.HEAD_CAMERA, 8, 8, geoms=(model.geom("socket_cap").id,))
