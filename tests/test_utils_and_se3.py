"""Shared helpers: atomic writes, config overrides, input checks, SE(3) math against C MuJoCo."""

import json

import mujoco
import numpy as np
import pytest

from atgjax.geometry import se3
from atgjax.geometry.camera import Camera, depth_to_points, project_points
from atgjax.utils import apply_overrides, atomic_write_json, check_array, parse_overrides


def test_atomic_write_json_leaves_no_temp_files(tmp_path):
    path = atomic_write_json(tmp_path / "a" / "out.json", {"x": np.arange(3), "y": np.float32(1.5)})
    assert json.loads(path.read_text()) == {"x": [0, 1, 2], "y": 1.5}
    assert [p.name for p in path.parent.iterdir()] == ["out.json"]


def test_atomic_writes_keep_the_mode_a_plain_write_gives(tmp_path):
    import os
    import stat

    from atgjax.utils.io import atomic_write_text

    old = os.umask(0o022)
    try:
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        atomic = atomic_write_text(tmp_path / "atomic.txt", "x")
        # 0666 & ~0022 = 0644 for both (mkstemp alone gives 0600, unreadable to the group)
        assert stat.S_IMODE(atomic.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644
    finally:
        os.umask(old)


def test_overrides_nested_and_typed():
    cfg = {"a": {"b": 1, "c": [1]}, "d": "x"}
    out = apply_overrides(cfg, ["a.b=3", "a.c=[1, 2]", "d=y"])
    assert out == {"a": {"b": 3, "c": [1, 2]}, "d": "y"}
    assert cfg["a"]["b"] == 1  # the input is not mutated
    with pytest.raises(KeyError, match="a.zz"):
        apply_overrides(cfg, ["a.zz=1"])
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["novalue"])


def test_check_array_messages_name_the_argument():
    with pytest.raises(ValueError, match=r"xyz: expected shape \(\*, 3\)"):
        check_array("xyz", np.zeros((4, 2)), shape=(None, 3))
    with pytest.raises(TypeError, match="ids: expected dtype kind"):
        check_array("ids", np.zeros(3), dtype_kind="iu")
    with pytest.raises(ValueError, match="finite"):
        check_array("depth", np.array([np.nan]), finite=True)


@pytest.mark.parametrize("seed", range(5))
def test_quaternions_match_mujoco(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    ref = np.zeros(9)
    mujoco.mju_quat2Mat(ref, q)
    np.testing.assert_allclose(np.asarray(se3.quat_to_mat(q)), ref.reshape(3, 3), atol=1e-6)
    back = np.asarray(se3.mat_to_quat(se3.quat_to_mat(q)))
    np.testing.assert_allclose(back, q * np.sign(q[0]), atol=1e-5)
    q2 = rng.normal(size=4)
    q2 /= np.linalg.norm(q2)
    ref_mul = np.zeros(4)
    mujoco.mju_mulQuat(ref_mul, q, q2)
    np.testing.assert_allclose(np.asarray(se3.quat_mul(q, q2)), ref_mul, atol=1e-6)


def test_pose_inverse_roundtrip():
    rng = np.random.default_rng(0)
    rot = np.asarray(se3.quat_to_mat(rng.normal(size=4)))
    pos = rng.normal(size=3)
    pts = rng.normal(size=(5, 3))
    ipos, irot = se3.pose_inverse(pos, rot)
    np.testing.assert_allclose(se3.transform_points(se3.transform_points(pts, pos, rot), ipos, irot), pts, atol=1e-5)


def test_camera_depth_roundtrip_and_conventions():
    cam = Camera.from_fovy(45.0, 8, 6)
    # fy = 0.5 * H / tan(fovy / 2) = 3 / tan(22.5 deg) = 7.2426
    np.testing.assert_allclose(float(cam.fy), 3.0 / np.tan(np.radians(22.5)), rtol=1e-6)
    depth = np.full((6, 8), 2.0, np.float32)
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan
    pts, valid = depth_to_points(depth, cam)
    assert not bool(valid[0, 0]) and not bool(valid[1, 1]) and bool(valid[2, 2])
    assert np.all(np.asarray(pts)[0, 0] == 0)
    # Top-left pixels are left (x < 0) and up (y > 0); the camera looks down -z.
    assert pts[2, 0, 0] < 0 and pts[0, 2, 1] > 0 and np.allclose(pts[2, 2, 2], -2.0)
    uv, d = project_points(pts[2:, 2:], cam)
    v, u = np.meshgrid(np.arange(2, 6) + 0.5, np.arange(2, 8) + 0.5, indexing="ij")
    np.testing.assert_allclose(np.asarray(uv), np.stack([u, v], -1), atol=1e-4)
    np.testing.assert_allclose(np.asarray(d), 2.0, atol=1e-6)
    with pytest.raises(ValueError, match="fovy_deg"):
        Camera.from_fovy(0.0, 8, 6)
