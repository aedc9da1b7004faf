"""Trial videos (atgjax.studies.videos): trial choice, frames with their markers, the GIF file, the report's links
and the config switch. Cheap: the frames are drawn from a record built from the demonstrations' own worlds and
observations (no agent-loop compile). `record_trial` (the single-world re-run on the agent loop) is NOT run by the
suite: its compile takes minutes on the 2-core CPU (videos are off by default for the same reason)."""

from __future__ import annotations

import numpy as np
import pytest

from atgjax.studies import socket_config

from test_socket_placement import TOY  # the toy size (same static shapes: its compiled programs are reused)


def test_choose_trials_first_success_and_failure_per_n():
    from atgjax.studies.videos import choose_trials

    rows = [{"pool": 0, "n_demos": 1, "trial": 9, "success": 0}, {"pool": 0, "n_demos": 1, "trial": 3, "success": 0},
            {"pool": 0, "n_demos": 1, "trial": 5, "success": 1}, {"pool": 1, "n_demos": 1, "trial": 0, "success": 1},
            {"pool": 0, "n_demos": 2, "trial": 4, "success": 1}, {"pool": 0, "n_demos": 2, "trial": 2, "success": 1}]
    # n = 1: success 5 (pool 1's trial 0 is another pool), first failure 3 (not 9); n = 2: only successes, first 2.
    assert choose_trials(rows, [1, 2, 3]) == [{"n_demos": 1, "trial": 5, "success": True},
                                              {"n_demos": 1, "trial": 3, "success": False},
                                              {"n_demos": 2, "trial": 2, "success": True}]


def test_output_videos_switch():
    assert socket_config.resolve_config({})["output"]["videos"] is False  # off by default (compile cost)
    assert socket_config.resolve_config({"output": {"videos": True}})["output"]["videos"] is True
    for bad in (1, "yes", None):
        with pytest.raises(ValueError, match=r"output\.videos"):
            socket_config.resolve_config({"output": {"videos": bad}})
    # Videos do not change results: switching them does not block resuming a folder.
    assert socket_config.config_fingerprint(socket_config.resolve_config({"output": {"videos": True}})) == \
        socket_config.config_fingerprint(socket_config.resolve_config({}))
    from pathlib import Path

    from atgjax.utils.config import load_config

    repo = Path(__file__).resolve().parents[1]
    assert load_config(repo / "configs" / "socket_placement.yaml")["output"]["videos"] is False
    for name in ("socket_placement_quick.yaml", "socket_placement_oracle.yaml"):
        assert load_config(repo / "configs" / name)["output"]["videos"] is False, name


@pytest.fixture(scope="module")
def toy_demos():
    from atgjax.studies import grid
    from atgjax.studies.socket_demos import learn_policy, record_demonstrations
    from atgjax.studies.socket_placement import build_sim

    cfg = socket_config.resolve_config({"experiment": "socket_placement", **TOY})
    sim, _ = build_sim(cfg)
    dc = cfg["demos"]
    perts = grid.sample_demo_perturbations(2, dc["seed"], dc["r_xy_radius_m"], dc["r_theta_range_rad"], dc["b_xy_radius_m"])
    demos, _ = record_demonstrations(sim, perts, 2, dc["approach_height_m"], dc["press_m"])
    policy, _, _ = learn_policy(demos[:1], cfg["action"]["n_pairs"], 4, cfg["action"]["stability_tol_m"])
    return sim, perts, demos, policy


def test_frames_gif_and_report_link(toy_demos, tmp_path):
    """A two-step record (an a_VV move from demonstration 0's start, then the end): frame count and size, markers
    drawn where the a_VV pairs are, the GIF read back, and report.md linking it."""
    import imageio.v3 as iio
    import jax

    from atgjax.actions.types import KIND_VV
    from atgjax.studies import report, videos

    sim, perts, demos, policy = toy_demos
    worlds = sim.make(perts)  # the demonstrations' start worlds (batch 2, as recorded)
    start = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), worlds)
    obs = jax.tree_util.tree_map(np.asarray, demos[0].keyframe(0))  # what demonstration 0 saw from this world
    # the demonstration's own labels: tool = cluster of its a_VV source, target = its target cluster
    from atgjax.learn import identify_step

    step_nodes = identify_step(demos[0], 0)
    maps = np.full((obs.cluster_valid.shape[0],), -1, np.int32)
    maps[step_nodes.src], maps[step_nodes.target] = 0, 1
    tool, goal = videos.pair_points(obs, maps, policy)
    assert len(tool) >= 1 and tool.shape == goal.shape  # demonstration 0 re-finds its own pairs
    move = np.mean(goal - tool, axis=0)
    info = {"map_nodes": maps, "kind": np.int32(KIND_VV), "edge": np.int32(0), "move": move.astype(np.float32)}
    record = {"keyframes": [start, start], "obs": [obs], "info": [info], "seated_error_m": 0.01, "success": False,
              "socket_error_m": 0.01}
    px, per_move = 48, 2
    frames = videos.render_trial(sim, policy, record, "toy", view_px=px, frames_per_move=per_move)
    # keyframe + 2 replayed frames of the move + the end held HOLD_FRAMES times
    assert frames.shape == (1 + per_move + videos.HOLD_FRAMES, px + videos.CAPTION_PX, 2 * px, 3)
    assert frames.dtype == np.uint8
    # Markers: the first frame and the end frames show the same world (keyframes [start, start]); only the first
    # has the step's features, pairs and goals drawn, in both views.
    views = frames[:, videos.CAPTION_PX:]
    for half in (slice(0, px), slice(px, 2 * px)):
        assert np.sum(np.any(views[0][:, half] != views[-1][:, half], axis=-1)) >= 3
    # The replayed move changes the picture (the hand moves by |move| > 0).
    assert np.linalg.norm(move) > 1e-3 and np.any(frames[per_move] != frames[0])
    path = videos.write_gif(tmp_path / "videos" / "toy.gif", frames)
    back = iio.imread(path, index=None)
    # Pillow's GIF writer merges identical consecutive frames (the held end) into one longer frame
    distinct = 1 + int(np.sum(np.any(frames[1:] != frames[:-1], axis=(1, 2, 3))))
    assert back.shape[0] == distinct > 1 and back.shape[1:3] == frames.shape[1:3]
    assert not list((tmp_path / "videos").glob("*.tmp*"))  # written atomically, nothing left over
    with pytest.raises(ValueError, match="frames"):
        videos.write_gif(tmp_path / "bad.gif", frames.astype(np.float32))
    summary = {"videos": {"items": [{"n_demos": 1, "trial": 7, "sweep_success": False, "rerun_success": False,
                                     "agrees_with_sweep": True, "file": "videos/toy.gif", "frames": len(frames)}],
                          "skipped": ["n=2: no a_VV learned (the agent never acts)"], "legend": videos.LEGEND}}
    md = report.render_report(summary)
    assert "![n = 1, trial 7, failure](videos/toy.gif)" in md and "n=2: no a_VV learned" in md
