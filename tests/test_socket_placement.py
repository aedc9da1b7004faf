"""Socket-placement study (000 §IV-C/D): grid, results store, and the quick config end to end."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from atgjax.studies import grid, results, socket_config


def test_grid_is_exactly_the_papers_125():
    g = grid.paper_grid()
    assert g.shape == (125, 5)
    # Independent construction from the paper's text (000 §IV-D), centimetres -> metres.
    r_xy = [(0, 0), (2, 0), (0, 2), (-2, 0), (0, -2)]
    r_th = [-0.2, -0.1, 0.0, 0.1, 0.2]
    b_xy = [(0, 0), (3, 0), (0, 3), (-3, 0), (0, -3)]
    expected = {(rx / 100, ry / 100, th, bx / 100, by / 100) for (rx, ry), th, (bx, by) in itertools.product(r_xy, r_th, b_xy)}
    got = {tuple(round(float(v), 12) for v in row) for row in g}
    assert got == {tuple(round(v, 12) for v in row) for row in expected}
    assert len(got) == 125
    # Trial index order: r_xy slowest, b_xy fastest.
    np.testing.assert_allclose(g[1], [0.0, 0.0, -0.2, 0.03, 0.0])
    np.testing.assert_allclose(g[25], [0.02, 0.0, -0.2, 0.0, 0.0])
    # The default config mirrors the paper grid.
    cfg = socket_config.resolve_config({})
    np.testing.assert_allclose(grid.paper_grid(cfg["grid"]["r_xy_m"], cfg["grid"]["r_theta_rad"], cfg["grid"]["b_xy_m"]), g)


def test_demo_perturbations_are_seeded_and_off_grid():
    a = grid.sample_demo_perturbations(5, seed=3)
    b = grid.sample_demo_perturbations(5, seed=3)
    np.testing.assert_array_equal(a, b)
    g = grid.paper_grid()
    dist = np.min(np.abs(a[:, None, :] - g[None, :, :]).sum(-1), axis=1)
    assert np.all(dist > 1e-6)
    assert np.all(np.hypot(a[:, 0], a[:, 1]) <= 0.025) and np.all(np.abs(a[:, 2]) <= 0.25)


def test_results_store_resumes_and_refuses_other_configs(tmp_path):
    cfg = socket_config.resolve_config({})
    fp = socket_config.config_fingerprint(cfg)
    g = grid.paper_grid()
    store = results.TrialStore(tmp_path, fp)
    store.add("main", results.trial_rows(2, [0, 7], g[[0, 7]], [0.001, 0.004], [True, False], [2, 3]))
    header = (tmp_path / "results.csv").read_text().splitlines()[0]
    assert header == ",".join(results.TRIAL_COLUMNS)
    again = results.TrialStore(tmp_path, fp)
    assert again.resumed == 2
    np.testing.assert_array_equal(again.done("main", 2, [0, 1, 7]), [True, False, True])
    assert again.get("main")[1]["socket_error_m"] == pytest.approx(0.004)
    # A different result-determining config does not destroy them: refused, naming --overwrite ...
    other = socket_config.config_fingerprint(socket_config.resolve_config({"seed": 5}))
    before = (tmp_path / "results.csv").read_bytes()
    with pytest.raises(results.ResultsError, match="another config or other code.*--overwrite"):
        results.TrialStore(tmp_path, other)
    assert (tmp_path / "results.csv").read_bytes() == before
    # ... and with overwrite the user asked for a fresh start.
    fresh = results.TrialStore(tmp_path, other, overwrite=True)
    assert fresh.resumed == 0 and not (tmp_path / "results.csv").exists()
    # Chunking does not change results, so it does not block resuming.
    assert socket_config.config_fingerprint(socket_config.resolve_config({"run": {"chunk_trials": 5}})) == fp


def test_config_rejects_unknown_and_bad_values():
    with pytest.raises(KeyError):
        socket_config.resolve_config({"grid": {"nope": 1}})
    with pytest.raises(ValueError, match="n_demos"):
        socket_config.resolve_config({"demos": {"n_demos": [0, 6]}})
    for bad in (0, -2, 1.5, "4", True, None):
        with pytest.raises(ValueError, match=r"demos\.n_pools"):
            socket_config.resolve_config({"demos": {"n_pools": bad}})
    assert socket_config.resolve_config({})["demos"]["n_pools"] == 1
    for bad in (0, 1.5, "all"):
        with pytest.raises(ValueError, match=r"run\.pools_per_call"):
            socket_config.resolve_config({"run": {"pools_per_call": bad}})
    # The CLI's --set form, and the pool count is part of the resume fingerprint.
    from atgjax.utils.config import parse_overrides

    four = socket_config.resolve_config(parse_overrides(["demos.n_pools=4"]))
    assert four["demos"]["n_pools"] == 4
    fp1 = socket_config.config_fingerprint(socket_config.resolve_config({}))
    assert socket_config.config_fingerprint(four) != fp1


def test_config_sections_resolve_to_the_runtimes_own_config_objects():
    """One set of defaults: the study's perception, loop and search numbers are the runtime objects' defaults, and a
    resolved config (YAML + --set) turns into those objects."""
    from atgjax.actions.search import SearchConfig
    from atgjax.perception.observe import PerceptionConfig
    from atgjax.studies.pipeline import LoopConfig
    from atgjax.studies.registry import STUDIES

    cfg = socket_config.resolve_config({})
    assert socket_config.perception_config(cfg) == PerceptionConfig()
    assert socket_config.loop_config(cfg) == LoopConfig(search=SearchConfig())
    changed = socket_config.resolve_config({"clusters": {"distance_m": 0.01}, "controller": {"settle_steps": 7},
                                            "search": {"enabled": False}})
    assert socket_config.perception_config(changed) == dataclasses.replace(PerceptionConfig(), cluster_distance_m=0.01)
    assert socket_config.loop_config(changed) == LoopConfig(settle_steps=7, search=None)
    study = STUDIES["socket_placement"]
    assert study.default_config() == socket_config.default_config() and study.resolve({}) == cfg


def test_results_store_keys_pools_and_summarizes_across_them(tmp_path):
    g = grid.paper_grid()
    store = results.TrialStore(tmp_path, {"x": 1})
    store.add("main", results.trial_rows(1, [0, 1], g[[0, 1]], [0.001, 0.003], [True, False], [1, 1], pool=0)
              + results.trial_rows(1, [0, 1], g[[0, 1]], [0.010, 0.020], [False, False], [1, 1], pool=1))
    assert results.TRIAL_COLUMNS[0] == "pool"
    again = results.TrialStore(tmp_path, {"x": 1})
    assert again.resumed == 4
    np.testing.assert_array_equal(again.done("main", 1, [0, 1, 2], pool=1), [True, True, False])
    assert not again.done("main", 1, [0], pool=2).any()
    rows = again.get("main")
    assert [(r["pool"], r["trial"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    s = results.summarize_errors(rows)[1]
    # Independent reference: per-pool means, their sample std; the pooled statistics over all four rows.
    assert s["n_trials"] == 4 and s["successes"] == 1
    assert s["mean_error_m"] == pytest.approx((0.001 + 0.003 + 0.010 + 0.020) / 4)
    assert s["per_pool_mean_error_m"] == pytest.approx([0.002, 0.015])
    assert s["pool_std_of_mean_error_m"] == pytest.approx(abs(0.015 - 0.002) / 2 ** 0.5)
    assert s["per_pool_success_rate"] == pytest.approx([0.5, 0.0])
    # One pool: no per-pool fields (the single-pool summary is unchanged).
    assert "pool_std_of_mean_error_m" not in results.summarize_errors(rows[:2])[1]
    # A CSV of the earlier layout (no pool column) reads back as pool 0.
    legacy = tmp_path / "legacy.csv"
    legacy.write_text(",".join(results.TRIAL_COLUMNS[1:11]) + "\n2,7,0.0,0.0,0.1,0.03,0.0,0.004,0,3\n")
    back = results.read_csv(legacy)
    assert np.isnan(back[0].pop("seated_error_m"))  # the earlier layouts had no search columns either
    assert back == [{"pool": 0, "n_demos": 2, "trial": 7, "r_x_m": 0.0, "r_y_m": 0.0, "r_theta_rad": 0.1,
                     "b_x_m": 0.03, "b_y_m": 0.0, "socket_error_m": 0.004, "success": 0, "iterations": 3,
                     "search_needed": 0, "search_found": 0}]


# --- end to end at toy size (one shared run; compiles are cached across the tests of this module) ---

# ONE toy size for every end-to-end test and the notebook (same static shapes: the compiled programs are
# reused within the session and from the persistent cache).
TOY = {
    "grid": {"max_trials": 2},
    "demos": {"pool_size": 2, "n_demos": [1, 2]},
    "camera": {"width_px": 67, "height_px": 67},
    "controller": {"max_iterations": 1},
    "refine": {"enabled": True, "steps": 3, "n_demos": [2]},
    "run": {"chunk_trials": 2, "progress": False},
}


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    from atgjax.studies.socket_placement import run_from_config

    out = tmp_path_factory.mktemp("sp_toy")
    return out, run_from_config({"experiment": "socket_placement", **TOY}, out)


def test_toy_run_writes_every_output(toy_run):
    out, summary = toy_run
    for name in ("results.csv", "summary.json", "accuracy_vs_demos.png", "report.md", "run_state.json"):
        assert (out / name).is_file(), name
    rows = results.read_csv(out / "results.csv")
    assert sorted({r["n_demos"] for r in rows}) == [1, 2] and len(rows) == 4
    assert all(np.isfinite(r["socket_error_m"]) and r["socket_error_m"] >= 0 for r in rows)
    assert "headline" in summary and set(summary["table2"]) == {"distilled", "single_1", "single_2"}
    assert summary["weights"]["sha256"]


def test_same_seed_same_results_and_resume(toy_run, tmp_path):
    from atgjax.studies.socket_placement import run_from_config

    out, _ = toy_run
    again = tmp_path / "again"
    run_from_config({"experiment": "socket_placement", **TOY}, again)
    assert (again / "results.csv").read_text() == (out / "results.csv").read_text()
    # A restart over a finished folder resumes every trial (nothing lost, same file).
    store = results.TrialStore(again, socket_config.config_fingerprint(socket_config.resolve_config(
        {"experiment": "socket_placement", **TOY})))
    assert store.resumed == len(results.read_csv(out / "results.csv")) + len(results.read_csv(out / "results_single_demo2.csv")) \
        + len(results.read_csv(out / "results_refined.csv"))


# Three demonstration pools at the toy run's compiled shapes: 2 pools per sweep call x (n1, single_b) = 4 ATGs
# per call, as the toy run's (n1, n2, single_b, refined_n2), so no new sweep compile; the second call holds
# pool 2 and two padding ATG columns. The 3-trial grid puts the toy run's trial 79 (r (-2, 0) cm, r_theta
# -0.2 rad, b (0, -3) cm) alone in the second chunk of trials, beside a padding copy.
TOY_POOLS = {**TOY, "grid": {"r_xy_m": [[-0.02, 0.0]], "r_theta_rad": [-0.2], "b_xy_m": [[0.03, 0.0], [0.0, 0.0], [0.0, -0.03]],
                             "max_trials": None},
             "demos": {"pool_size": 2, "n_demos": [1], "n_pools": 3}, "refine": {"enabled": False},
             "run": {**TOY["run"], "pools_per_call": 2}}


@pytest.fixture(scope="module")
def pools_run(toy_run, tmp_path_factory):
    """TOY_POOLS run in this process (after the toy run, so its compiled programs are reused)."""
    from atgjax.studies.socket_placement import run_from_config

    out = tmp_path_factory.mktemp("sp_pools") / "pools"
    return out, run_from_config({"experiment": "socket_placement", **TOY_POOLS}, out)


def test_three_pools_end_to_end_pool0_is_the_single_pool_run(toy_run, pools_run):
    toy_out, _ = toy_run
    out, summary = pools_run
    rows = {v: results.read_csv(out / results.csv_name(v)) for v in ("main", "single_demo2")}
    for v, rs in rows.items():
        assert sorted((r["pool"], r["n_demos"], r["trial"]) for r in rs) == [(p, 1, t) for p in (0, 1, 2) for t in range(3)], v
        assert all(np.isfinite(r["socket_error_m"]) for r in rs)
    # Pool 0 = the single-pool run exactly: pool 1's ATGs in the same vmapped call and the padded trial lane of
    # the second chunk never leak into it (toy trial 79 = this grid's trial 2, same perturbation).
    for v in ("main", "single_demo2"):
        ref = [r for r in results.read_csv(toy_out / results.csv_name(v)) if r["n_demos"] == 1 and r["trial"] == 79]
        got = [r for r in rows[v] if r["pool"] == 0 and r["trial"] == 2]
        assert len(ref) == 1 and len(got) == 1
        assert {**got[0], "trial": 79} == ref[0], v
    # Pool p draws its demonstrations with seed demos.seed + p and learns its own ATGs.
    cfg = socket_config.resolve_config({"experiment": "socket_placement", **TOY_POOLS})
    dc = cfg["demos"]
    for p in (0, 1, 2):
        np.testing.assert_array_equal(summary["demonstration_perturbations_by_pool"][p], grid.sample_demo_perturbations(
            2, dc["seed"] + p, dc["r_xy_radius_m"], dc["r_theta_range_rad"], dc["b_xy_radius_m"]))
    assert summary["n_pools"] == 3 and len(summary["atgs_by_pool"]) == 3
    # Statistics over both pools plus the spread across pools; Table II summed over pools.
    s = summary["per_n_demos"][1]
    per = [np.mean([r["socket_error_m"] for r in rows["main"] if r["pool"] == p]) for p in (0, 1, 2)]
    assert s["n_trials"] == 9
    assert s["mean_error_m"] == pytest.approx(np.mean([r["socket_error_m"] for r in rows["main"]]))
    assert s["per_pool_mean_error_m"] == pytest.approx(per)
    assert s["pool_std_of_mean_error_m"] == pytest.approx(np.std(per, ddof=1))
    assert summary["table2"]["single_2"]["trials"] == 9
    assert summary["table2"]["single_2"]["successes"] == sum(r["success"] for r in rows["single_demo2"])
    report_md = (out / "report.md").read_text()
    assert "Demonstration pools: 3" in report_md and "summed over 3 pools" in report_md
    assert (out / "accuracy_vs_demos.png").is_file()
    # Same seed -> identical results: pool 0's rows above are bit-identical to those of an independent run
    # (the toy run), and each pool's demonstrations are a pure function of demos.seed + p (checked above); a
    # second 3-pool run is left out to keep the suite fast (test_same_seed_same_results_and_resume compares
    # whole files of two runs).


def _comparable_summary(path):
    """summary.json without what legitimately differs between an interrupted and an uninterrupted run."""
    import json

    s = json.loads(path.read_text())
    for k in ("timings_s", "resumed_trials"):
        s.pop(k)
    s["config"]["run"].pop("progress")  # the killed run shows progress (its lines time the kill)
    return s


def test_sigkill_mid_sweep_then_restart_loses_and_duplicates_nothing(pools_run, tmp_path):
    """Issue 18: `atgjax run` (a subprocess) killed with SIGKILL while it computes the second chunk of trials (a
    seeded moment after the first chunk was stored), then restarted on the same folder, ends with results.csv,
    results_single_demo2.csv and summary.json equal to the uninterrupted run's (`pools_run`, the same config)."""
    import signal
    import subprocess
    import sys
    import time

    import jax
    import yaml

    ref_out, _ = pools_run
    cfg_path = tmp_path / "pools.yaml"
    cfg_path.write_text(yaml.safe_dump({"experiment": "socket_placement", **TOY_POOLS,
                                        "run": {**TOY_POOLS["run"], "progress": True}}))
    out = tmp_path / "killed"
    env = {**__import__("os").environ, "ATGJAX_JAX_CACHE": str(jax.config.jax_compilation_cache_dir),
           "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "atgjax.cli", "run", str(cfg_path), "--out", str(out)]
    delay = np.random.default_rng(18).uniform(0.0, 2.0)  # seeded moment inside the second chunk
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    for line in proc.stdout:  # progress lines; the first chunk of 2 trials is stored when "sweep: 2/3" prints
        seen.append(line)
        if "sweep: 2/3 trials" in line:
            time.sleep(delay)
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=600)
    assert proc.returncode == -signal.SIGKILL, "".join(seen)[-2000:]
    stored = results.read_csv(out / "results.csv")
    assert 0 < len(stored) < len(results.read_csv(ref_out / "results.csv"))  # killed with work left
    n_stored = sum(len(results.read_csv(f)) for f in out.glob("results*.csv"))
    # The restart: the same config into the same folder, here in this process (its programs are compiled: a second
    # subprocess would only retrace them), as `atgjax run` would do it.
    from atgjax.studies.socket_placement import run_from_config
    from atgjax.utils.config import load_config

    summary = run_from_config(load_config(cfg_path), out)
    assert summary["resumed_trials"] == n_stored  # the stored chunk was not rerun
    for name in ("results.csv", "results_single_demo2.csv"):
        assert (out / name).read_text() == (ref_out / name).read_text(), name
    assert _comparable_summary(out / "summary.json") == _comparable_summary(ref_out / "summary.json")


