"""Demonstration data model and file format; bad-input errors."""

import json

import numpy as np
import pytest

from atgjax.geometry import Camera
from atgjax.learn import (
    Demonstration, Step, learn_visual_visual, load_demonstration, make_observation, save_demonstration,
    stack_observations,
)
from test_learn_synthetic import FRAMES, socket_demo


def _tree_equal(a, b):
    import jax
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert np.asarray(x).dtype == np.asarray(y).dtype


def test_save_load_round_trip(tmp_path):
    demo = socket_demo(r_xy=(0.01, 0.0), r_theta=0.1, seed=3)
    demo = Demonstration(demo.task, demo.frame_names, demo.keyframes, demo.steps,
                         camera=Camera.from_fovy(45.0, 67, 67), meta=demo.meta)
    save_demonstration(demo, tmp_path / "d")
    back = load_demonstration(tmp_path / "d")
    assert back.task == demo.task and back.frame_names == demo.frame_names and back.steps == demo.steps
    assert back.meta == demo.meta and back.camera.width == 67 and float(back.camera.fx) == float(demo.camera.fx)
    _tree_equal(back.keyframes, demo.keyframes)
    # Learning from the loaded copy gives the same action, twice.
    a1, _ = learn_visual_visual(demo, n_pairs=3)
    a2, _ = learn_visual_visual(back, n_pairs=3)
    _tree_equal(a1, a2)


def test_optional_images_round_trip(tmp_path):
    demo = socket_demo()
    kf = demo.keyframes.replace(rgb=np.zeros((2, 5, 6, 3), np.float32), depth=np.ones((2, 5, 6), np.float32))
    demo = Demonstration(demo.task, demo.frame_names, kf, demo.steps)
    back = load_demonstration(save_demonstration(demo, tmp_path / "img"))
    assert back.keyframes.rgb.shape == (2, 5, 6, 3) and back.keyframes.cluster_labels is None


def test_tampered_or_wrong_version_is_refused(tmp_path):
    folder = save_demonstration(socket_demo(), tmp_path / "d")
    head = json.loads((folder / "demo.json").read_text())
    head["version"] = 99
    (folder / "demo.json").write_text(json.dumps(head))
    with pytest.raises(ValueError, match="version"):
        load_demonstration(folder)
    folder = save_demonstration(socket_demo(), tmp_path / "e")
    data = bytearray((folder / "keyframes.npz").read_bytes())
    (folder / "keyframes.npz").write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(ValueError, match="sha256"):
        load_demonstration(folder)
    with pytest.raises(FileNotFoundError):
        load_demonstration(tmp_path / "missing")


def test_different_step_counts_are_refused():
    a = socket_demo(seed=0)
    b = socket_demo(seed=1)
    kf3 = stack_observations([b.keyframe(0), b.keyframe(1), b.keyframe(1)])
    b3 = Demonstration(b.task, b.frame_names, kf3, (Step("VV"), Step("RP")))
    with pytest.raises(ValueError, match="same step count"):
        learn_visual_visual([a, b3])


def test_keyframe_without_clusters_is_refused():
    d = socket_demo()
    empty = d.keyframe(1).replace(cluster_valid=np.zeros((2,), bool), feature_valid=np.zeros((2, 12), bool))
    with pytest.raises(ValueError, match=r"keyframes\[1\]: no feature clusters"):
        Demonstration(d.task, d.frame_names, stack_observations([d.keyframe(0), empty]), d.steps)


def test_a_vv_without_a_held_tool_is_refused():
    with pytest.raises(ValueError, match="needs a tool held"):
        learn_visual_visual(socket_demo(holding=False))


def test_a_vv_without_a_rigid_tool_is_refused():
    # The hand claims to hold something, but no feature near it moves with it: the "tool" stays put.
    d = socket_demo(noise=0.0)
    before, after = d.keyframe(0), d.keyframe(1)
    moved = after.replace(feature_xyz=after.feature_xyz + np.array([0.0, 0.0, 0.5], np.float32))
    # After the action every re-observed tool feature is 0.5 m away from where the hand carried it.
    bad = Demonstration(d.task, d.frame_names, stack_observations([before, moved]), d.steps)
    with pytest.raises(ValueError, match="rigid tool"):
        learn_visual_visual(bad)


