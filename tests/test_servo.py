"""Visual servoing (atgjax.actions.servo, 002 §2): Broyden's update, the exact Jacobian, the servo on the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.actions import servo


def test_broyden_secant_condition_and_small_step():
    # one update makes J_new dq = dy exactly (the secant condition) and leaves directions orthogonal to dq alone
    jac = jnp.asarray([[1.0, 2.0], [3.0, 4.0], [0.5, -1.0]])
    dq, dy = jnp.asarray([0.3, 0.0]), jnp.asarray([1.0, -2.0, 0.25])
    new = servo.broyden_update(jac, dq, dy)
    np.testing.assert_allclose(new @ dq, dy, rtol=1e-6)
    np.testing.assert_allclose(new[:, 1], jac[:, 1])  # the unexplored column is unchanged
    np.testing.assert_array_equal(servo.broyden_update(jac, jnp.zeros(2), dy), jac)  # no move, no information


def test_broyden_converges_to_linear_map():
    # y = A q: Broyden's estimate from random moves converges to A (each update removes the error along dq)
    key = jax.random.PRNGKey(0)
    a = jax.random.normal(key, (10, 6)) * 50.0
    dqs = jax.random.normal(jax.random.fold_in(key, 1), (80, 6)) * 0.01

    def body(jac, dq):
        return servo.broyden_update(jac, dq, a @ dq), jnp.linalg.norm(jac - a)

    jac, errs = jax.lax.scan(body, jnp.zeros_like(a), dqs)
    assert float(jnp.linalg.norm(jac - a)) < 1e-3 * float(jnp.linalg.norm(a))
    assert float(errs[40]) < float(errs[0])  # the error shrinks along the way


def test_servo_step_on_linear_map_converges_and_respects_limits():
    # on y = A q the servo with the true Jacobian contracts the error by (1 - gain) per step (tiny damping)
    a = jnp.asarray(np.random.default_rng(0).normal(size=(8, 3)) * 100.0, jnp.float32)
    q_star = jnp.asarray([0.1, -0.2, 0.05])
    w, is_ang = jnp.ones(8), jnp.zeros(8, bool)
    q = jnp.zeros(3)
    errs = []
    for _ in range(6):
        dq, err = servo.servo_step(a, a @ q, a @ q_star, w, is_ang, gain=0.5, damping=1e-3)
        q, errs = q + dq, errs + [float(err)]
    np.testing.assert_allclose(errs[1:], 0.5 * np.asarray(errs[:-1]), rtol=1e-3)
    dq, _ = servo.servo_step(a, a @ jnp.zeros(3), a @ q_star, w, is_ang, gain=1.0, damping=1e-3,
                             max_step=jnp.asarray([0.01, 0.01, 0.01]))
    assert float(jnp.max(jnp.abs(dq))) == pytest.approx(0.01, rel=1e-5)  # scaled down, direction kept
    np.testing.assert_allclose(dq / jnp.linalg.norm(dq), q_star / jnp.linalg.norm(q_star), atol=1e-4)


def test_angles_wrap_and_rigid_fit():
    y = jnp.asarray([10.0, 3.1])
    t = jnp.asarray([12.0, -3.1])
    e = servo.feature_error(y, t, jnp.ones(2), jnp.asarray([False, True]))
    np.testing.assert_allclose(e, [-2.0, 6.2 - 2 * np.pi], atol=1e-5)
    src = jnp.asarray([[0.0, 0, 0], [0.1, 0, 0], [0, 0.05, 0], [0, 0, 0.02], [0.03, 0.02, 0.01]])
    c, s = np.cos(0.7), np.sin(0.7)
    rot = jnp.asarray([[c, -s, 0], [s, c, 0], [0, 0, 1.0]], jnp.float32)
    dst = src @ rot.T + jnp.asarray([[0.2, -0.1, 0.05]])
    r, tt = servo.rigid_fit(src, dst, jnp.ones(5))
    np.testing.assert_allclose(r, rot, atol=1e-5)
    np.testing.assert_allclose(tt, [0.2, -0.1, 0.05], atol=1e-5)


HAND_POINTS = np.asarray([[0.0, 0.0, 0.0], [0.045, 0.0, 0.0], [0.0, 0.035, 0.0], [0.0, 0.0, -0.06]], np.float32)
AXES = ((0, 1), (0, 3))


@pytest.fixture(scope="module")
def drill_kin():
    import mujoco
    from mujoco import mjx

    from atgjax.sim.render import camera_intrinsics
    from atgjax.sim.scenes import build_model, hand_joint_names, name_id

    model = build_model("drill")
    mm = mjx.put_model(model)
    joints = hand_joint_names("left")[0:6]
    adr = tuple(int(model.jnt_qposadr[name_id(model, "joint", j)]) for j in joints)
    act = [name_id(model, "actuator", j) for j in joints]
    body = name_id(model, "body", "left_palm")
    cam_id = name_id(model, "camera", "head_rgbd")
    camera = camera_intrinsics(mm, cam_id, 160, 120)
    data = mjx.make_data(model)
    ref = mujoco.MjData(model)
    mujoco.mj_forward(model, ref)
    cam_pos = jnp.asarray(ref.cam_xpos[cam_id], jnp.float32)
    cam_rot = jnp.asarray(ref.cam_xmat[cam_id].reshape(3, 3), jnp.float32)
    pts = jnp.asarray(HAND_POINTS)
    feat = jax.jit(lambda q: servo.hand_features_at(mm, data, adr, q, body, pts, AXES, cam_pos, cam_rot, camera))
    jac = jax.jit(lambda q: servo.exact_jacobian(mm, data, adr, q, body, pts, AXES, cam_pos, cam_rot, camera))
    return {"model": model, "adr": adr, "act": act, "feat": feat, "jac": jac, "mujoco": mujoco}


def test_exact_jacobian_matches_central_differences(drill_kin):
    # a pregrasp-like pose of the left hand (slides from home, metres; hinges, radians)
    q0 = jnp.asarray([0.1, -0.15, -0.03, 0.3, -0.9, 0.4], jnp.float32)
    jac = np.asarray(drill_kin["jac"](q0))
    assert jac.shape == (2 * len(HAND_POINTS) + len(AXES), 6)
    h = 1e-3
    fd = np.stack([(np.asarray(drill_kin["feat"](q0.at[d].add(h)), np.float64)
                    - np.asarray(drill_kin["feat"](q0.at[d].add(-h)), np.float64)) / (2 * h) for d in range(6)], 1)
    # float32 features of a few hundred pixels: central differences carry ~1e-4 px / 2e-3 of rounding plus
    # O(h^2) curvature terms; compare against the Jacobian's scale
    np.testing.assert_allclose(jac, fd, atol=2e-3 * np.abs(jac).max())
    assert np.abs(jac[:8, 0:3]).max() > 50.0  # pixels per metre: the slides move the hand in the image
    y = np.asarray(drill_kin["feat"](q0))
    assert np.all((y[0:8:2] > 0) & (y[0:8:2] < 160) & (y[1:8:2] > 0) & (y[1:8:2] < 120))  # the hand is in view


@pytest.mark.parametrize("use_exact", [True, False])
def test_servo_reduces_image_error_monotonically_on_simulator(drill_kin, use_exact):
    # C MuJoCo physics (the scene's position actuators) from a start 2 cm / 0.1 rad from the target pose: inside
    # the region of attraction. Broyden starts from the exact Jacobian at the start pose (as a demonstration's
    # exploratory moves would give) and is updated after every move with the measured joint change.
    mujoco = drill_kin["mujoco"]
    model, adr, act = drill_kin["model"], drill_kin["adr"], drill_kin["act"]
    data = mujoco.MjData(model)
    q_star = jnp.asarray([0.1, -0.15, -0.03, 0.3, -0.9, 0.4], jnp.float32)
    q_start = q_star + jnp.asarray([0.02, -0.015, 0.01, 0.1, -0.08, 0.1])
    for a, c, v in zip(adr, act, np.asarray(q_start)):
        data.qpos[a], data.ctrl[c] = v, v
    mujoco.mj_forward(model, data)
    y_star = drill_kin["feat"](q_star)
    w, is_ang = jnp.asarray([1.0] * 8 + [20.0] * 2), jnp.asarray([False] * 8 + [True] * 2)
    max_step = jnp.asarray([0.02] * 3 + [0.1] * 3)
    measured = lambda: jnp.asarray(np.asarray(data.qpos)[list(adr)], jnp.float32)  # noqa: E731
    q = measured()
    jac = drill_kin["jac"](q)
    y = drill_kin["feat"](q)
    errs = []
    for _ in range(5):
        if use_exact:
            jac = drill_kin["jac"](q)
        dq, err = servo.servo_step(jac, y, y_star, w, is_ang, gain=0.6, damping=1.0, max_step=max_step)
        errs.append(float(err))
        data.ctrl[act] = np.asarray(data.ctrl[act]) + np.asarray(dq)
        for _ in range(40):
            mujoco.mj_step(model, data)
        q_new = measured()
        y_new = drill_kin["feat"](q_new)  # the camera sees the hand where physics put it
        if not use_exact:
            jac = servo.broyden_update(jac, q_new - q, servo.feature_delta(y_new, y, is_ang))
        q, y = q_new, y_new
    _, final = servo.servo_step(jac, y, y_star, w, is_ang)
    errs.append(float(final))
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 0.2 * errs[0], errs
