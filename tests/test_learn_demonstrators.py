"""Scripted demonstrators (atgjax.learn.demonstrators): C MuJoCo physics + the real perception at toy size.

One module-scoped recording of two ratchet-grasp demonstrations and one drill-grasp demonstration
(67 x 67 images, untrained seeded AlexNet) feeds every test.
"""

import dataclasses

import numpy as np
import pytest

from atgjax.actions import RobotVisual
from atgjax.learn import build_atg, load_demonstration, save_demonstration
from atgjax.learn.demonstrators import DemoSim, euler_xyz, ground_truth_free, record_task
from atgjax.learn.tasks import drill_variations, ratchet_variations, task_spec
from atgjax.sim.sensors import FRAME_INDEX
from atgjax.sim.truth import geom_ids
from atgjax.perception import features_on_geoms

SIZE = 67
PERCEIVED = {"feature_ids", "feature_level", "feature_response", "feature_xyz", "feature_uv", "feature_valid",
             "cluster_valid", "frame_pos", "frame_rot", "holding", "force", "force_valid", "cam_pos", "cam_rot",
             "rgb", "depth", "cluster_labels"}


@pytest.fixture(scope="module")
def ratchet():
    sim = DemoSim(task_spec("grasp_ratchet"), width=SIZE, height=SIZE)
    demos, views = record_task("grasp_ratchet", 0, 2, sim=sim, return_views=True)
    return sim, demos, views


@pytest.fixture(scope="module")
def drill():
    return record_task("grasp_drill", 0, 1, width=SIZE, height=SIZE, return_views=True)


def test_variations_are_seeded_and_bounded():
    a, b, c = ratchet_variations(3, 6), ratchet_variations(3, 6), ratchet_variations(4, 6)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.allclose(a["slide"], c["slide"])
    assert np.all(np.abs(a["slide"]) <= 0.012) and np.all(np.linalg.norm(a["holder_xy"], axis=1) <= 0.02)
    d = drill_variations(0, 6)
    assert np.all(np.abs(d["yaw"]) <= 0.4) and d["drill_xy"].shape == (6, 2)
    with pytest.raises(ValueError, match="n"):
        ratchet_variations(0, 0)
    with pytest.raises(ValueError, match="task"):
        task_spec("juggle")


def test_euler_xyz_inverts_the_hinge_order():
    rng = np.random.default_rng(0)

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    for _ in range(5):
        a, b, c = rng.uniform(-1.4, 1.4, 3)
        rot = rx(a) @ ry(b) @ rz(c)
        a2, b2, c2 = euler_xyz(rot)
        np.testing.assert_allclose(rx(a2) @ ry(b2) @ rz(c2), rot, atol=1e-9)


@pytest.mark.slow
def test_ratchet_demo_keyframes_steps_and_physics(ratchet):
    _, demos, views = ratchet
    assert len(demos) == 2 and views.shape == (2, 4, SIZE, SIZE)
    palm = FRAME_INDEX["right_palm"]
    for demo in demos:
        assert demo.task == "grasp_ratchet" and demo.num_keyframes == 4
        assert demo.step_kinds == ("RV", "RP", "RP")
        assert [s.reference for s in demo.steps[1:]] == ["end_effector", "end_effector"]
        assert demo.keyframes.holding[:, palm].tolist() == [False, False, True, True]
        assert demo.keyframes.rgb.shape == (4, SIZE, SIZE, 3) and demo.keyframes.cluster_valid.any(axis=1).all()
        truth = demo.meta["truth"]
        # The demonstrator really grasped and lifted it: the ratchet rose with the palm, rigidly (weld).
        z = [t["ratchet_pos"][2] for t in truth]
        assert z[3] - z[0] > 0.06
        rel2 = np.subtract(truth[2]["ratchet_pos"], truth[2]["palm_pos"])
        rel3 = np.subtract(truth[3]["ratchet_pos"], truth[3]["palm_pos"])
        np.testing.assert_allclose(rel3, rel2, atol=0.002)
        # The placement varied between the two demonstrations.
        assert abs(demos[0].meta["variation"]["slide"] - demos[1].meta["variation"]["slide"]) > 1e-4


def test_same_seed_same_demonstration(ratchet):
    sim, demos, _ = ratchet
    again = record_task("grasp_ratchet", 0, 2, sim=sim)
    for a, b in zip(demos, again):
        for f in dataclasses.fields(a.keyframes):
            x, y = getattr(a.keyframes, f.name), getattr(b.keyframes, f.name)
            if x is None:
                assert y is None
            else:
                np.testing.assert_array_equal(x, y, err_msg=f.name)
        assert a.meta == b.meta and a.steps == b.steps


