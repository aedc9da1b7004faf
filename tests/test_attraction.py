"""Region of attraction of a palm goal by batched MJX rollouts (`atgjax.attraction.frame_attraction_rollout` feeding
`atgjax.graph.estimate_region_of_attraction`): starts placed exactly, radii inside the estimate converge, radii
the controller cannot recover from (beyond its step budget, beyond the arm's reach sphere) are rejected."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from atgjax import sim
from atgjax.actions import attraction
from atgjax.graph import estimate_region_of_attraction
from atgjax.sim.scenes import REACH_RADIUS_M, SHOULDER_M

# The rollout program of tests/test_controllers.py's reach test and tests/test_rollout.py (socket_placement, the
# right palm, 3 worlds, 300 steps, control every 10, record every step): one compile for all in one session.
N_STEPS, CONTROL_EVERY, BATCH = 300, 10, 3
MAX_STEP_SLIDE_M = 0.005  # per control tick and slide (a value, not a shape: the same program)
EPS_M = 0.01  # ε-region radius (atgjax.graph.atg.DEFAULT_EPS_RADIUS)
# Palm goal 0.41 m from the shoulder (inside the 0.75 m reach sphere) and high enough that starts up to 0.4 m away
# keep the welded ratchet's socket (tip 6.5 cm below the palm) above the plate's contact plane (z = 0.76 m).
GOAL = np.array([0.40, -0.25, 1.15])


@pytest.fixture(scope="module")
def scene():
    model = sim.build_model("socket_placement")
    return model, mjx.put_model(model)


def test_start_worlds_place_the_palm_and_carry_the_welded_ratchet(scene):
    model, mjx_model = scene
    offsets = np.array([[0.05, 0.0, 0.0], [0.0, -0.03, 0.04], [-0.02, 0.02, -0.06]], np.float32)
    worlds = attraction.frame_start_worlds(model, GOAL, offsets, mjx_model=mjx_model)
    d0 = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d0)
    palm, ratchet = model.site("right_palm").id, model.body("ratchet").id
    for i in range(3):
        m, d = sim.to_mujoco_data(model, worlds, i)  # C MuJoCo forward of world i's state
        np.testing.assert_allclose(d.site_xpos[palm], GOAL + offsets[i], atol=1e-6)
        # The ratchet moved with the hand: its pose relative to the palm is that of the unshifted model.
        np.testing.assert_allclose(d.xpos[ratchet] - d.site_xpos[palm], d0.xpos[ratchet] - d0.site_xpos[palm], atol=1e-6)
        np.testing.assert_allclose(d.xquat[ratchet], d0.xquat[ratchet], atol=1e-6)
        assert np.all(d.qvel == 0)
    with pytest.raises(ValueError, match="offsets"):
        attraction.frame_start_worlds(model, GOAL, np.zeros((3, 2)), mjx_model=mjx_model)
    with pytest.raises(ValueError, match="site"):
        attraction.frame_attraction_rollout(model, GOAL, N_STEPS, site="left_palm", mjx_model=mjx_model)


@pytest.mark.slow
def test_region_of_attraction_accepts_recoverable_radii_and_rejects_unreachable_ones(scene):
    model, mjx_model = scene
    rollout = attraction.frame_attraction_rollout(model, GOAL, N_STEPS, control_every=CONTROL_EVERY, record_every=1,
                                           batch=BATCH, mjx_model=mjx_model, max_step_slide_m=MAX_STEP_SLIDE_M)
    # Why 0.4 m and 1.6 m cannot converge (independently of the simulation): in 30 ticks the commanded palm moves
    # at most 30 * (sqrt(3) * 5 mm slides + 0.1 rad * 1 cm palm lever of the hinges) = 0.29 m inside the reach
    # sphere, and a command outside it is projected onto it, which is at least 0.75 - 0.41 = 0.34 m from the goal.
    # So a start 0.4 m away ends >= 0.4 - 0.29 > ε or >= 0.34 - 0.29 > ε from it. At 1.6 m (more than the sphere's
    # 1.5 m diameter) every start is outside the reach sphere; some put the ratchet deep under the plate's contact
    # plane and the state may blow up to NaN, which is never inside the ε-region (a failure, as it should be).
    shoulder_to_goal = float(np.linalg.norm(GOAL - np.asarray(SHOULDER_M["right"])))
    assert 1.6 > REACH_RADIUS_M + shoulder_to_goal
    budget = N_STEPS // CONTROL_EVERY * (np.sqrt(3) * MAX_STEP_SLIDE_M + 0.1 * 0.01)
    assert 0.4 - budget > EPS_M and REACH_RADIUS_M - shoulder_to_goal - budget > EPS_M
    radii = [0.03, 0.08, 0.4, 1.6]
    roa = estimate_region_of_attraction(rollout, jax.random.PRNGKey(0), radii, 3, EPS_M, n_samples=BATCH,
                                        min_success=1.0)
    assert roa["radii"] == radii
    assert roa["success"] == [1.0, 1.0, 0.0, 0.0], roa
    assert roa["radius"] == 0.08
    # Fresh seeded starts anywhere inside the estimated radius converge into the ε-region.
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))
    direction = np.asarray(jax.random.normal(k1, (2 * BATCH, 3)))
    direction = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = roa["radius"] * np.asarray(jax.random.uniform(k2, (2 * BATCH, 1), minval=0.2, maxval=1.0))
    err = np.asarray(rollout(direction * radius))
    assert err.shape == (2 * BATCH,) and np.all(err <= EPS_M), err
