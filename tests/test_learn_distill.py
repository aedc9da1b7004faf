"""Distillation (000 §III-C) and single-demonstration rules (§III-B2) on synthetic demonstrations."""

import numpy as np
import pytest

from atgjax.actions import goals_from_features
from atgjax.learn import learn_robot_visual, learn_visual_visual, select
from test_learn_synthetic import (
    BOLT_NOMINAL, BOLT_TOP, CLEARANCE, HOLDER_RV_IDS, PLATFORM_IDS, PLATFORM_POINTS, RATCHET_IDS,
    RATCHET_RV_IDS, SOCKET_SLOTS, holder_demo, ratchet_world, socket_demo, socket_world,
)

# Five in-hand poses / bolt positions, none on the test configuration below.
POOL = [((0.0, 0.0), 0.0, (0.0, 0.0)), ((0.01, -0.01), 0.15, (0.02, 0.01)), ((-0.015, 0.005), -0.12, (-0.01, 0.02)),
        ((0.005, 0.015), 0.08, (0.01, -0.02)), ((-0.01, -0.01), -0.18, (-0.02, -0.01))]


def pool(n):
    return [socket_demo(r, th, b, seed=i) for i, (r, th, b) in enumerate(POOL[:n])]


def socket_error(action, r_xy, r_theta, b_xy):
    """Run the learned a_VV once on a new configuration and return |socket − bolt top − clearance| (m).

    The hand translates by Δ minimising φ_V = Σ_m |v_m + Δ − g_m|² (Δ = mean(g − v)); goals from the bolt
    features observed plus the learned offsets (independent of the learner's code paths)."""
    r_xy, b_xy = np.asarray(r_xy), np.asarray(b_xy)
    palm = np.array([0.3, -0.1, 0.3])
    tool_pts = ratchet_world(palm, r_xy, r_theta)
    bolt = BOLT_NOMINAL + np.concatenate([b_xy, [0.0]])
    target_pts = bolt[None] + PLATFORM_POINTS
    lookup = lambda ids_table, pts, q: pts[[int(np.flatnonzero((ids_table == t).all(1))[0]) for t in q]]
    ok = np.asarray(action.tool_valid)
    tool_ids, tgt_ids = np.asarray(action.tool_ids)[ok], np.asarray(action.target_ids)[ok, 0]
    v = lookup(RATCHET_IDS, tool_pts, tool_ids)
    tgt = lookup(PLATFORM_IDS, target_pts, tgt_ids)
    g, gv = goals_from_features(tgt[:, None, :].astype(np.float32), np.asarray(action.offset)[ok])
    assert bool(np.all(gv))
    delta = (np.asarray(g) - v).mean(0)
    socket = socket_world(palm, r_xy, r_theta) + delta
    return float(np.linalg.norm(socket - (bolt + BOLT_TOP + [0, 0, CLEARANCE])))


def test_single_demo_picks_stable_features_nearest_the_hand():
    action, sel = learn_visual_visual(pool(1), n_pairs=3)
    assert sel.rule == "stability+proximity" and sel.valid.all()
    # Reference: the 3 ratchet features nearest the palm after the action (all are rigid with the hand).
    d = pool(1)[0]
    after_palm = d.keyframe(1).frame_pos[0]
    carried = d.keyframe(0).feature_xyz[0] - d.keyframe(0).frame_pos[0] + after_palm
    nearest = np.argsort(np.linalg.norm(carried - after_palm, axis=1))[:3]
    assert {tuple(t) for t in sel.tool_ids} == {tuple(RATCHET_IDS[i]) for i in nearest}
    assert np.all(sel.stability_m < 0.005)
    # Target of each pair: the nearest platform feature to the tool feature after the action.
    assert all(tuple(t) in {tuple(p) for p in PLATFORM_IDS} for t in sel.target_ids)
    assert action.tool_ids.shape == (3, 3) and action.target_ids.shape == (3, 1, 3) and action.offset.shape == (3, 3)


@pytest.mark.parametrize("n_demos", [2, 3, 5])
def test_distilled_pairs_are_on_the_socket_and_reproduce_socket_over_bolt(n_demos):
    action, sel = learn_visual_visual(pool(n_demos), n_pairs=3)
    assert sel.rule == "lowest_variance" and sel.valid.all()
    socket_ids = {tuple(RATCHET_IDS[i]) for i in SOCKET_SLOTS}
    assert all(tuple(t) in socket_ids for t in sel.tool_ids), sel.tool_ids
    assert np.all(sel.count == n_demos)
    assert np.all(np.diff(sel.variance_m2) >= 0)
    for cfg in [((0.02, 0.0), 0.2, (0.03, 0.0)), ((0.0, -0.02), -0.2, (0.0, -0.03)), ((0, 0), 0.0, (0, 0))]:
        assert socket_error(action, *cfg) < 0.002, cfg


def test_single_demo_misses_under_in_hand_rotation_distilled_does_not():
    single, _ = learn_visual_visual(pool(1), n_pairs=3)
    distilled, _ = learn_visual_visual(pool(2), n_pairs=3)
    cfg = ((0.02, 0.0), 0.2, (0.03, 0.0))
    assert socket_error(single, *cfg) > 0.01  # handle features near the hand: the rotation swings the socket
    assert socket_error(distilled, *cfg) < 0.002


