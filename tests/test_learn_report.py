"""Recorder and selection report/drawing."""

import json

import numpy as np
import pytest

from atgjax.learn import Recorder, learn_robot_visual, learn_visual_visual
from atgjax.learn.report import draw_selection, selection_report
from test_learn_synthetic import FRAMES, holder_demo, socket_demo


def test_recorder_builds_the_demonstration():
    src = socket_demo()
    frames = iter([src.keyframe(0), src.keyframe(1)])
    rec = Recorder("socket_on_bolt", FRAMES, lambda: next(frames))
    with pytest.raises(ValueError, match="first keyframe"):
        rec.keyframe(kind="VV")
    rec.keyframe()
    with pytest.raises(ValueError, match="kind"):
        rec.keyframe()
    rec.keyframe(kind="VV", label="socket on bolt")
    demo = rec.finish()
    assert demo.step_kinds == ("VV",) and demo.num_keyframes == 2
    np.testing.assert_array_equal(demo.keyframes.feature_xyz, src.keyframes.feature_xyz)


def test_report_and_drawing(tmp_path):
    demos = [socket_demo(r_theta=0.1 * i, seed=i) for i in range(3)]
    _, sel = learn_visual_visual(demos, n_pairs=3)
    rep = selection_report(sel)
    json.dumps(rep)
    assert rep["rule"] == "lowest_variance" and len(rep["pairs"]) == 3
    assert rep["pairs"][0]["variance_m2"] <= rep["pairs"][-1]["variance_m2"]
    draw_selection(sel, demos, tmp_path / "vv.png")
    assert (tmp_path / "vv.png").stat().st_size > 1000
    _, rv = learn_robot_visual(holder_demo())
    assert selection_report(rv)["rule"] == "proximity"
    draw_selection(rv, [holder_demo()], tmp_path / "rv.png")
    assert (tmp_path / "rv.png").is_file()


def test_observation_from_features_vmaps_and_splits():
    import jax
    import jax.numpy as jnp

    from atgjax.learn import Step, learn_visual_visual
    from atgjax.learn.demonstrators import socket_demo_variations
    from atgjax.learn.recorder import demonstrations_from_batch, observation_from_features
    from atgjax.vision.features_types import HierarchicalFeatures

    demos = [socket_demo(seed=i, r_theta=0.1 * i) for i in range(2)]
    # Camera rotated 90° about z and shifted: camera-frame features -> world frame must give the originals back.
    cam_rot = jnp.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    cam_pos = jnp.array([0.1, 0.2, 1.0])
    kf = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[d.keyframes for d in demos])  # (D, T, ...)

    def one(o):
        hf = HierarchicalFeatures(o.feature_ids, o.feature_level, o.feature_response, o.feature_uv,
                                  (o.feature_xyz - cam_pos[None, None, :]) @ cam_rot, o.feature_valid)
        return observation_from_features(hf, o.cluster_valid, o.frame_pos, o.frame_rot, cam_pos, cam_rot,
                                         holding=o.holding, force=o.force)

    batched = jax.jit(jax.vmap(jax.vmap(one)))(kf)
    out = demonstrations_from_batch(batched, "socket_on_bolt", FRAMES, (Step("VV"),))
    np.testing.assert_allclose(out[1].keyframes.feature_xyz, demos[1].keyframes.feature_xyz, atol=1e-6)
    a, _ = learn_visual_visual(out, n_pairs=2)
    b, _ = learn_visual_visual(demos, n_pairs=2)
    np.testing.assert_array_equal(np.asarray(a.tool_ids), np.asarray(b.tool_ids))
    v = socket_demo_variations(0, 5)
    assert v["r_xy"].shape == (5, 2) and np.all(np.abs(v["r_theta"]) <= 0.2)
    assert np.all(np.linalg.norm(v["b_xy"], axis=1) <= 0.03)
