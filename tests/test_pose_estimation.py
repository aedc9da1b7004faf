"""Pose estimation protocol (ICRA'17 §IV-A): hand-made cases, wrap-around, the quick config end to end."""

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.studies import pose_protocol as protocol
from atgjax.utils.config import load_config

REPO = Path(__file__).resolve().parents[1]


def test_angular_error_wraps():
    # 359° vs 1° is 2°; 180° apart is the maximum; negative and > 360 inputs wrap too.
    np.testing.assert_allclose(protocol.angular_error_deg([359.0, 1.0, 0.0, 90.0, -10.0, 725.0],
                                                          [1.0, 359.0, 180.0, 270.0, 10.0, 0.0]),
                               [2.0, 2.0, 180.0, 180.0, 20.0, 5.0])
    e = protocol.angular_error_deg(np.linspace(-720, 720, 97), 33.0)
    assert e.min() >= 0 and e.max() <= 180


def test_map_estimates_and_summary_hand_made():
    # Memory: 4 aspects at 0°, 90°, 180°, 270° (objects a, a, b, b). Three observations:
    #   t0 (object a, true 10°) scores best on aspect 0 -> 0°, error 10°;
    #   t1 (object a, true 350°) scores best on aspect 3 (object b!) -> 270°, error 80°;
    #      restricted to object a's aspects the best is aspect 0 -> 0°, error 10°;
    #   t2 (object b, true 200°) ties aspects 2 and 3 -> lowest index 2 -> 180°, error 20°.
    angles = np.array([0.0, 90.0, 180.0, 270.0])
    mem_obj = np.array(["a", "a", "b", "b"])
    scores = np.array([[5.0, 1.0, 0.0, -1.0], [2.0, -np.inf, 0.0, 3.0], [0.0, 0.0, 4.0, 4.0]])
    true = np.array([10.0, 350.0, 200.0])
    obj = np.array(["a", "a", "b"])
    idx, est = protocol.map_estimates(scores, angles)
    np.testing.assert_array_equal(idx, [0, 3, 2])
    err = protocol.angular_error_deg(est, true)
    np.testing.assert_allclose(err, [10.0, 80.0, 20.0])
    s = protocol.summarize_errors(err, obj)
    assert s["median_deg"] == 20.0 and s["mean_deg"] == pytest.approx(110.0 / 3)
    assert s["per_object"]["a"] == {"median_deg": 45.0, "mean_deg": 45.0, "n": 2}
    assert s["per_object"]["b"]["n"] == 1 and s["per_object"]["b"]["median_deg"] == 20.0
    idx2, est2 = protocol.map_estimates(scores, angles, obj[:, None] == mem_obj[None, :])
    np.testing.assert_array_equal(idx2, [0, 0, 2])
    np.testing.assert_allclose(protocol.angular_error_deg(est2, true), [10.0, 10.0, 20.0])


def test_split_targets_and_chance():
    from atgjax.data.washington import FrameRecord

    def rec(video, frame):
        return FrameRecord("mug", 1, video, frame, 0.0, {"pose": Path("x")})

    records = [rec(1, 1), rec(2, 1), rec(4, 1), rec(3, 1), rec(2, 6)]
    train, test = protocol.split_train_test(records)
    assert [r.video for r in train] == [1, 4] and [r.frame for r in test] == [1, 6]
    with pytest.raises(ValueError, match="unlabelled|turntable angle"):
        protocol.split_train_test([FrameRecord("mug", 1, 1, 1, 0.0, {})])
    with pytest.raises(ValueError, match="test"):
        protocol.split_train_test([rec(1, 1)])
    # nearest same-object memory angle, across the 0/360 seam: 355° -> 2° (7° away) beats 340°.
    t = protocol.nearest_memory_targets([355.0, 100.0], ["a", "b"], [340.0, 2.0, 100.0], ["a", "a", "a"])
    np.testing.assert_array_equal(t, [1, -1])
    # chance over a memory of uniformly spaced angles of the same object: the mean error of a random pick
    # against 0° over {0, 90, 180, 270} is (0 + 90 + 180 + 90) / 4 = 90.
    c = protocol.chance_errors([0.0], ["a"], [0.0, 90.0, 180.0, 270.0], ["a"] * 4, seed=0, draws=4000)
    assert c[0] == pytest.approx(90.0, abs=4.0)


