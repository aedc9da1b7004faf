"""The closed-loop a_VV and the mating a_RP's structural search (000 §III-A5, §IV-A).

- the spiral's geometry (a plain-NumPy check of coverage and spacing);
- the a_VV's robust combination of pair translations on hand-built cases;
- (the closed loop converging where one execution does not is tested on the agent loop: tests/test_agent.py);
- the force-controlled spiral search in MJX on the socket scene: it seats a socket offset by less than its radius,
  gives up cleanly beyond it, and never reports "seated" unless the simulator agrees.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.actions.search import DONE, SearchConfig, spiral_offsets
from atgjax.actions.translation import combine_pair_moves


def test_spiral_starts_at_the_centre_covers_the_disc_and_keeps_its_spacing():
    pts = spiral_offsets(0.006, 0.0015, 0.001)
    assert np.allclose(pts[0], 0.0)
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 0.006 + 1e-9 and r.max() > 0.006 - 0.0015
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.max() <= 0.001 + 1e-6  # chords are never longer than the arc step
    # Coverage: every point of the disc of radius R − pitch lies within pitch / 2 + step of a spiral point.
    g = np.stack(np.meshgrid(np.linspace(-0.0045, 0.0045, 41), np.linspace(-0.0045, 0.0045, 41)), -1).reshape(-1, 2)
    g = g[np.linalg.norm(g, axis=1) <= 0.0045]
    nearest = np.min(np.linalg.norm(g[:, None, :] - pts[None, :, :], axis=-1), axis=1)
    assert nearest.max() <= 0.0015 / 2 + 0.001
    assert spiral_offsets(0.0, 0.0015, 0.001).shape == (1, 2)
    with pytest.raises(ValueError, match="pitch_m"):
        spiral_offsets(0.006, 0.0, 0.001)
    with pytest.raises(ValueError, match="search.press_n"):
        SearchConfig(press_n=0.0)


def test_pair_moves_mean_median_and_consensus():
    # Four pairs agree on (1, 0, 0) mm ± 0.2 mm; pair 4 re-found its feature on another part: (20, 0, 0) mm;
    # pair 5 is not found (its value must not count).
    mm = 1e-3
    moves = jnp.asarray([[1.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.8, 0.0, 0.0], [1.0, 0.2, 0.0], [20.0, 0.0, 0.0],
                         [-50.0, 0.0, 0.0]]) * mm
    use = jnp.asarray([True, True, True, True, True, False])
    mean, n = combine_pair_moves(moves, use, "mean")
    # mean of the five used: x = (1 + 1.2 + 0.8 + 1 + 20) / 5 = 4.8 mm, y = 0.2 / 5 = 0.04 mm
    np.testing.assert_allclose(np.asarray(mean) / mm, [4.8, 0.04, 0.0], atol=1e-5)
    assert int(n) == 5
    med, n = combine_pair_moves(moves, use, "median")
    np.testing.assert_allclose(np.asarray(med) / mm, [1.0, 0.0, 0.0], atol=1e-5)  # medians of {.8,1,1,1.2,20}, {0,..,.2}
    cons, n = combine_pair_moves(moves, use, "consensus", consensus_m=0.5 * mm)
    # pair 0 agrees with pairs 1, 2, 3 (distances 0.2, 0.2, 0.2 mm) -> mean of pairs 0-3 = (1, 0.05, 0)
    np.testing.assert_allclose(np.asarray(cons) / mm, [1.0, 0.05, 0.0], atol=1e-5)
    assert int(n) == 4
    zero, n = combine_pair_moves(moves, jnp.zeros(6, bool), "consensus")
    assert int(n) == 0 and np.allclose(np.asarray(zero), 0.0)
    with pytest.raises(ValueError, match="combine"):
        combine_pair_moves(moves, use, "vote")


@pytest.fixture(scope="module")
def searched():
    """Three socket-scene worlds after the a_VV put the socket 10 mm above the bolt, off its axis by 3 mm (inside
    the 6 mm spiral), 12 mm (the socket rests on the bolt, out of the spiral's reach), 30 mm (beside the bolt) and
    two tilted cases,
    the demonstrated seating drop, then the structural search as the study runs it."""
    from mujoco import mjx

    from atgjax.sim.rollout import rollout
    from atgjax.sim.scenes import DIMENSIONS, build_model, name_id
    from atgjax.sim.truth import bolt_position, is_seated, socket_position
    from atgjax.sim.worlds import Perturbation, make_worlds
    from atgjax.actions.search import SpiralSearch
    from atgjax.agent import HandBody
    from atgjax.studies.pipeline import LoopConfig

    model = build_model("socket_placement")
    mm = mjx.put_model(model)
    acts = [name_id(model, "actuator", n) for n in ("rh_x", "rh_y", "rh_z")]
    # worlds 3 and 4: the ratchet rotated 0.2 rad and shifted 2 cm in the hand, the socket 10 / 14 mm off the bolt
    # axis: it comes to rest tilted on the bolt's top, which a lateral probe alone (at 2 N) took for seated
    offsets = np.array([[0.003, 0.0], [0.012, 0.0], [0.03, 0.0], [0.0, 0.01], [0.0, -0.014]])
    b = len(offsets)
    r_theta = np.array([0.0, 0.0, 0.0, 0.2, 0.2])
    r_xy = np.array([[0.0, 0.0]] * 3 + [[0.02, 0.0]] * 2)
    worlds = make_worlds(model, Perturbation.create(r_xy, r_theta, np.zeros((b, 2))), mjx_model=mm)

    def move(w, delta):
        ctrl = w.data.ctrl.at[:, acts].add(jnp.asarray(delta, jnp.float32))
        return rollout(mm, w.replace(data=w.data.replace(ctrl=ctrl)), 50, record_every=50)[0]

    worlds = move(worlds, np.zeros((b, 3)))  # settle the grasp
    for _ in range(2):  # servo the socket over the bolt (ground truth), then offset it
        d = np.asarray(bolt_position(model, worlds.data)) + [0.0, 0.0, 0.01] - np.asarray(socket_position(model, worlds.data))
        d[:, :2] += offsets
        worlds = move(worlds, d)
    cfg = SearchConfig()
    search = SpiralSearch.create(model, cfg)
    rest = jax.vmap(search.wrist)(worlds.data)
    drop = 0.01 + DIMENSIONS["bolt_height_above_plate"] + 0.003
    worlds = move(worlds, np.tile([0.0, 0.0, -drop], (b, 1)))
    worlds = move(worlds, np.zeros((b, 3)))
    body = HandBody(mm, None, jax.random.PRNGKey(0), search, search_steps=LoopConfig(search=cfg).search_steps(),
                    search_every=int(cfg.control_every))  # the study's body (perception unused here)
    out, state = jax.jit(jax.vmap(lambda w, r: body.run_search(w, r, True)))(worlds, rest)
    return np.asarray(is_seated(model, out.data)), jax.tree_util.tree_map(np.asarray, state)


def test_search_seats_inside_its_radius_gives_up_beyond_and_never_reports_falsely(searched):
    seated, state = searched
    assert seated.tolist()[:3] == [True, False, False]
    assert state.found.tolist()[:3] == [True, False, False]
    assert bool(state.blocked0[0]) and bool(state.blocked0[1])  # the drop left the socket resting on the bolt
    # beyond the spiral: false drops are caught by the check, the search resumes and finally stops (GAVE_UP),
    # or its tick budget ends mid-cycle; either way it never finishes as DONE (seated)
    assert int(state.mode[1]) != DONE and int(state.points[1]) > 0
    assert not np.any((state.found & ~seated)[:3])  # never "seated" unless the simulator agrees


@pytest.mark.xfail(strict=True, reason="known limit: a socket resting tilted on the bolt's top can load the compliant "
                   "grasp sideways like a seated one (the study counts these as false 'seated' reports)")
def test_search_verdict_on_a_socket_tilted_on_the_bolt(searched):
    seated, state = searched
    assert not np.any((state.found & ~seated)[3:])


def test_goal_checks_on_hand_built_curves():
    from atgjax.studies.report import goal_checks

    main = {1: {"mean_error_m": 0.020, "success_rate": 0.2}, 2: {"mean_error_m": 0.004, "success_rate": 0.9},
            3: {"mean_error_m": 0.006, "success_rate": 0.7}}
    t2 = {"distilled": {"rate": 0.9}, "single_1": {"rate": 0.2}, "single_2": {"rate": 0.95}}
    g = goal_checks(main, t2)
    # n=1 / mean(n>=2) = 0.020 / 0.005 = 4x (met); spread (0.006 - 0.004) / 0.005 = 40 % (not met);
    # distilled 0.9 is not above single demo 2's 0.95 (not met); n=3 mates 70 % < 80 % (not met)
    assert g["mean error n=1 >= 2x mean over n>=2"]["met"]
    assert not g["flat over n=2..5 (spread <= 30 %)"]["met"]
    assert not g["distilled mating >= 0.727 and above both single-demo ATGs"]["met"]
    assert not g["mating >= 80 % at every n >= 2"]["met"]
