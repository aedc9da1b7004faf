"""The socket study's oracle features (a diagnostic perception mode) against C MuJoCo's own body poses."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest


def test_oracle_features_are_the_object_points_in_the_world():
    import jax

    from atgjax.sim.scenes import build_model
    from atgjax.sim.worlds import Perturbation, make_worlds
    from atgjax.perception import ORACLE_POINTS, PerceptionConfig, observe, perception_params

    model = build_model("socket_placement")
    pp = perception_params(model, {})
    cfg = PerceptionConfig(width=67, height=67, n_per_layer=(8, 0, 0), features="oracle")
    pert = Perturbation.create(np.array([[0.01, -0.005]]), np.array([0.15]), np.array([[0.02, 0.01]]))
    from mujoco import mjx

    mjx_model = mjx.put_model(model)
    worlds = make_worlds(model, pert, mjx_model=mjx_model)
    data1 = jax.tree_util.tree_map(lambda x: x[0], worlds.data)
    obs, _ = jax.jit(lambda d, k: observe(mjx_model, d, pp, k, cfg))(data1, jax.random.PRNGKey(0))

    # Independent reference: C MuJoCo forward kinematics on the same qpos / mocap state.
    d = mujoco.MjData(model)
    d.qpos[:] = np.asarray(data1.qpos)
    d.mocap_pos[:] = np.asarray(data1.mocap_pos)
    d.mocap_quat[:] = np.asarray(data1.mocap_quat)
    mujoco.mj_forward(model, d)
    for c, (body, pts) in enumerate(ORACLE_POINTS):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        want = d.xpos[b][None, :] + np.asarray(pts) @ d.xmat[b].reshape(3, 3).T
        np.testing.assert_allclose(np.asarray(obs.feature_xyz[c]), want, atol=2e-5)
        assert np.all(np.asarray(obs.feature_ids[c, :, 0]) == 100 * c + np.arange(len(pts)))
        assert np.all(np.asarray(obs.feature_ids[c, :, 1:]) == -1)
    assert np.asarray(obs.feature_valid).all() and np.asarray(obs.cluster_valid).all()


def test_oracle_config_is_checked():
    from atgjax.studies import socket_config
    from atgjax.perception import PerceptionConfig

    with pytest.raises(ValueError, match="features"):
        PerceptionConfig(features="nope")
    with pytest.raises(ValueError, match="vision.features"):
        socket_config.resolve_config({"vision": {"features": "nope"}})
