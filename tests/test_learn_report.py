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