def test_demo_own_pose_reaches_small_error(toy_run):
    """Zero perturbation relative to the demonstration: the single-demo ATG replays its own demonstration."""
    from atgjax.studies.socket_demos import learn_policy, record_demonstrations
    from atgjax.studies.socket_placement import build_sim

    cfg = socket_config.resolve_config({"experiment": "socket_placement", **TOY})
    sim, _ = build_sim(cfg)
    perts = grid.sample_demo_perturbations(2, cfg["demos"]["seed"], cfg["demos"]["r_xy_radius_m"],
                                           cfg["demos"]["r_theta_range_rad"], cfg["demos"]["b_xy_radius_m"])
    demos, _ = record_demonstrations(sim, perts, 2, cfg["demos"]["approach_height_m"], cfg["demos"]["press_m"])
    policy, _, _ = learn_policy(demos[:1], cfg["action"]["n_pairs"], 4, cfg["action"]["stability_tol_m"])
    # The agent sweep with the toy run's shapes (4 ATGs: n1, n2, single_b, refined_n2, chunks of 2) hits its compile.
    out = sim.agent_sweep(sim.make(np.repeat(perts[:1], 2, axis=0)), sim.agent_static([policy] * 4), 2)
    assert out["edge_ok"].all() and np.all(out["iterations"] >= 1)
    assert np.all(out["socket_error_m"] < 0.01)  # vs ~0.05 m with no action


