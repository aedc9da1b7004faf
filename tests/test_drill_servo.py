"""The drill-servo study (atgjax.studies.drill_servo, 002 §3): config checks, the ATG, the MAP aspect, and the
quick config end to end at toy size (2 trials x 2 servo variants in one MJX batch), resumed."""

import csv

import numpy as np
import pytest

from atgjax.studies import drill_servo as ds
from atgjax.studies import drill_servo_config as dc
from atgjax.studies import registry
from atgjax.utils.config import ConfigError, load_config


@pytest.mark.parametrize("override, key", [
    ({"servo": {"variants": ["newton"]}}, "servo.variants"),
    ({"servo": {"variants": []}}, "servo.variants"),
    ({"trials": {"n_trials": 0}}, "trials.n_trials"),
    ({"camera": {"name": "overhead"}}, "camera.name"),
    ({"perception": {"features": "cnn"}}, "perception.features"),
    ({"servo": {"eps_grasp_px": 0.0}}, "servo.eps_grasp_px"),
    ({"demos": {"drill_offset_xy_m": [0.5, 0.0]}}, "demos.drill_offset_xy_m"),
])
def test_config_refuses_bad_values(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        dc.resolve_config(override)


def test_configs_mirror_defaults_and_are_registered():
    study = registry.get("drill_servo")
    assert study.resolve(load_config("configs/drill_servo.yaml")) == dc.resolve_config(None)
    quick = study.resolve(load_config("configs/drill_servo_quick.yaml"))
    assert quick["trials"]["n_trials"] < 21 and quick["servo"]["variants"] == ["broyden", "exact"]
    with pytest.raises(KeyError):
        study.resolve({"servo": {"bogus": 1}})
    poses = dc.trial_poses(dc.resolve_config(None))
    assert poses.shape == (21, 3)
    assert np.all(np.hypot(poses[:, 0], poses[:, 1]) <= 0.10) and np.all((poses[:, 2] >= 0) & (poses[:, 2] <= np.pi))
    np.testing.assert_array_equal(poses, dc.trial_poses(dc.resolve_config(None)))  # seeded


@pytest.fixture(scope="module")
def demos_and_scene():
    cfg = dc.resolve_config(None)
    scene = ds.Scene(cfg)
    return cfg, scene, ds.record_demonstrations(cfg, scene)


def test_demonstrations_graph_and_map_aspect(demos_and_scene):
    from atgjax.actions.types import KIND_RP, KIND_RV
    from atgjax.graph.planner import shortest_path

    cfg, scene, demos = demos_and_scene
    assert [round(float(d["yaw"]), 4) for d in demos] == [round(x, 4) for x in np.linspace(0, np.pi, 5)]
    # every demonstration grasped the handle the same way (the scripted grasp relation in the palm frame)
    rel = np.stack([d["handle_in_palm"] for d in demos])
    assert np.abs(rel - rel[0]).max() < 0.005
    atg, starts, goal = ds.build_graph(demos)
    assert (atg.num_nodes, atg.num_edges) == (16, 15)  # 5 x (drill, pregrasp, grasp) + "grasped"; 5 x 3 edges
    for s in starts:
        path = shortest_path(atg, s, goal)
        assert [atg.edges[e].kind for e in path] == [KIND_RV, KIND_RP, KIND_RP]
    # each demonstration's own start view is its MAP aspect; a view halfway between two goes to one of them
    uv = np.stack([d["obj_uv0"] for d in demos])
    vis = np.stack([d["obj_vis0"] for d in demos])
    np.testing.assert_array_equal(ds.map_demo(uv, vis, demos), np.arange(5))
    mid = ds.map_demo(0.5 * (uv[1:2] + uv[2:3]), vis[1:2] & vis[2:3], demos)
    assert int(mid[0]) in (1, 2)


def test_quick_config_toy_end_to_end_and_resume(tmp_path):
    cfg = load_config("configs/drill_servo_quick.yaml")
    cfg.update({"trials": {"n_trials": 2}, "servo": {"max_iterations": 2, "move_steps": 10},
                "actions": {"open_loop_rollouts": 1, "close_rollouts": 1, "settle_rollouts": 1},
                "run": {"progress": False, "resume": True}})
    study = registry.get("drill_servo")
    resolved = study.resolve(cfg)
    out = tmp_path / "toy"
    summary = study.run(resolved, out)
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and tuple(rows[0]) == ds.COLUMNS
    for r in rows:
        assert r["outcome"] in ds.OUTCOMES
        assert (r["outcome"] == "success") == (r["success"] == "1")
        if r["outcome"] == "success":  # the predicate is the simulator's truth, as stated in the summary
            assert float(r["handle_error_m"]) < resolved["metric"]["handle_tol_m"]
        assert int(r["iterations_pregrasp"]) <= 2 and int(r["iterations_grasp"]) <= 2  # servo.max_iterations
        if r["outcome"] == "no_path" and float(r["error_pregrasp_px"]) == float("inf"):
            assert r["iterations_pregrasp"] == "0"
    by_trial = {}
    for r in rows:  # both variants start from the same observation noise and plan: same MAP aspect
        by_trial.setdefault(r["trial"], set()).add(r["map_demo"])
    assert all(len(v) == 1 for v in by_trial.values())
    assert set(summary["per_variant"]) == {"broyden", "exact"}
    assert sum(summary["per_variant"]["exact"]["outcomes"].values()) == 2
    report = (out / "report.md").read_text()
    assert "19/21" in report and "Success predicate" in report
    again = study.run(resolved, out)  # resumed: the finished trials are read back, not rerun
    assert "trials_s" not in again["timings_s"] and again["per_variant"] == summary["per_variant"]
    other = study.resolve({**cfg, "seed": 1})
    from atgjax.studies.results import ResultsError

    with pytest.raises(ResultsError, match="overwrite"):
        study.check_output(other, out)