def test_learner_data_holds_no_ground_truth(ratchet):
    _, demos, _ = ratchet
    for demo in demos:
        fields = {f.name for f in dataclasses.fields(demo.keyframes)}
        assert fields == PERCEIVED
        for t, truth in enumerate(demo.meta["truth"]):
            secret = [np.asarray(truth[k]) for k in ("ratchet_pos", "holder_pos")]
            for f in fields - {"frame_pos", "frame_rot"}:  # robot frames are proprioception (the palm is allowed)
                arr = getattr(demo.keyframes, f)
                if arr is None or not np.issubdtype(np.asarray(arr).dtype, np.floating):
                    continue
                flat = np.asarray(arr[t], np.float64).reshape(-1)
                for s in secret:
                    windows = np.lib.stride_tricks.sliding_window_view(flat, 3) if flat.size >= 3 else np.zeros((0, 3))
                    assert not np.any(np.all(np.abs(windows - s) < 1e-6, axis=1)), (f, t)
    # The learner does not read meta: the ATG is the same without it.
    a, b = build_atg(demos), build_atg([ground_truth_free(d) for d in demos])
    np.testing.assert_array_equal(np.asarray(a.actions[0].offset_pos), np.asarray(b.actions[0].offset_pos))
    np.testing.assert_array_equal(np.asarray(a.actions[0].ref_ids), np.asarray(b.actions[0].ref_ids))


def test_save_load_round_trip(ratchet, tmp_path):
    _, demos, _ = ratchet
    loaded = load_demonstration(save_demonstration(demos[0], tmp_path / "d0"))
    assert loaded.steps == demos[0].steps and loaded.meta == demos[0].meta and loaded.task == demos[0].task
    for f in dataclasses.fields(loaded.keyframes):
        x, y = getattr(demos[0].keyframes, f.name), getattr(loaded.keyframes, f.name)
        assert (x is None) == (y is None), f.name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f.name)
    np.testing.assert_array_equal(np.asarray(build_atg(loaded).actions[0].ref_ids),
                                  np.asarray(build_atg(demos[0]).actions[0].ref_ids))


def test_distilled_ratchet_rv_references_ratchet_features(ratchet):
    sim, demos, views = ratchet
    res = build_atg(demos)
    assert res.n_demos == 2 and len(res.actions) == 3
    rv, sel = res.actions[0], res.selections[0]
    assert isinstance(rv, RobotVisual) and sel.rule == "lowest_variance"
    assert sel.frame_names[0] == "right_palm" and np.asarray(rv.ref_valid).any()
    # Every referenced feature is a tuple the source cluster of every demonstration observed (t = 0).
    for d, demo in enumerate(demos):
        kf, c = demo.keyframe(0), sel.nodes[d].src
        seen = {tuple(t) for t in kf.feature_ids[c][kf.feature_valid[c]]}
        assert {tuple(t) for t in sel.feature_ids[sel.valid]} <= seen
    # Renderer segmentation: the a_RV source cluster holds both the ratchet and the tool holder, and the
    # distilled references lie on the ratchet rather than on the holder.
    ratchet_g = geom_ids(sim.model, ("ratchet_handle", "ratchet_head", "ratchet_socket"))
    holder_g = geom_ids(sim.model, ("holder_base", "holder_post_l", "holder_post_r"))
    on_r = on_h = 0
    for d, demo in enumerate(demos):
        kf, c, seg = demo.keyframe(0), sel.nodes[d].src, views[d, 0]
        pix = seg[kf.cluster_labels == c]
        assert np.isin(pix, ratchet_g).any() and np.isin(pix, holder_g).any()
        on_r += features_on_geoms(sel.feature_uv[d], sel.valid, seg, ratchet_g).sum()
        on_h += features_on_geoms(sel.feature_uv[d], sel.valid, seg, holder_g).sum()
    n = 2 * int(sel.valid.sum())
    assert on_r > on_h and on_r / n >= 0.5, (on_r, on_h, n)
    # a_RP steps: the grasp moves along the palm's -z, the lift along its +z (end-effector frame).
    grasp, lift = (np.asarray(a.offset_pos[0]) for a in res.actions[1:])
    assert grasp[2] < -0.03 and lift[2] > 0.06


@pytest.mark.slow
def test_drill_demo_grasps_with_the_left_hand(drill):
    demos, views = drill
    (demo,) = demos
    assert demo.step_kinds == ("RV", "RP", "RP") and all(s.hand == "left_palm" for s in demo.steps)
    assert demo.keyframes.holding[:, FRAME_INDEX["left_palm"]].tolist() == [False, False, True, True]
    assert not demo.keyframes.holding[:, FRAME_INDEX["right_palm"]].any()
    truth = demo.meta["truth"]
    assert truth[3]["drill_pos"][2] - truth[0]["drill_pos"][2] > 0.06
    # At the pregrasp the palm's -z (fingers) points along the drill's +x axis (hinge convention check).
    yaw = truth[1]["drill_yaw"]
    fingers = -demo.keyframes.frame_rot[1, FRAME_INDEX["left_palm"]][:, 2]
    np.testing.assert_allclose(fingers, [np.cos(yaw), np.sin(yaw), 0.0], atol=0.05)
    res = build_atg(demo)
    rv = res.actions[0]
    assert res.selections[0].rule == "proximity" and np.asarray(rv.ref_valid).any()
    assert int(np.asarray(rv.frame_ids)[0]) == FRAME_INDEX["left_palm"]