def test_heldout_training_split():
    from atgjax.studies.pose_fit import heldout_training_split

    video = np.array([1, 1, 4, 4, 4])
    obj = np.array(["a", "a", "a", "a", "b"])
    ang = np.array([0.0, 180.0, 170.0, 5.0, 0.0])
    q, tgt, allowed = heldout_training_split(video, obj, ang, same_object_only=False)
    # every frame is a query; its target is the same object's nearest angle at the OTHER elevation;
    # "b" has no video-1 frame, so query 4 is dropped.
    np.testing.assert_array_equal(q, [0, 1, 2, 3])
    np.testing.assert_array_equal(tgt, [3, 2, 1, 0])
    assert not allowed[0, 0] and not allowed[0, 1] and allowed[0, 4]
    _, _, allowed_same = heldout_training_split(video, obj, ang, same_object_only=True)
    assert not allowed_same[0, 4] and allowed_same[0, 2]


@pytest.fixture(scope="module")
def quick_config(tmp_path_factory):
    """The quick config a little smaller (6 labelled frames per elevation, 60° apart), its data in one folder."""
    cfg = load_config(REPO / "configs" / "pose_estimation_quick.yaml")
    cfg["data"]["root"] = str(tmp_path_factory.mktemp("pose_data"))
    cfg["data"]["turntable"].update(frames_per_turn=36, label_every=6)
    return cfg


@pytest.fixture(scope="module")
def quick_runs(quick_config, tmp_path_factory):
    from atgjax.studies.pose_estimation import run_from_config

    out1, out2 = tmp_path_factory.mktemp("pose1"), tmp_path_factory.mktemp("pose2")
    s1 = run_from_config(quick_config, out1)
    s2 = run_from_config(quick_config, out2)
    return (s1, out1), (s2, out2)