def test_notebook_runs_at_toy_size(toy_run, tmp_path, monkeypatch, capsys):
    """experiments/socket_placement.ipynb's code cells, run in this process (its compiled programs reused) on a copy
    of the toy run's output with the toy run's config: the notebook resumes the finished trials and shows the
    plot, the report and the headline."""
    import shutil
    from pathlib import Path

    import jax
    import nbformat

    toy_out, summary = toy_run
    repo = Path(__file__).resolve().parents[1]
    nb = nbformat.read(repo / "experiments" / "socket_placement.ipynb", as_version=4)
    nbformat.validate(nb)
    out = tmp_path / "nb"
    shutil.copytree(toy_out, out)
    monkeypatch.setenv("ATGJAX_REPO", str(repo))
    monkeypatch.setenv("ATGJAX_NB_CONFIG", "configs/socket_placement.yaml")  # = default_config(), the toy run's base
    monkeypatch.setenv("ATGJAX_NB_OUT", str(out))
    monkeypatch.setenv("ATGJAX_JAX_CACHE", str(jax.config.jax_compilation_cache_dir))  # the suite's cache
    ns: dict = {}
    cells = [c for c in nb.cells if c.cell_type == "code"]
    assert any("OVERRIDES = {}" in c.source for c in cells)
    for i, cell in enumerate(cells):
        src = cell.source.replace("OVERRIDES = {}", "OVERRIDES = " + repr(TOY))
        exec(compile(src, f"socket_placement.ipynb cell {i}", "exec"), ns)
    assert ns["summary"]["headline"] == summary["headline"]
    assert (out / "results.csv").read_text() == (toy_out / "results.csv").read_text()
    n_rows = sum(len(results.read_csv(f)) for f in toy_out.glob("results*.csv"))
    assert ns["summary"]["resumed_trials"] == n_rows > 0  # nothing rerun
    shown = capsys.readouterr().out
    assert summary["headline"] in shown


