"""Cheaper rollouts, same physics: sensors only on kept steps (record_every > 1); MJX max_contact_points."""

import jax
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim

# Both tests roll out 2 worlds of the default scene for N_STEPS with every step recorded: that one compiled program
# serves the dense rollout here and the full-contact reference below (one MJX compile fewer on a cold cache).
N_STEPS, KEEP = 60, 10
QPOS_TOL_M = 1.5e-3  # as tests/test_rollout.py: float32 MJX runs through contacts (rounding grows at contact)


def _worlds(model, mjx_model):
    pert = sim.Perturbation.create([[0.02, 0.0], [0.0, 0.0]], [0.2, 0.0], [[0.0, 0.0], [0.0, 0.03]])
    return sim.make_worlds(model, pert, mjx_model=mjx_model)


@pytest.mark.slow
def test_sparse_records_equal_dense_records_sliced():
    model = sim.build_model("socket_placement")
    mjx_model = mjx.put_model(model)
    worlds = _worlds(model, mjx_model)
    ctrl = np.zeros((2, model.nu), np.float32)
    # swing the right hand sideways and up, clear of the plate: no contacts, so the dynamics are smooth and the
    # two compiled programs agree to float rounding (with contacts, rounding differences grow to ~1e-4 m/s)
    ctrl[:, 1], ctrl[:, 2], ctrl[:, 5] = 0.05, 0.03, 0.3
    dense_w, _, dense = sim.rollout(mjx_model, worlds, N_STEPS, ctrl=ctrl)
    sparse_w, _, sparse = sim.rollout(mjx_model, worlds, N_STEPS, ctrl=ctrl, record_every=KEEP)
    assert sparse.qpos.shape == (2, N_STEPS // KEEP, model.nq)
    tol = {"sensordata": 1e-4, "wrist_force_body": 1e-4}  # newtons / N·m (values up to ~25 N)
    for name in ("qpos", "qvel", "ctrl", "sensordata", "time", "wrist_force_body"):
        np.testing.assert_allclose(np.asarray(getattr(sparse, name)), np.asarray(getattr(dense, name))[:, KEEP - 1 :: KEEP],
                                   rtol=1e-4, atol=tol.get(name, 1e-5), err_msg=name)
    for a, b in zip(jax.tree_util.tree_leaves((sparse_w.data.qpos, sparse_w.data.sensordata)),
                    jax.tree_util.tree_leaves((dense_w.data.qpos, dense_w.data.sensordata))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)
    # the sensors really changed over the rollout (the kept rows are fresh, not the initial values)
    assert np.abs(np.asarray(dense.sensordata[:, -1] - dense.sensordata[:, 0])).max() > 1e-3


@pytest.mark.slow
def test_max_contact_points_keeps_the_socket_contacts():
    # Lower the socket onto the plate / bolt: with 12 of the 20 potential contacts kept (the deepest), the
    # trajectory matches the full-contact model: no more than 12 contacts ever penetrate at once.
    ctrl = np.zeros((2, 18), np.float32)
    ctrl[:, 2] = -0.12
    finals = []
    for k in (None, 12):
        model = sim.build_model("socket_placement", max_contact_points=k)
        mjx_model = mjx.put_model(model)
        # every step recorded (record_every=1): the dense program of the test above (sensors do not feed back
        # into the dynamics, so the physics is the same as recording only the end state)
        final, _, traj = sim.rollout(mjx_model, _worlds(model, mjx_model), N_STEPS, ctrl=ctrl)
        finals.append((model, final, traj))
    (model, full, tfull), (_, capped, tcap) = finals
    assert mjx.make_data(finals[1][0])._impl.efc_J.shape[0] == 4 * 12 + 12
    np.testing.assert_allclose(np.asarray(capped.data.qpos), np.asarray(full.data.qpos), atol=QPOS_TOL_M)
    # the socket did reach the plate / bolt (its tip is not hanging where it started)
    tip = np.asarray(sim.socket_position(model, full.data))
    assert np.all(tip[:, 2] < sim.DIMENSIONS["plate_top_z"] + 0.025)