@pytest.mark.slow
def test_quick_config_end_to_end(quick_runs):
    (s, out), _ = quick_runs
    for name in ("results.csv", "summary.json", "methods.png", "matches.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert s["dataset"]["n_memory"] == 2 * 2 * 6 and s["dataset"]["n_test"] == 2 * 6
    methods = s["methods"]
    assert s["likelihood"]["reading"] == "scaled_difference" and s["likelihood"]["main"] == "normalized"
    for name in ("hier. CNN, normalized GGD (paper β, C_q; eq. 3 as the scaled difference's density)",
                 "hier. CNN, normalized GGD (fitted β, C_q; eq. 3 as the scaled difference's density)",
                 "hier. CNN, GGD kernel (paper β, C_q)", "hier. CNN, GGD kernel (fitted β, C_q, w_q)",
                 "global conv5_max NN (cosine)",
                 "depth-only NN (L2)", "chance (random same-object aspect)"):
        assert name in methods, name
        m = methods[name]
        assert 0.0 <= m["median_deg"] <= 180.0 and 0.0 <= m["mean_deg"] <= 180.0
        assert set(m["per_object"]) == {"box_1", "mug_1"}
    assert s["paper_table_i"]["hierarchical CNN (paper)"] == {"median_deg": 16.3, "mean_deg": 38.1}
    assert "REAL Washington" in s["paper_note"]
    assert s["timings"]["features_per_frame_s"] > 0 and s["timings"]["matching_per_frame_s"] > 0
    for form in ("normalized", "kernel"):
        fitted = s["likelihood"]["fitted"][form]
        assert 0.02 <= fitted["beta"] <= 2.0 and 1e-3 <= fitted["c_q"] <= 1.0
    assert 1e-2 <= s["likelihood"]["fitted"]["kernel"]["w_q"] <= 1e2
    lines = (out / "results.csv").read_text().strip().splitlines()
    assert lines[0].startswith("method,frame,object,true_angle_deg,estimated_angle_deg,error_deg,map_aspect")
    assert len(lines) == 1 + 12 * (len(methods) - 1)  # chance has no per-frame MAP aspect
    # each row's error equals the wrapped difference of its angles
    for line in lines[1:]:
        parts = line.split(",")
        true, est, err = float(parts[-5]), float(parts[-4]), float(parts[-3])
        assert err == pytest.approx(float(protocol.angular_error_deg(est, true)), abs=2e-3)


@pytest.mark.slow
def test_same_seed_same_result(quick_runs):
    (s1, out1), (s2, out2) = quick_runs
    assert (out1 / "results.csv").read_text() == (out2 / "results.csv").read_text()
    strip = lambda s: {k: v for k, v in s.items() if k not in ("timings", "pictures", "headline")}  # noqa: E731
    assert strip(s1)["methods"] == strip(s2)["methods"]
    assert s1["likelihood"] == s2["likelihood"]


@pytest.mark.slow
def test_query_frames_in_memory_are_found(quick_config, quick_runs, tmp_path, monkeypatch):
    # The test frames (video 2) put into memory in place of video 4's (so the memory keeps its 24 aspects and
    # every program its shapes: no compile beyond the quick runs'; the fit is off, it would need video 4): each
    # query's own aspect is in memory. Nearest-neighbour methods must find it (0° on every frame: its own
    # descriptor, cosine 1 / distance 0, is the nearest), and every method must beat a random same-object aspect.
    from atgjax.studies import pose_estimation

    split = protocol.split_train_test

    def test_frames_in_memory(records, **kw):
        train, test = split(records, **kw)
        return [r for r in train if r.video == 1] + test, test

    monkeypatch.setattr(pose_estimation.protocol, "split_train_test", test_frames_in_memory)
    cfg = {**quick_config, "fit": {**quick_config["fit"], "enabled": False}}
    s = pose_estimation.run_from_config(cfg, tmp_path)
    assert s["dataset"]["n_memory"] == 2 * 2 * 6 and s["dataset"]["n_test"] == 2 * 6
    methods = s["methods"]
    chance = methods.pop("chance (random same-object aspect)")
    assert chance["mean_deg"] > 45.0  # uniform over the same object's 12 memory angles: ~80° (0°, 60°, ... 180°)
    for name in ("global conv5_max NN (cosine)", "depth-only NN (L2)"):
        m = methods.pop(name)
        assert m["median_deg"] == 0.0 and m["mean_deg"] == 0.0 and m["instance_accuracy"] == 1.0, (name, m)
    assert len(methods) >= 2  # the hierarchical-CNN likelihood forms
    for name, m in methods.items():
        assert m["mean_deg"] < chance["mean_deg"] / 2, (name, m, chance)
        assert m["median_deg"] == 0.0, (name, m)
    # the per-frame rows: the nearest-neighbour methods' MAP aspect is the query frame itself
    rows = [line.split(",") for line in (tmp_path / "results.csv").read_text().strip().splitlines()[1:]]
    nn = [r for r in rows if r[0] == "depth-only NN (L2)"]
    assert len(nn) == 12 and all(r[1] == r[6] for r in nn)


def test_bad_config_keys():
    from atgjax.studies.pose_estimation import run_from_config

    with pytest.raises(KeyError, match="no_such_knob"):
        run_from_config({"experiment": "pose_estimation", "no_such_knob": 1}, "/tmp/unused")
    with pytest.raises(ValueError, match="protocol.memory"):
        run_from_config({"protocol": {"memory": "nearest"}}, "/tmp/unused")


@pytest.mark.slow
def test_notebook_runs_at_toy_size(quick_runs, tmp_path, monkeypatch):
    # the dev extra (make setup-dev) installs the notebook tools: a missing one fails here, never skips
    import ipykernel  # noqa: F401
    import nbclient
    import nbformat

    monkeypatch.setenv("ATGJAX_NOTEBOOK_TOY", "1")
    monkeypatch.setenv("ATGJAX_NOTEBOOK_OUT", str(tmp_path / "out"))
    # the kernel is another process: share the suite's compile cache (the toy run has the fixture's shapes)
    monkeypatch.setenv("ATGJAX_JAX_CACHE", os.environ.get("ATGJAX_JAX_CACHE", str(REPO / ".jax_cache")))
    nb = nbformat.read(REPO / "experiments" / "pose_estimation.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(REPO / "experiments")}}).execute()
    assert (tmp_path / "out" / "summary.json").is_file()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "pose estimation" in text and "median" in text


def test_kernel_score_hand_made():
    from atgjax.aspects import Aspect
    from atgjax.studies.pose_kernel import kernel_scores, memory_descriptors

    # z has features A (r=2 at 0,0,0) and B (r=1 at 1,0,0); x has A (r=2 at 0,0,0), B (r=3 at 1,0.5,0), C (r=3).
    # Appearance over the union {A, B, C}, beta = 1: A |2-2|/4 = 0; B |3-1|/4 = 0.5; C aspect-only -> 1:
    #   log p(r) = -(0 + 0.5 + 1) / 3 = -0.5.
    # Pose over the matched pair (A, B): q^z = (1, 0, 0), q^x = (1, 0.5, 0); |diff| / c_q with c_q = 0.5
    #   -> (0, 1, 0); log p(q) = -(0 + 1 + 0) / 3 = -1/3.
    # A second aspect with nothing in common: appearance -(1 + 1 + 1) / 3 = -1; no matched pair -> 0.
    z = Aspect.from_arrays(np.array([[1, -1, -1], [2, -1, -1]]), np.array([2.0, 1.0]),
                           np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    x = Aspect.from_arrays(np.array([[1, -1, -1], [3, -1, -1], [2, -1, -1]]), np.array([2.0, 3.0, 3.0]),
                           np.array([[0.0, 0, 0], [5.0, 5, 5], [1.0, 0.5, 0]]))
    y = Aspect.from_arrays(np.array([[7, -1, -1], [8, -1, -1], [9, -1, -1]]), np.array([1.0, 1.0, 1.0]),
                           np.zeros((3, 3)))
    memory = memory_descriptors([x, y])
    stack = Aspect.from_arrays(np.array([[1, -1, -1], [2, -1, -1], [5, -1, -1]]), np.array([2.0, 1.0, 9.0]),
                               np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 0, 0]]), np.array([True, True, False]))
    import jax

    # `stack` is z plus an invalid third slot, which must change nothing.
    s = np.asarray(kernel_scores(jax.tree_util.tree_map(lambda a: a[None], z), memory, beta=1.0, c_q=0.5, w_q=1.0))
    np.testing.assert_allclose(s[0], [-0.5 - 1 / 3, -1.0], rtol=1e-5)
    s2 = np.asarray(kernel_scores(jax.tree_util.tree_map(lambda a: a[None], stack), memory, beta=1.0, c_q=0.5, w_q=2.0))
    np.testing.assert_allclose(s2[0], [-0.5 - 2 / 3, -1.0], rtol=1e-5)


