"""Action types in control-basis form, potentials φ_R / φ_V, goals, structural search.

Tolerances: measured 2026-12-19 (CPU) with a ~10x margin, never below float32 rounding (eps = 1.2e-7 relative).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax import actions as A
from atgjax.geometry import se3


def _obs():
    # Three observed features with filter tuples; the third is invalid (must never be matched).
    ids = jnp.array([[1, 2, 3], [4, -1, -1], [7, 8, 9]], jnp.int32)
    xyz = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    valid = jnp.array([True, True, False])
    return ids, xyz, valid


def test_match_features_by_tuple():
    ids, xyz, valid = _obs()
    q = jnp.array([[[4, -1, -1], [1, 2, 3]], [[7, 8, 9], [-1, -1, -1]]], jnp.int32)  # (2, 2, 3)
    got, found = A.match_features(ids, xyz, valid, q)
    np.testing.assert_array_equal(np.asarray(found), [[True, True], [False, False]])
    np.testing.assert_allclose(np.asarray(got[0]), [[1.0, 0, 0], [0, 0, 0]])


def test_goals_from_features_mean_plus_offset():
    # Slot 0 refs at x=0 and x=1 (mean 0.5) + offset (0, 0, 0.1) -> (0.5, 0, 0.1); slot 1 has no refs.
    xyz = jnp.array([[[0.0, 0, 0], [1.0, 0, 0]], [[3.0, 3, 3], [3.0, 3, 3]]])
    valid = jnp.array([[True, True], [False, False]])
    goal, ok = A.goals_from_features(xyz, jnp.array([[0.0, 0, 0.1], [1.0, 1, 1]]), valid)
    np.testing.assert_allclose(np.asarray(goal), [[0.5, 0, 0.1], [0, 0, 0]], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(ok), [True, False])


def test_robot_visual_goals_and_potential():
    ids, xyz, valid = _obs()
    rv = A.RobotVisual.create(frame_ids=[2], ref_ids=[[[1, 2, 3], [4, -1, -1], [7, 8, 9]]],
                              offset_pos=[[0.0, 0.2, 0.0]])
    act = A.as_arrays(rv, 4, 8)
    assert act.capacity == (4, 8) and int(act.kind) == A.KIND_RV
    frame_pos = jnp.zeros((3, 3))
    frame_quat = jnp.tile(jnp.array([1.0, 0, 0, 0]), (3, 1))
    g = A.action_goals(act, ids, xyz, valid, frame_pos, frame_quat)
    # Valid refs (0,0,0) and (1,0,0) (the third is unobserved): mean (0.5, 0, 0) + (0, 0.2, 0).
    np.testing.assert_allclose(np.asarray(g.pos[0]), [0.5, 0.2, 0.0], atol=2.4e-7)  # measured 3.0e-9
    np.testing.assert_array_equal(np.asarray(g.valid), [True, False, False, False])
    pos, quat, present = A.controlled_state(g, ids, xyz, valid, frame_pos, frame_quat)
    phi = A.action_potential(g, pos, quat, present)
    # Frame 2 sits at the origin: φ_R = 0.5² + 0.2² = 0.29.
    np.testing.assert_allclose(float(phi), 0.29, rtol=3e-7)  # measured 2.9e-8


def test_robot_proprio_goals_end_effector_and_body():
    q90 = se3.axis_angle_to_quat(jnp.array([0.0, 0, 1]), jnp.pi / 2)
    frame_pos = jnp.array([[1.0, 0, 0]])
    frame_quat = q90[None]
    for ref, expect in [(A.REF_END_EFFECTOR, [1.0, 0.1, 0.0]), (A.REF_BODY, [1.1, 0.0, 0.0])]:
        # Offset +0.1 m along x: in the frame's own axes (rotated 90° about z) that is +y in the body.
        rp = A.RobotProprio.create([0], [[0.1, 0.0, 0.0]], reference=ref)
        g = A.action_goals(A.as_arrays(rp), jnp.zeros((1, 3), jnp.int32), jnp.zeros((1, 3)),
                           jnp.zeros((1,), bool), frame_pos, frame_quat)
        np.testing.assert_allclose(np.asarray(g.pos[0]), expect, atol=2.4e-7)  # measured ≤ 2.4e-8 (cos/sin of π/2)
        assert bool(g.valid[0]) and not bool(g.valid[1])


def test_visual_visual_goals_control_tool_features():
    ids, xyz, valid = _obs()
    vv = A.VisualVisual.create(tool_ids=[[1, 2, 3]], target_ids=[[[4, -1, -1]]], offset=[[0.0, 0.0, 0.05]], frame_id=1)
    g = A.action_goals(A.as_arrays(vv), ids, xyz, valid, jnp.zeros((2, 3)), jnp.tile(jnp.array([1.0, 0, 0, 0]), (2, 1)))
    np.testing.assert_allclose(np.asarray(g.pos[0]), [1.0, 0.0, 0.05], atol=2.4e-7)  # measured 7.5e-10
    pos, quat, present = A.controlled_state(g, ids, xyz, valid, jnp.zeros((2, 3)), jnp.zeros((2, 4)))
    np.testing.assert_allclose(np.asarray(pos[0]), [0.0, 0, 0])  # the tool feature (1,2,3) is at the origin
    # φ_V = 1² + 0.05² = 1.0025.
    np.testing.assert_allclose(float(A.action_potential(g, pos, quat, present)), 1.0025, rtol=3e-7)  # 5.7e-8


def test_phi_r_gradient_points_to_goal_and_orientation_term():
    goal = jnp.array([[1.0, 2.0, 3.0]])
    grad = jax.grad(lambda p: A.phi_r(p, goal, jnp.array([True])))(jnp.zeros((1, 3)))
    np.testing.assert_allclose(np.asarray(grad), -2 * np.asarray(goal))  # ∇‖p − g‖² = 2(p − g)
    q = se3.axis_angle_to_quat(jnp.array([1.0, 0, 0]), 0.6)[None]
    ident = jnp.array([[1.0, 0, 0, 0]])
    val = A.phi_r(goal, goal, jnp.array([True]), q, ident)
    # 1 − cos²(θ/2) = sin²(θ/2); measured 6.3e-8 absolute (about one float32 ulp of 1, lost in the cancellation)
    np.testing.assert_allclose(float(val), np.sin(0.3) ** 2, rtol=0, atol=6e-7)
    assert float(A.phi_r(goal, goal, jnp.array([True]), -ident, ident)) == pytest.approx(0.0, abs=1e-7)


def test_structural_search_statistics_and_zero_cov():
    g = A.Goals(pos=jnp.zeros((4, 3)), quat=jnp.zeros((4, 4)), valid=jnp.array([True, True, True, False]),
                orient_valid=jnp.zeros((4,), bool), kind=jnp.int32(0), frame_ids=jnp.arange(4), ctrl_ids=-jnp.ones((4, 3), jnp.int32))
    same = A.structural_search(jax.random.key(0), g, jnp.zeros((3, 3)))
    np.testing.assert_array_equal(np.asarray(same.pos), 0.0)
    cov = jnp.diag(jnp.array([1e-4, 4e-4, 0.0]))
    samples = jax.vmap(lambda k: A.search_noise(k, cov, 1)[0])(jax.random.split(jax.random.key(1), 4000))
    # Sample covariance of n Gaussian draws: standard error of entry (i, j) = sqrt((Σ_ii Σ_jj + Σ_ij²) / (n − 1));
    # measured 1.15 σ at most (1.0e-5 on Σ_yy = 4e-4); 4 σ allowed, and the zero-variance axis exactly 0.
    n = samples.shape[0]
    sigma = np.asarray(cov, np.float64)
    stderr = np.sqrt((np.outer(np.diag(sigma), np.diag(sigma)) + sigma**2) / (n - 1))
    err = np.abs(np.cov(np.asarray(samples, np.float64).T) - sigma)
    assert np.all(err <= 4.0 * stderr), err / np.maximum(stderr, 1e-30)
    noisy = A.structural_search(jax.random.key(2), g, cov)
    assert np.all(np.asarray(noisy.pos[3]) == 0.0)  # invalid slot untouched


def test_param_vector_and_capacity_errors():
    rv = A.RobotVisual.create([0, 1], [[[1, 2, 3]], [[4, 5, 6]]], [[0.1, 0, 0], [0, 0.2, 0]])
    v = A.as_arrays(rv, 3, 2).param_vector()
    assert v.shape == (3 * 7,)
    np.testing.assert_allclose(np.asarray(v[:3]), [0.1, 0, 0])
    with pytest.raises(ValueError, match="capacity"):
        A.as_arrays(rv, 1, 2)
    with pytest.raises(ValueError, match="offset_pos"):
        A.RobotVisual.create([0], [[[1, 2, 3]]], [[0.1, 0]])
    with pytest.raises(TypeError, match="action"):
        A.as_arrays("not an action")
    assert A.kind_name(A.null_action().kind) == "a_RP"