def test_explore_notebook_runs_at_toy_size(toy_run, monkeypatch, tmp_path):
    """experiments/explore_socket.ipynb in this process at the toy size (its sweep is the toy run's compiled
    program): demonstrations, ATGs, the traced view, one trial's steps from the agent loop's record, a small sweep.
    Every MAP node and executed edge is one of the task's, the a_VV acts first from two distinct nodes, the record
    agrees with the sweep's own outputs, and the pictures are written."""
    import jax
    import matplotlib

    from test_notebooks import run_cells

    matplotlib.use("Agg")
    monkeypatch.setenv("ATGJAX_REPO", str(Path(__file__).resolve().parents[1]))
    monkeypatch.setenv("ATGJAX_NB_CONFIG", "configs/socket_placement.yaml")
    monkeypatch.setenv("ATGJAX_NB_OUT", str(tmp_path))
    monkeypatch.setenv("ATGJAX_JAX_CACHE", str(jax.config.jax_compilation_cache_dir))
    ns = run_cells("explore_socket.ipynb")
    assert {k: ns["OVERRIDES"][k] for k in ("grid", "demos", "camera", "controller")} == \
        {k: TOY[k] for k in ("grid", "demos", "camera", "controller")}  # the toy run's shapes, as it ships
    assert ns["distilled"].n_demos == 2 and len(ns["distilled"].step_nodes) == 2
    out, rec = ns["out"], ns["rec"]
    n_steps = rec["edge"].shape[0]
    assert n_steps == socket_config.resolve_config({"experiment": "socket_placement", **TOY})["controller"][
        "max_iterations"] + 1
    assert np.all((rec["map_nodes"] >= -1) & (rec["map_nodes"] < 4)) and np.all((rec["edge"] >= -1) & (rec["edge"] < 3))
    assert int(rec["edge"][0]) in (0, 1) and int(rec["kind"][0]) == 2  # the a_VV (either edge of its pair) acts first
    assert sorted(rec["map_nodes"][0].tolist()) == [0, 1]  # tool and target recognised, distinct nodes
    assert int(np.sum(rec["kind"] == 2)) == int(out["iterations"][0, 1])  # the record and the sweep's count agree
    assert float(np.asarray(out["steps"]["error_m"])[0, 1, 0]) > 0  # the trial starts off its goal
    assert np.all(np.isfinite(np.asarray(out["socket_error_m"])))
    for name in ("atg_single.png", "atg_distilled.png", "traced_features.png", "explore_accuracy.png"):
        assert (tmp_path / name).is_file(), name


def test_fingerprint_carries_the_code_identity():
    """Results of other code are not resumed: the resume key holds the version and the git commit."""
    from atgjax.utils import provenance

    fp = socket_config.config_fingerprint(socket_config.resolve_config({}))
    assert fp["code"] == provenance.code_identity()
    assert fp["code"]["atgjax"] == __import__("atgjax").__version__
    sha = provenance.git_sha()
    assert sha is None or (len(sha) == 40 and all(c in "0123456789abcdef" for c in sha))