def test_fit_moves_parameters_the_right_way():
    from atgjax.studies.pose_fit import fit_positive_params

    # Score = -c (m_a - z)^2 over memory m; the correct aspect is the nearest, so a sharper posterior
    # (larger c) always lowers the loss: c must grow from 1 and the loss must fall.
    memory = jnp.asarray([0.0, 1.0, 2.0, 3.0])
    queries = jnp.asarray([0.1, 0.9, 2.2, 2.8, 1.1])
    targets = np.array([0, 1, 2, 3, 1])
    allowed = np.ones((5, 4), bool)

    def score_fn(p, o, m):
        return -p["c"] * (m - o) ** 2

    values, hist = fit_positive_params(score_fn, {"c": 1.0}, queries, memory, targets, allowed,
                                       ranges={"c": (0.1, 50.0)}, steps=30, learning_rate=0.2, batch=5)
    assert values["c"] > 3.0 and hist["loss"][-1] < hist["loss"][0]
    with pytest.raises(ValueError, match="targets"):
        fit_positive_params(score_fn, {"c": 1.0}, queries, memory, targets, ~allowed)


def test_bad_likelihood_forms():
    from atgjax.studies.pose_estimation import run_from_config

    with pytest.raises(ValueError, match="likelihood.forms"):
        run_from_config({"likelihood": {"forms": ["kernel"], "main": "normalized"}}, "/tmp/unused")
