"""Socket-placement study (000 §IV-C/D): grid, results store, and the quick config end to end."""

from __future__ import annotations

import itertools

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
    # A different result-determining config starts over.
    other = socket_config.config_fingerprint(socket_config.resolve_config({"seed": 5}))
    fresh = results.TrialStore(tmp_path, other)
    assert fresh.resumed == 0 and not (tmp_path / "results.csv").exists()
    # Chunking does not change results, so it does not block resuming.
    assert socket_config.config_fingerprint(socket_config.resolve_config({"run": {"chunk_trials": 5}})) == fp


def test_config_rejects_unknown_and_bad_values():
    with pytest.raises(KeyError):
        socket_config.resolve_config({"grid": {"nope": 1}})
    with pytest.raises(ValueError, match="n_demos"):
        socket_config.resolve_config({"demos": {"n_demos": [0, 6]}})
