"""The ratchet experiment's 22 settings (000 §IV-B): 16 grid settings + 6 others, as the paper describes them."""

import numpy as np
import pytest

from atgjax.studies import ratchet_settings as rs


def test_paper_settings_match_the_papers_description():
    s = rs.paper_settings(seed=3)
    assert len(s) == 22 and [x.index for x in s] == list(range(22))
    grid = [x for x in s if x.group == "grid"]
    other = [x for x in s if x.group == "other"]
    assert len(grid) == 16 and len(other) == 6
    h = np.array([x.holder_xy_m for x in grid])
    # a 4 x 4 grid, 1 cm apart: each holder position has its nearest neighbour exactly 1 cm away, 16 distinct
    d = np.linalg.norm(h[:, None] - h[None], axis=-1) + np.eye(16)
    np.testing.assert_allclose(d.min(axis=1), 0.01, atol=1e-12)
    assert len({tuple(np.round(p, 6)) for p in h}) == 16
    np.testing.assert_allclose(h.mean(axis=0), 0.0, atol=1e-12)  # centred on the demonstrated position
    np.testing.assert_allclose(np.ptp(h, axis=0), 0.03, atol=1e-12)
    # the bolt platform moved 5 cm from its demonstrated position, not turned
    for x in grid:
        assert np.linalg.norm(x.bolt_xy_m) == pytest.approx(0.05) and x.bolt_yaw_rad == 0.0
    # the 6 others: platform poses that differ from each other and from the grid's, holder on a grid cell
    poses = {(round(x.bolt_xy_m[0], 6), round(x.bolt_xy_m[1], 6), round(x.bolt_yaw_rad, 6)) for x in other}
    assert len(poses) == 6 and all(p[2] != 0.0 for p in poses)
    cells = {tuple(np.round(p, 6)) for p in h}
    assert all(tuple(np.round(x.holder_xy_m, 6)) in cells for x in other)
    assert all(np.linalg.norm(x.bolt_xy_m) <= rs.OTHER_BOLT_RADIUS_M + 1e-12 for x in other)
    assert all(abs(x.bolt_yaw_rad) <= rs.OTHER_BOLT_YAW_RAD for x in other)
    # the cell index names the holder's grid position
    for x in grid:
        r, c = x.cell
        assert x.index == 4 * r + c


def test_settings_are_seeded():
    a = rs.settings_array(rs.paper_settings(seed=1))
    b = rs.settings_array(rs.paper_settings(seed=1))
    c = rs.settings_array(rs.paper_settings(seed=2))
    assert a.shape == (22, len(rs.COLUMNS))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:16], c[:16])  # the grid settings do not depend on the seed
    assert not np.array_equal(a[16:], c[16:])


def test_table_i_is_the_papers():
    assert rs.PAPER_TABLE_I == {"a": (22, 24), "b": (19, 22), "c": (18, 19), "d": (22, 22), "e": (18, 22)}
    assert rs.PAPER_COMPLETE == (14, 24) and set(rs.SUBTASK_NAMES) == set(rs.SUBTASKS)


@pytest.mark.parametrize("kwargs, name", [
    ({"bolt_shift_m": (0.05,)}, "bolt_shift_m"),
    ({"grid_side": 0}, "side"),
    ({"grid_step_m": 0.0}, "step_m"),
    ({"n_other": -1}, "n_other"),
    ({"other_bolt_yaw_rad": -0.1}, "other_bolt_yaw_rad"),
])
def test_bad_arguments_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        rs.paper_settings(**kwargs)
    with pytest.raises(ValueError, match="settings"):
        rs.settings_array([])


def test_settings_place_holder_and_platform_in_the_worlds():
    """Each setting's world has the holder (and the ratchet resting in it) moved by its offset and the platform
    moved and turned, checked against the compiled model's nominal poses with NumPy."""
    import mujoco

    from atgjax.sim import build_model, make_worlds, name_id

    model = build_model("ratchet_task")
    settings = [rs.paper_settings(seed=0)[i] for i in (0, 5, 17)]
    worlds = make_worlds(model, rs.settings_perturbation(settings))
    holder = int(model.body_mocapid[name_id(model, "body", "tool_holder")])
    plat = int(model.body_mocapid[name_id(model, "body", "bolt_platform")])
    adr = int(model.jnt_qposadr[name_id(model, "joint", "ratchet_free")])
    d0 = mujoco.MjData(model)
    mujoco.mj_forward(model, d0)
    for i, st in enumerate(settings):
        np.testing.assert_allclose(np.asarray(worlds.data.mocap_pos[i, holder]),
                                   d0.mocap_pos[holder] + [*st.holder_xy_m, 0.0], atol=1e-6)
        np.testing.assert_allclose(np.asarray(worlds.data.qpos[i, adr:adr + 3]),
                                   d0.qpos[adr:adr + 3] + [*st.holder_xy_m, 0.0], atol=1e-6)
        np.testing.assert_allclose(np.asarray(worlds.data.mocap_pos[i, plat]),
                                   d0.mocap_pos[plat] + [*st.bolt_xy_m, 0.0], atol=1e-6)
        q = np.asarray(worlds.data.mocap_quat[i, plat])
        yaw = 2.0 * np.arctan2(q[3], q[0])  # a pure rotation about z (the platform's nominal quat is identity)
        np.testing.assert_allclose(q[1:3], 0.0, atol=1e-7)
        assert yaw == pytest.approx(st.bolt_yaw_rad, abs=1e-6)
    from atgjax.sim import Perturbation

    with pytest.raises(ValueError, match="b_theta"):
        Perturbation.create(np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2)), b_theta=[0.1])


def test_fig10_plot_writes_a_png(tmp_path):
    from atgjax.studies.ratchet_plots import plot_initial_poses

    def pose(dx, yaw):
        return {"holder_xy": (0.5 + dx, -0.2), "bolt_xy": (0.62, -0.05 + dx), "bolt_yaw": yaw,
                "ratchet_xy": (0.5 + dx, -0.2)}

    tested = [pose(0.01 * i, 0.1 * i) for i in range(4)]
    ok = np.array([True, True, False, True])
    path = plot_initial_poses(tested, [pose(0.0, 0.0)], {"a": np.array([True, False, True, True]), "b": ok,
                                                         "e": np.array([True, True, False, False])},
                              tmp_path / "fig10.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    with pytest.raises(ValueError, match="success"):
        plot_initial_poses(tested, [], {"a": ok[:2], "b": ok, "e": ok}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="bolt_xy"):
        plot_initial_poses([{"holder_xy": (0, 0), "ratchet_xy": (0, 0)}], [], {"a": ok[:1], "b": ok[:1],
                                                                              "e": ok[:1]}, tmp_path / "y.png")
