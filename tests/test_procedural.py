"""Procedural scenes: build, render (object visible), deterministic per seed, and `dress` equal to MuJoCo's own
kinematics of the baked model (so the device-side re-dressing renders exactly what the MJCF would)."""

import jax
import jax.numpy as jnp
import numpy as np
import mujoco
import pytest
from mujoco import mjx

from atgjax.sim import procedural
from atgjax.sim.render import render
from atgjax.sim.shading import shading_from_model

SIZE = 40


def _view(model, qpos=None):
    mjx_model = mjx.put_model(model)
    data = mjx.make_data(mjx_model)
    if qpos is not None:
        data = data.replace(qpos=jnp.asarray(qpos, jnp.float32))
    data = mjx.camlight(mjx_model, mjx.kinematics(mjx_model, data))
    return mjx_model, data


@pytest.fixture(scope="module")
def scene():
    model = procedural.procedural_scene(7, n_parts=3)
    mjx_model, data = _view(model)
    out = jax.jit(lambda d: render(mjx_model, d, procedural.VIEW_CAMERA, SIZE, SIZE, shading_from_model(model)))(data)
    return model, out


def test_scene_structure(scene):
    model, _ = scene
    ids = procedural.object_geom_ids(model)
    assert ids.tolist() == [1, 2, 3]
    assert set(np.asarray(model.geom_type)[ids].tolist()) <= set(procedural.PART_TYPES)
    assert model.nmat >= 1 and model.njnt == 1 and model.nlight == 1
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, procedural.VIEW_CAMERA) == 0


def test_object_visible(scene):
    model, out = scene
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, procedural.OBJECT_BODY)
    on_object = np.asarray(out.body_id) == body
    assert on_object.mean() > 0.03  # the object covers a real part of the view, not a pixel or two
    assert np.all(np.asarray(out.depth)[on_object] > 0.2)
    assert np.asarray(out.rgb)[on_object].std() > 0.0


def test_deterministic_per_seed():
    a, b, c = (procedural.procedural_scene(s, n_parts=3) for s in (11, 11, 12))
    np.testing.assert_array_equal(a.geom_size, b.geom_size)
    np.testing.assert_array_equal(a.geom_quat, b.geom_quat)
    np.testing.assert_array_equal(a.mat_rgba, b.mat_rgba)
    assert not (np.array_equal(a.geom_size, c.geom_size) and np.array_equal(a.geom_pos, c.geom_pos))


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_parts"):
        procedural.procedural_scene(0, n_parts=0)
    with pytest.raises(ValueError, match="part_types"):
        procedural.sample_parts(jax.random.PRNGKey(0), (0,))


def test_dress_matches_mujoco_kinematics(scene):
    """`dress` with the baked parts and a moved object renders as MuJoCo's kinematics of the moved model."""
    model, _ = scene
    types = tuple(int(t) for t in np.asarray(model.geom_type)[procedural.object_geom_ids(model)])
    template = procedural.procedural_scene(99, part_types=types)  # other sizes / colours / light, same types
    k_parts, k_light, _ = jax.random.split(jax.random.PRNGKey(7), 3)  # the keys procedural_scene(7) drew from
    parts = procedural.sample_parts(k_parts, types)
    light = procedural.sample_light(k_light)
    angle = 0.4
    quat = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])  # yaw 0.4 rad about world z
    pos = np.asarray(procedural.OBJECT_REST_M) + np.array([0.01, -0.02, 0.0])
    mjx_model, data = _view(model, np.concatenate([pos, quat]))
    shading = shading_from_model(model)
    expect = jax.jit(lambda d: render(mjx_model, d, procedural.VIEW_CAMERA, SIZE, SIZE, shading))(data)
    t_model, t_data = _view(template)
    rot = procedural.quat_to_mat(jnp.asarray(quat, jnp.float32))
    m2, d2, s2 = procedural.dress(t_model, t_data, shading_from_model(template), procedural.object_geom_ids(template),
                                  parts, light, jnp.asarray(pos, jnp.float32), rot)
    got = jax.jit(lambda d: render(m2, d, procedural.VIEW_CAMERA, SIZE, SIZE, s2))(d2)
    same = np.asarray(got.geom_id) == np.asarray(expect.geom_id)
    assert same.mean() > 0.995  # float rounding may flip a pixel on an edge
    np.testing.assert_allclose(np.asarray(got.depth)[same], np.asarray(expect.depth)[same], atol=1e-4)
    on_object = same & (np.asarray(expect.geom_id) > 0)  # the template's table has its own colours
    assert on_object.sum() > 20
    np.testing.assert_allclose(np.asarray(got.rgb)[on_object], np.asarray(expect.rgb)[on_object], atol=2e-2)