def test_bad_shapes_name_the_field():
    with pytest.raises(ValueError, match="feature_level"):
        make_observation(np.zeros((1, 4, 3), np.int32), np.zeros((1, 5)), np.zeros((1, 4)), np.zeros((1, 4, 3)),
                         np.ones((1, 4), bool), np.zeros((4, 3)))
    d = socket_demo()
    with pytest.raises(ValueError, match="steps"):
        Demonstration(d.task, d.frame_names, d.keyframes, ())
    with pytest.raises(ValueError, match="hand"):
        Demonstration(d.task, d.frame_names, d.keyframes, (Step("VV", hand="left_palm"),))
    with pytest.raises(ValueError, match="kind"):
        Step("XX")
    assert FRAMES == d.frame_names


def _rewrite(folder, header, arrays=None, *, record_shapes=True):
    """Rewrite a saved folder consistently, as a buggy writer would: the npz (if given), then demo.json with the
    arrays' SHA-256, (optionally) their recorded shapes and the header digest recomputed, so that only the
    loader's own checks can refuse it."""
    import io

    from atgjax.learn import demonstration as D
    from atgjax.utils import sha256_bytes

    npz_path = folder / header.get("arrays_file", "keyframes.npz")
    if arrays is not None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        npz_path.write_bytes(buf.getvalue())
        header["arrays_sha256"] = sha256_bytes(buf.getvalue())
        if record_shapes:
            header["shapes"] = {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()}
    if "header_sha256" in header:
        header["header_sha256"] = D._header_digest(header)
    (folder / "demo.json").write_text(json.dumps(header))
    return npz_path


def _drop(arrays, key):
    return {k: v for k, v in arrays.items() if k != key}


@pytest.mark.parametrize("case", ["bad_json", "not_an_object", "wrong_format", "missing_array", "extra_array",
                                  "shape_vs_record", "dtype_vs_record", "bad_shape", "bad_dtype", "missing_npz"])
def test_bad_files_raise_demonstration_error_naming_the_file(case, tmp_path):
    from atgjax.learn import DemonstrationError, DemonstrationNotFoundError

    folder = save_demonstration(socket_demo(), tmp_path / "d")
    head_path = folder / "demo.json"
    header = json.loads(head_path.read_text())
    npz_path = folder / header.get("arrays_file", "keyframes.npz")
    with np.load(npz_path) as f:
        arrays = {k: f[k] for k in f.files}
    uv = arrays["feature_uv"]  # (T, C, K, 2) float32
    # case -> (the file the message must name, what it must say)
    if case == "bad_json":
        head_path.write_text(head_path.read_text()[:-7])
        want = (head_path, "is not valid UTF-8 JSON")
    elif case == "not_an_object":
        head_path.write_text("[1, 2]")
        want = (head_path, "expected a JSON object, got list")
    elif case == "wrong_format":
        header["format"] = "something-else"
        _rewrite(folder, header)
        want = (head_path, "not an atgjax demonstration (format 'something-else')")
    elif case == "missing_array":
        _rewrite(folder, header, _drop(arrays, "feature_xyz"))
        want = (npz_path, "arrays missing ['feature_xyz']")
    elif case == "extra_array":
        _rewrite(folder, header, {**arrays, "bogus": np.zeros(3, np.float32)})
        want = (npz_path, "unexpected ['bogus']")
    elif case == "shape_vs_record":  # the npz changed, its recorded shape not
        _rewrite(folder, header, {**arrays, "feature_uv": uv[:, :, :-1]}, record_shapes=False)
        want = (npz_path, f"array 'feature_uv' is float32{[*uv.shape[:2], uv.shape[2] - 1, 2]}, not the recorded "
                          f"shape {list(uv.shape)}")
    elif case == "dtype_vs_record":
        _rewrite(folder, header, {**arrays, "feature_uv": uv.astype(np.float64)}, record_shapes=False)
        want = (npz_path, "not the recorded shape")
    elif case == "bad_shape":  # consistent everywhere, but not a (T, C, K, 2) array of pixels
        _rewrite(folder, header, {**arrays, "feature_uv": np.concatenate([uv, uv[..., :1]], -1)})
        want = (folder, "feature_uv")
    elif case == "bad_dtype":
        _rewrite(folder, header, {**arrays, "feature_ids": arrays["feature_ids"].astype(np.float32)})
        want = (folder, "feature_ids")
    else:
        npz_path.unlink()
        want = (npz_path, "missing")
    with pytest.raises(DemonstrationError) as err:
        load_demonstration(folder)
    if case == "missing_npz":
        assert isinstance(err.value, DemonstrationNotFoundError) and isinstance(err.value, FileNotFoundError)
    msg = str(err.value)
    assert msg.startswith(f"{want[0]}: ") and want[1] in msg and "\n" not in msg, (case, msg)