def test_distilled_offsets_equal_mean_of_per_demo_offsets():
    demos = pool(3)
    _, sel = learn_visual_visual(demos, n_pairs=2)
    # Plain reference: per demo, tool feature carried with the hand (pure translation here) minus target feature.
    for m in range(2):
        offs = []
        for d in demos:
            b, a = d.keyframe(0), d.keyframe(1)
            ti = int(np.flatnonzero((b.feature_ids[0] == sel.tool_ids[m]).all(1))[0])
            gi = int(np.flatnonzero((b.feature_ids[1] == sel.target_ids[m]).all(1))[0])
            offs.append(b.feature_xyz[0, ti] - b.frame_pos[0] + a.frame_pos[0] - b.feature_xyz[1, gi])
        offs = np.array(offs)
        np.testing.assert_allclose(sel.offsets[m], offs.mean(0), atol=1e-6)
        np.testing.assert_allclose(sel.variance_m2[m], ((offs - offs.mean(0)) ** 2).sum(1).mean(), rtol=1e-4, atol=1e-12)


def test_fewer_pairs_than_asked_are_padded():
    action, sel = learn_visual_visual(pool(2), n_pairs=200)
    n_ok = int(sel.valid.sum())
    assert n_ok == 12 * 12  # every tool feature is stable and seen twice; every target feature too
    assert np.all(sel.tool_ids[~sel.valid] == -1) and not np.asarray(action.tool_valid)[n_ok:].any()


def test_a_rv_distillation_prefers_ratchet_over_tool_holder():
    demos = [holder_demo(slot_y=s, holder_xy=h, seed=i)
             for i, (s, h) in enumerate([(0.0, (0, 0)), (0.03, (0.02, 0)), (-0.025, (0, -0.01)), (0.015, (-0.01, 0.02))])]
    ratchet = {tuple(t) for t in RATCHET_RV_IDS}
    holder = {tuple(t) for t in HOLDER_RV_IDS}
    action, sel = learn_robot_visual(demos, n_palm=5, n_fingertip=8)
    assert sel.rule == "lowest_variance"
    chosen = [tuple(t) for t in sel.feature_ids[sel.valid]]
    assert len(chosen) == 5 + 8 + 8 and all(t in ratchet for t in chosen)
    # The palm uses conv5-level features only, the fingertips conv4-level ones.
    assert np.all(sel.feature_ids[0][sel.valid[0]][:, 1] == -1)
    assert np.all(sel.feature_ids[1:][sel.valid[1:]][:, 2] == -1) and np.all(sel.feature_ids[1:][sel.valid[1:]][:, 1] >= 0)
    # The learned offset puts the palm at the pregrasp pose relative to the ratchet in a new placement.
    new = holder_demo(slot_y=-0.01, holder_xy=(0.01, 0.01), seed=9, noise=0.0)
    b = new.keyframe(0)
    ids, xyz = b.feature_ids[0], b.feature_xyz[0]
    refs = [xyz[[int(np.flatnonzero((ids == t).all(1))[0]) for t in sel.feature_ids[0][sel.valid[0]]]]]
    goal = refs[0].mean(0) + np.asarray(action.offset_pos)[0]
    np.testing.assert_allclose(goal, new.keyframe(1).frame_pos[0], atol=0.002)
    # With one demonstration the proximity rule takes some holder features (they are near the palm).
    _, sel1 = learn_robot_visual(demos[:1])
    assert sel1.rule == "proximity" and any(tuple(t) in holder for t in sel1.feature_ids[sel1.valid])


def test_consistency_score_hand_worked():
    # f0 seen in 3 demos with values 1, 2, 3: mean 2, var = (1 + 0 + 1) / 3, std = 0.8165, S = 3 / 0.8165 = 3.674.
    # f1 seen in demos 0 and 2 with values 5, 7: mean 6, var = 1, std = 1, S = 2 / 1 = 2; weight 0.001 -> 0.002.
    # f2 seen once (value 4): std 0 -> floored at 0.5: S = 1 / 0.5 = 2.
    values = np.array([[[1.0], [5.0], [4.0]], [[2.0], [0.0], [0.0]], [[3.0], [7.0], [0.0]]])
    present = np.array([[1, 1, 1], [1, 0, 0], [1, 1, 0]], bool)
    score, n_f, std = select.consistency_scores(values, present, np.array([1.0, 0.001, 1.0]), std_floor=0.5)
    np.testing.assert_allclose(n_f, [3, 2, 1])
    np.testing.assert_allclose(std, [np.sqrt(2 / 3), 1.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(score, [3 / np.sqrt(2 / 3), 0.002, 2.0], rtol=1e-6)
    idx, ok = select.top_n(score, n_f > 0, 2)
    assert list(np.asarray(idx)) == [0, 2] and bool(ok.all())


def test_consistency_score_vector_values():
    # 3-vectors: std is the root mean squared distance to the mean: points (0,0,0), (2,0,0), (0,2,0):
    # mean (2/3, 2/3, 0); squared distances 8/9, 20/9, 20/9 -> var = 48/27, std = 1.3333.
    values = np.array([[[0.0, 0, 0]], [[2.0, 0, 0]], [[0.0, 2, 0]]])
    score, n_f, std = select.consistency_scores(values, np.ones((3, 1), bool))
    np.testing.assert_allclose(std, [np.sqrt(48 / 27)], rtol=1e-6)
    np.testing.assert_allclose(score, [3 / np.sqrt(48 / 27)], rtol=1e-6)
